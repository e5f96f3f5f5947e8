"""Real perception, planning and milling services behind the Protocols the states call.

- ``CellPerception``: one frame from the cell camera; ``source = "ground_truth"`` takes
  the instance masks the simulated camera renders (the labels are the rendered classes),
  ``"model"`` takes the masks and classes of ``perception.infer.Detector`` with the
  shipped weights. Either way the 3-D comes from the mask and the *measured* depth
  through ``T_base_cam`` (``perception.geometry``), never from the world's true poses,
  so the localisation error is real. Tools: the masked points on the bed give the
  principal axis (yaw), length, height and centre; the points go along in
  ``Target.data`` so the planner can measure the width where it grasps.
- ``ToolPlanner``: ``planning.tool_grasp`` from a ``Target`` to a ``CellPlan`` (approach =
  pregrasp + descend, lift, carry = carry + release over the class's bin), the grasp
  force from the Fin Ray force plan; ``retreat`` goes straight up, ``home`` to the
  configured home joints.
- ``HostMilling``: the milling error of the last cut as the simulator measured it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import DriverError, PerceptionError
from drivers.base import Camera, JointPath, RGBDFrame
from states.faults import FaultCause
from states.services import CellPlan, GraspSpec, Percept, Segment, Target
from states.table import CellKind

log = structlog.get_logger()

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ToolPerceptionConfig:
    """How tools are found on the bed."""

    bed_z_m: float = 0.0
    min_height_m: float = 0.004  # points this far above the bed belong to the tool
    # ... and no higher: the tallest tool lying on the bed is well below this; what
    # stands higher inside a detector's box is the arm or something held over the bed
    max_height_m: float = 0.15
    min_points: int = 40
    min_score: float = 0.5
    # Frames looked at before the bed counts as empty: a detector's score for a tool near
    # the threshold moves with each frame's noise (measured: a pair of pliers at 0.47 in one
    # frame and under 0.3 in the next), and "empty" ends the run.
    empty_confirm_frames: int = 3
    # ... and in those frames a detection down to this score counts: once nothing above
    # ``min_score`` is left, a tool scored just under it (pliers at 0.29-0.31 in clutter
    # the detector was trained on less) is worth a pick before the run ends.
    min_score_when_empty: float = 0.25
    max_points_kept: int = 3000
    stone_instance_base: int = 1001  # simulated distractor stones (not targets)


def _rot_z(yaw: float) -> FloatArray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def silhouette_on_plane(
    mask: NDArray[np.bool_], intr: Any, T_base_cam: FloatArray, z_m: float
) -> FloatArray:
    """Base-frame points (N, 3) where the rays of the mask's pixels meet the plane z = z_m.

    The silhouette keeps a rounded tool's flanks, which the depth misses (grazing holes).
    """
    from perception.geometry import undistort_pixels

    v, u = np.nonzero(mask)
    if u.size == 0:
        return np.zeros((0, 3))
    xy = undistort_pixels(np.column_stack([u, v]).astype(np.float64), intr)
    rays = np.column_stack([xy, np.ones(len(xy))]) @ np.asarray(T_base_cam)[:3, :3].T
    o = np.asarray(T_base_cam)[:3, 3]
    ok = np.abs(rays[:, 2]) > 1e-9
    t = (z_m - o[2]) / rays[ok, 2]
    out: FloatArray = o + rays[ok] * t[:, None]
    return out


def localise_tool(
    depth_points_base_m: FloatArray, silhouette_base_m: FloatArray, cfg: ToolPerceptionConfig
) -> tuple[FloatArray, tuple[float, float, float], FloatArray, FloatArray] | None:
    """``T_base_obj`` (x along the principal axis, toward the bulkier end), extent
    (length and width from the silhouette, height from depth), silhouette and depth points.

    ``None`` when too few depth points stand above the bed.
    """
    p = np.asarray(depth_points_base_m, dtype=np.float64)
    p = p[p[:, 2] > cfg.bed_z_m + cfg.min_height_m]
    sil = np.asarray(silhouette_base_m, dtype=np.float64)
    if p.shape[0] < cfg.min_points or sil.shape[0] < cfg.min_points:
        return None
    h = p[:, 2] - cfg.bed_z_m
    height = float(np.percentile(h, 98.0))
    xy = sil[:, :2]
    mean = xy.mean(axis=0)
    w, v = np.linalg.eigh(np.cov((xy - mean).T))
    u = v[:, int(np.argmax(w))]
    if float(h @ ((p[:, :2] - mean) @ u)) < 0.0:  # +x toward the heavier end
        u = -u
    n = np.array([-u[1], u[0]])
    a, b = (xy - mean) @ u, (xy - mean) @ n
    lo, hi = np.percentile(a, [0.5, 99.5])
    blo, bhi = np.percentile(b, [0.5, 99.5])
    centre = mean + u * (lo + hi) / 2.0 + n * (blo + bhi) / 2.0
    T = np.eye(4)
    T[:3, :3] = _rot_z(math.atan2(u[1], u[0]))
    T[:3, 3] = (centre[0], centre[1], cfg.bed_z_m + height / 2.0)
    return T, (float(hi - lo), float(bhi - blo), height), sil, p


def visible_centroid(points_base_m: FloatArray, bed_z_m: float) -> FloatArray:
    """Height-weighted centroid of the seen points: the centre of mass of the visible
    volume (a column under each point), where a top-down grasp balances the tool."""
    p = np.asarray(points_base_m, dtype=np.float64)
    h = np.maximum(p[:, 2] - bed_z_m, 0.0)
    c = (p[:, :2] * h[:, None]).sum(axis=0) / max(float(h.sum()), 1e-12)
    return np.array([c[0], c[1], bed_z_m + float(np.percentile(h, 98.0)) / 2.0])


def width_at(points_base_m: FloatArray, T_base_obj: FloatArray, x_obj_m: float,
             half_window_m: float = 0.012) -> tuple[float, float] | None:  # fmt: skip
    """The object's extent across its axis near ``x_obj_m`` along it, and the middle of
    that extent (object-frame y), from robust percentiles; None with too few points."""
    p = np.asarray(points_base_m, dtype=np.float64)
    T = np.asarray(T_base_obj, dtype=np.float64)
    q = (p - T[:3, 3]) @ T[:3, :3]
    sel = np.abs(q[:, 0] - x_obj_m) <= half_window_m
    if int(sel.sum()) < 8:
        return None
    lo, hi = np.percentile(q[sel, 1], [2.0, 98.0])
    return float(hi - lo), float((lo + hi) / 2.0)


def grasp_station(
    points_base_m: FloatArray,
    T_base_obj: FloatArray,
    length_m: float,
    x_pref_m: float,
    width_range_m: tuple[float, float],
    step_m: float = 0.01,
) -> tuple[float, float, float] | None:
    """Where along the axis to close: the station nearest ``x_pref_m`` whose measured width
    lies in ``width_range_m``; (x, y-middle, width) in the object frame, or None."""
    xs = np.arange(-length_m / 2.0, length_m / 2.0 + 1e-9, step_m)
    best: tuple[float, float, float] | None = None
    for x in sorted(xs, key=lambda v: abs(v - x_pref_m)):
        w = width_at(points_base_m, T_base_obj, float(x))
        if w is not None and width_range_m[0] <= w[0] <= width_range_m[1]:
            best = (float(x), w[1], w[0])
            break
    return best


def box_height_mask(
    frame: RGBDFrame,
    box_xyxy_px: tuple[float, float, float, float],
    T_base_cam: FloatArray,
    bed_z_m: float,
    min_height_m: float,
    max_height_m: float = math.inf,
    close_px: int = 5,
    min_px: int = 40,
) -> NDArray[np.bool_] | None:
    """The object's mask inside a detector's box, from the measured depth: the pixels that
    stand between ``min_height_m`` and ``max_height_m`` above the bed (the arm reaching
    into the box stands higher), closed over depth holes and small
    gaps, the largest connected part kept (a stone or a neighbour's corner in the box
    drops out). ``None`` when less than ``min_px`` pixels stand up.

    A box alone makes a rectangle whose width across the tool is the box's, which the
    grasp planner would take for the tool's; the relief gives the tool's own outline.
    """
    import cv2

    from perception.geometry import pixels_to_camera, transform_points

    h, w = frame.depth_m.shape[:2]
    x1, y1, x2, y2 = box_xyxy_px
    u0, v0 = max(math.floor(x1), 0), max(math.floor(y1), 0)
    u1, v1 = min(math.ceil(x2), w), min(math.ceil(y2), h)
    if u1 - u0 < 2 or v1 - v0 < 2:
        return None
    d = np.asarray(frame.depth_m[v0:v1, u0:u1], dtype=np.float64)
    vv, uu = np.nonzero(np.isfinite(d) & (d > 0.0))
    up = np.zeros(d.shape, dtype=np.uint8)
    if vv.size:
        uv = np.column_stack([uu + u0, vv + v0]).astype(np.float64)
        z_base = transform_points(T_base_cam, pixels_to_camera(uv, d[vv, uu], frame.intrinsics))
        h_m = z_base[:, 2] - bed_z_m
        up[vv, uu] = (h_m > min_height_m) & (h_m < max_height_m)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px))
    closed = cv2.morphologyEx(up, cv2.MORPH_CLOSE, k)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    if n < 2:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if int(stats[best, cv2.CC_STAT_AREA]) < min_px:
        return None
    part = (lab == best).astype(np.uint8)
    # Depth holes inside the outline (shiny or grazing faces) belong to the object.
    _, lab2 = cv2.connectedComponents((1 - part).astype(np.uint8), connectivity=4)
    edge = np.unique(np.concatenate([lab2[0], lab2[-1], lab2[:, 0], lab2[:, -1]]))
    filled = part.astype(bool) | ((lab2 > 0) & ~np.isin(lab2, edge))
    mask = np.zeros((h, w), dtype=bool)
    mask[v0:v1, u0:u1] = filled
    return mask


# (key, label, score, mask, outline) of one object in a frame.
_Mask = tuple[str, str, float, NDArray[np.bool_], str]


class CellPerception:
    """``states.services.Perception`` from the cell camera's masks and depth."""

    def __init__(
        self,
        camera: Camera,
        T_base_cam: FloatArray,
        source: str,
        class_names: tuple[str, ...],
        tool_cfg: ToolPerceptionConfig | None = None,
        detector: Any = None,
        log_localiser: Callable[[RGBDFrame, FloatArray], tuple[list[Target], str]] | None = None,
        log_depth_frames: int = 6,
    ) -> None:
        if source not in ("ground_truth", "model"):
            raise PerceptionError(f"perception source {source!r}: ground_truth or model")
        if source == "model" and detector is None:
            raise PerceptionError("perception source 'model' needs a detector with weights")
        self.source = source
        self._camera = camera
        self._T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        self._names = class_names
        self._cfg = tool_cfg or ToolPerceptionConfig()
        self._detector = detector
        self._log_localiser = log_localiser
        self._frames = 0  # detections are keyed per frame: "f<frame>d<index>"
        if log_depth_frames < 1:
            raise PerceptionError(f"log_depth_frames must be >= 1, got {log_depth_frames}")
        self._log_depth_frames = log_depth_frames

    def perceive(self, cell: CellKind, timeout_s: float) -> Percept:
        """One frame, masks, localisation; ``quality_ok`` False when nothing has depth."""
        frame = self._camera.capture(timeout_s)
        if cell == "logs":
            if self._log_localiser is None:
                raise PerceptionError("no log localiser configured")
            frame, n = self._still_depth(frame, timeout_s)
            # Poor registrations are left out; only when they leave nothing to work on is
            # the percept poor (perception_miss: look again).
            targets, poor = self._log_localiser(frame, self._T_base_cam)
            # Each log is named by its scan (the rendered instance, or the scan whose
            # registration fits the segmenter's mask): the keys hold across frames.
            return Percept(tuple(targets), bool(targets) or not poor, n, self.source, poor,
                           keys_stable=True)  # fmt: skip
        frames = 1
        while True:
            masks, low_scored = self._masks(frame)
            masks = masks or low_scored
            targets = []
            missed = 0
            for key, label, score, mask, outline in masks:
                t = self._tool_target(frame, key, label, score, mask, outline)
                if t is None:
                    missed += 1
                else:
                    targets.append(t)
            if masks or frames >= max(self._cfg.empty_confirm_frames, 1):
                break
            frame = self._camera.capture(timeout_s)  # nothing seen: look again first
            frames += 1
        quality_ok = not masks or bool(targets)
        detail = f"{missed} of {len(masks)} masks without enough depth" if missed else ""
        return Percept(tuple(targets), quality_ok, frames, self.source, detail)

    def _still_depth(self, frame: RGBDFrame, timeout_s: float) -> tuple[RGBDFrame, int]:
        """``frame`` with the mean depth of ``log_depth_frames`` frames (the sensor's
        temporal filter): logs lie still on the infeed while they are looked at, and a
        log's fit tells its ends and its turn apart by a few millimetres of shape, under
        the D435's ~7 mm of depth noise at 2 m. A frame that fails after the first ends
        the average early (the frames so far are used, and it is logged)."""
        depths = [frame.depth_m]
        while len(depths) < self._log_depth_frames:
            try:
                depths.append(self._camera.capture(timeout_s).depth_m)
            except DriverError as exc:
                log.warning("depth_average_cut_short", frames=len(depths), error=str(exc))
                break
        if len(depths) == 1:
            return frame, 1
        from perception.geometry import temporal_mean_depth

        return replace(frame, depth_m=temporal_mean_depth(depths)), len(depths)

    def _masks(self, frame: RGBDFrame) -> tuple[list[_Mask], list[_Mask]]:
        """(key, label, score, mask, outline) per object, and those of the detections scored
        under ``min_score`` but not under ``min_score_when_empty``; outline ``mask`` for a
        rendered or segmented mask, ``relief`` for a box-only detection's depth relief."""
        if self.source == "ground_truth":
            inst = frame.instance_mask
            if inst is None:
                raise PerceptionError("ground_truth perception needs a camera that renders masks")
            classes: Mapping[int, int] = frame.extras.get("instance_classes", {})  # type: ignore[assignment]
            rendered: list[_Mask] = []
            for i in sorted(
                int(v) for v in np.unique(inst) if 0 < v < self._cfg.stone_instance_base
            ):
                cid = int(classes.get(i, -1))
                if not 0 <= cid < len(self._names):
                    continue
                rendered.append((str(i), self._names[cid], 1.0, inst == i, "mask"))
            return rendered, []
        dets = self._detector.detect(frame.rgb)
        self._frames += 1
        out: list[_Mask] = []
        low: list[_Mask] = []
        floor = min(self._cfg.min_score, self._cfg.min_score_when_empty)
        for k, d in enumerate(dets):
            if d.score < floor or d.class_name not in self._names:
                continue
            mask: NDArray[np.bool_] | None = None
            outline = "mask"
            if d.mask is not None:
                mask = np.asarray(d.mask, dtype=bool)
            else:
                outline = "relief"  # a detection-only model: what stands up inside the box
                mask = box_height_mask(
                    frame, d.box_xyxy_px, self._T_base_cam, self._cfg.bed_z_m,
                    self._cfg.min_height_m, self._cfg.max_height_m,
                )  # fmt: skip
            if mask is None:
                log.info("detection_without_relief", label=d.class_name, box=d.box_xyxy_px)
                continue
            # A detection's index means nothing in the next frame: a key unique to this
            # frame makes the job book match jobs to detections by label and position.
            row = (f"f{self._frames}d{k}", d.class_name, float(d.score), mask, outline)
            (out if d.score >= self._cfg.min_score else low).append(row)
        return out, low

    def _tool_target(
        self,
        frame: RGBDFrame,
        key: str,
        label: str,
        score: float,
        mask: NDArray[np.bool_],
        outline: str = "mask",
    ) -> Target | None:
        from perception.geometry import DepthConfig, masked_point_cloud

        cloud = masked_point_cloud(
            frame.depth_m, mask, frame.intrinsics, self._T_base_cam, DepthConfig(erode_px=1)
        )
        depth_pts = np.asarray(cloud.points_base_m)
        above = depth_pts[depth_pts[:, 2] > self._cfg.bed_z_m + self._cfg.min_height_m]
        if above.shape[0] < self._cfg.min_points:
            return None
        z_mid = self._cfg.bed_z_m + float(np.percentile(above[:, 2] - self._cfg.bed_z_m, 98)) / 2
        sil = silhouette_on_plane(mask, frame.intrinsics, self._T_base_cam, z_mid)
        found = localise_tool(depth_pts, sil, self._cfg)
        if found is None:
            return None
        T, extent, pts, depth_above = found
        if pts.shape[0] > self._cfg.max_points_kept:
            pts = pts[:: math.ceil(pts.shape[0] / self._cfg.max_points_kept)]
        com = visible_centroid(depth_above, self._cfg.bed_z_m)
        pts = np.array(pts)
        pts.setflags(write=False)
        data = {"points_base_m": pts, "com_base_m": com, "outline": outline}
        return Target(key, label, score, T, extent, data)


# ------------------------------------------------------------------------------- planning


@dataclass(frozen=True)
class ToolPlannerConfig:
    """What the tool planner adds to ``planning.tool_grasp``."""

    picker_role: str = "picker"
    gripper_role: str = "finray"
    # The park pose out of the fixed camera's view (``drivers.sim.layout.PARK_Q_RAD``): the
    # arm goes here to rehome, and a Perceive from here sees the whole bed.
    home_rad: tuple[float, ...] = (-1.57, 0.3, 1.9, 0.0, 1.57, 0.0)
    # The arm over the bed's middle, facing it: the IK branch of every pick is the one
    # nearest this, not the one nearest wherever the arm is. From the park pose the
    # nearest branch reached over the shoulder (A1 -160°) and its upper arm hit the tools.
    work_reference_rad: tuple[float, ...] = (0.0, -0.26, 1.74, 0.43, 1.57, 0.0)
    tcp_depth_m: float = 0.14  # flange to the point between the fingertip pads
    pad_below_tcp_m: float = 0.03  # the pads reach this far past the TCP
    bed_clearance_m: float = 0.004  # fingertips stay this high over the bed
    bed_z_m: float = 0.0
    release_width_m: float = 0.12  # open fully over the bin (clear for the next descent)
    grip_speed_m_s: float = 0.05
    width_tolerance_m: float = 0.015  # depth misses the rounded flanks of a tool
    width_range_m: tuple[float, float] = (0.012, 0.095)  # leaves 12 mm a side when open
    relief_width_max_m: float = 0.11  # a relief outline's station, when none is in range
    retreat_m: float = 0.10
    carry_height_m: float = 0.25  # over the bin's top edge
    release_height_m: float = 0.23  # a short descent: lower, the upper arm meets the bin walls
    a_max_m_s2: float = 2.0  # peak TCP acceleration of the carry (joint moves at 2 rad/s²)
    # Grip for the first of these accelerations the fingers can press hard enough for (a
    # loaded machine lets the simulated arm's TCP peak at 6-8 m/s²), else for a_max_m_s2.
    a_margins_m_s2: tuple[float, ...] = (12.0, 8.0, 6.0, 4.0)
    carry_speed_scale: float = 0.3  # the carry's joint speed (centripetal load on the grip)
    # The loaded moves' (lift, carry, release) TCP acceleration peak at full joint
    # acceleration (measured on the simulated AUBO: 6-8 m/s²); a grip that holds its tool
    # only to a lower acceleration (4 μ F_n / m - g, over hold_margin) gets the joint
    # acceleration scaled down to match, never below min_accel_scale.
    loaded_tcp_accel_m_s2: float = 8.0
    hold_margin: float = 1.3
    min_accel_scale: float = 0.1
    bins_base_m: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)


class ToolPlanner:
    """``states.services.Planner`` for the tool cell over ``planning.tool_grasp``."""

    source = "planning.tool_grasp"

    def __init__(self, config: ToolPlannerConfig) -> None:
        from drivers.gripper.units import PAPER_001_FINRAY
        from planning.kinematics import AUBO_I5
        from planning.tool_grasp import ToolGraspConfig, ToolGraspPlanner

        self.config = config
        T_ft = np.eye(4)  # planning's TCP closes along x; the gripper's fingers along y
        T_ft[:3, :3] = _rot_z(math.pi / 2)
        T_ft[2, 3] = config.tcp_depth_m
        T_ft.setflags(write=False)
        kw: dict[str, Any] = {
            "T_flange_tcp": T_ft,
            "carry_height_m": config.carry_height_m,
            "release_height_m": config.release_height_m,
            "a_max_m_s2": config.a_max_m_s2,
        }
        if config.bins_base_m:
            kw["bins_base_m"] = dict(config.bins_base_m)
        self._grasp_cfg = ToolGraspConfig(**kw)
        self._planner = ToolGraspPlanner(self._grasp_cfg, AUBO_I5)
        self._firm = []
        for a in sorted((a for a in config.a_margins_m_s2 if a > config.a_max_m_s2), reverse=True):
            kw["a_max_m_s2"] = a
            self._firm.append(ToolGraspPlanner(ToolGraspConfig(**kw), AUBO_I5))
        self._robot = AUBO_I5
        self._T_ft = T_ft
        self._finray = PAPER_001_FINRAY

    def plan(self, target: Target, q_by_role: Mapping[str, tuple[float, ...]]) -> CellPlan:
        """Grasp at the class's centre of mass, width measured there, lift, carry, release."""
        from planning.tool_grasp import ToolTarget

        cfg = self.config
        q_ref = np.asarray(cfg.work_reference_rad, dtype=np.float64)
        params = self._grasp_cfg.classes.get(target.label)
        offset = np.asarray(params.com_offset_m if params is not None else (0.0, 0.0, 0.0))
        T0 = np.asarray(target.T_base_obj, dtype=np.float64)
        com = target.data.get("com_base_m")
        # Close at the seen centre of mass (not the class's prior offset), or the station
        # nearest to it where the measured width suits the gripper.
        x_pref = float((np.asarray(com) - T0[:3, 3]) @ T0[:3, 0]) if com is not None else 0.0
        if com is None:
            x_pref = float(offset[0])
        width, y_mid, x_grasp = target.extent_m[1], 0.0, x_pref
        pts = target.data.get("points_base_m")
        if pts is not None:
            found = grasp_station(pts, T0, target.extent_m[0], x_pref, cfg.width_range_m)
            if found is None and target.data.get("outline") == "relief":
                # A relief that a neighbour joins (a heap) is wider than the tool all
                # along: close at full opening where it is narrowest enough to try.
                found = grasp_station(pts, T0, target.extent_m[0], x_pref,
                                      (cfg.width_range_m[0], cfg.relief_width_max_m))  # fmt: skip
            if found is None:
                return CellPlan(
                    False, FaultCause.IK_UNREACHABLE,
                    "tool grasp: no station along the tool fits the gripper",
                    meta={"extent_m": [round(v, 4) for v in target.extent_m]},
                )  # fmt: skip
            x_grasp, y_mid, width = found
        p_grasp = T0[:3, 3] + T0[:3, :3] @ np.array([x_grasp, y_mid, 0.0])
        T = T0.copy()
        T[:3, 3] = p_grasp - T0[:3, :3] @ offset  # the planner adds the class offset back
        T[2, 3] = max(T0[2, 3], cfg.bed_z_m + cfg.pad_below_tcp_m + cfg.bed_clearance_m)
        tt = ToolTarget(
            target.label,
            target.score,
            T[:3, 3].copy(),
            math.atan2(T[1, 0], T[0, 0]),
            (target.extent_m[0], width, target.extent_m[2]),
            T,
        )
        for planner in (*self._firm, self._planner):
            gp = planner.plan(tt, q_ref)
            if gp.ok or gp.reason not in ("force_beyond_finger_range", "torque_over_rating"):
                break
        meta: dict[str, Any] = {"width_m": round(width, 4), "force_n": round(gp.force_n, 2),
                                "x_grasp_m": round(x_grasp, 4)}  # fmt: skip
        if not gp.ok:
            cause = (
                FaultCause.COLLISION_RISK if gp.reason == "collision_risk"
                else FaultCause.IK_UNREACHABLE
            )  # fmt: skip
            return CellPlan(False, cause, f"tool grasp: {gp.reason}", meta=meta)
        seg = {s.name: s for s in gp.waypoints}
        accel_scale = self.loaded_accel_scale(target.label, gp.force_n)
        meta["loaded_accel_scale"] = round(accel_scale, 3)

        def path(name: str) -> Segment:
            return self._segment(seg[name], target.key, accel_scale)

        # The Fin Ray closes 2δ past contact; its position shows all of it when the fingers
        # deform, none when they stay rigid: expect anything in between (and the error of
        # the measured width).
        squeeze = self._finray.closing_past_contact_m(gp.force_n)
        expected_m = max(width - squeeze / 2.0, 0.0)
        tolerance_m = cfg.width_tolerance_m + squeeze / 2.0
        if target.data.get("outline") == "relief":
            # A depth-relief outline bounds the width from above only: depth noise and a
            # stone touching the tool join its outline (measured: 36 mm wrenches seen 60-98
            # mm wide). Any held width from the gripper's smallest up to it is the tool.
            hi_m = expected_m + tolerance_m
            lo_m = min(cfg.width_range_m[0], hi_m)
            expected_m, tolerance_m = (hi_m + lo_m) / 2.0, (hi_m - lo_m) / 2.0
            meta["width_check"] = "relief_upper_bound"
        grasp = GraspSpec(
            gripper_role=cfg.gripper_role,
            open_width_m=max(gp.width_open_m, cfg.release_width_m),
            grasp_width_m=0.0,
            force_n=gp.force_n,
            speed_m_s=cfg.grip_speed_m_s,
            expected_width_m=expected_m,
            width_tolerance_m=tolerance_m,
        )
        return CellPlan(
            ok=True,
            grasp_label="top_com",
            approach=(path("pregrasp"), path("grasp")),
            grasp=grasp,
            lift=(path("lift"),),
            carry=(path("carry"), path("release")),
            release_width_m=cfg.release_width_m,
            meta=meta,
        )

    def resume_transfer(self, label: str, q_by_role: Mapping[str, tuple[float, ...]]) -> CellPlan:
        """Straight up by ``retreat_m``, then carry and release into ``label``'s bin, for a
        tool already held at start-up. The grip force it was closed with is not known:
        the loaded moves go at the slowest acceleration (``min_accel_scale``)."""
        cfg = self.config
        role = cfg.picker_role
        q = q_by_role.get(role)
        if q is None or label not in self._grasp_cfg.bins_base_m:
            return CellPlan(False, FaultCause.IK_UNREACHABLE,
                            f"resume: no {role} joints or no bin for {label!r}")  # fmt: skip
        up = self.retreat(role, q)
        q_up = np.asarray(up[-1].path.waypoints_rad[-1] if up else q, dtype=np.float64)
        place = self._planner.place_segments(label, q_up)
        if place is None:
            return CellPlan(False, FaultCause.IK_UNREACHABLE, f"resume: {label}'s bin unreachable")
        a = cfg.min_accel_scale
        segs = tuple(self._segment(s, "resume", a) for s in place)
        grasp = GraspSpec(
            gripper_role=cfg.gripper_role,
            open_width_m=cfg.release_width_m,
            grasp_width_m=0.0,
            force_n=0.0,
            speed_m_s=cfg.grip_speed_m_s,
            expected_width_m=0.0,
            width_tolerance_m=0.0,
        )
        return CellPlan(
            ok=True,
            grasp_label="resumed",
            grasp=grasp,
            carry=(*up, *segs),
            release_width_m=cfg.release_width_m,
            meta={"loaded_accel_scale": round(a, 3)},
        )

    def _segment(self, s: Any, key: str, loaded_accel_scale: float) -> Segment:
        """A planned segment (``planning.tool_grasp.PlannedSegment``) as the picker's move:
        the carry at ``carry_speed_scale``, the loaded moves (lift, carry, release) at
        ``loaded_accel_scale``."""
        cfg = self.config
        name = s.name
        scale = min(s.max_speed_scale, cfg.carry_speed_scale if name == "carry" else 1.0)
        a = loaded_accel_scale if name in ("lift", "carry", "release") else 1.0
        return Segment(cfg.picker_role, JointPath(s.waypoints(), scale, f"{name}:{key}", a))

    def loaded_accel_scale(self, label: str, force_n: float) -> float:
        """Joint-acceleration scale for the moves that carry a tool gripped with
        ``force_n``: 1 when the grip holds at the arm's full acceleration, else the share
        that keeps the TCP below the grip's limit 4 μ F_n / m - g (over ``hold_margin``);
        paper 001's friction condition, the transfer acceleration counted."""
        cfg = self.config
        params = self._grasp_cfg.classes.get(label)
        if params is None or params.mass_kg <= 0.0:
            return 1.0
        a_hold = 4.0 * params.mu * force_n / params.mass_kg - 9.81
        a_allowed = a_hold / cfg.hold_margin
        if a_allowed >= cfg.loaded_tcp_accel_m_s2:
            return 1.0
        return float(max(a_allowed / cfg.loaded_tcp_accel_m_s2, cfg.min_accel_scale))

    def retreat(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """Straight up by ``retreat_m``; nothing when even that is out of reach."""
        from planning.trajectory import plan_cartesian_line

        q = np.asarray(q_rad, dtype=np.float64)
        T = self._robot.fk(q) @ self._T_ft
        T[2, 3] += self.config.retreat_m
        line = plan_cartesian_line(self._robot, q, T, T_flange_tcp=self._T_ft, step_m=0.02)
        if not line.ok:
            log.warning("retreat_unplanned", role=role, reason=line.reason)
            return ()
        wps = tuple(tuple(float(v) for v in row) for row in line.q_rad[1:])
        return (Segment(role, JointPath(wps, 0.3, "retreat")),) if wps else ()

    def home(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """One joint move to the home configuration."""
        return (Segment(role, JointPath((tuple(self.config.home_rad),), 1.0, "home")),)


class HostMilling:
    """``states.services.Milling``: the clamp deflection the simulator saw during the cut."""

    def __init__(self, read_error_m: Callable[[], float]) -> None:
        self._read = read_error_m

    def joint_error_m(self, joint_id: str) -> float:
        """Largest deflection of the held log during the last spindle-on period (m)."""
        return float(self._read())
