"""The cells' perception service behind ``states.services.Perception``.

- ``CellPerception``: one frame from the cell camera; ``source = "ground_truth"`` takes
  the instance masks the simulated camera renders (the labels are the rendered classes),
  ``"model"`` takes the masks and classes of ``perception.infer.Detector`` with the
  shipped weights. Either way the 3-D comes from the mask and the *measured* depth
  through ``T_base_cam`` (``perception.geometry``), never from the world's true poses,
  so the localisation error is real. Tools: ``perception.localize.localize_tool`` on the
  bed gives the pose (principal axis, toward the bulkier end), extent and centre of the
  seen volume; the silhouette points go along in ``Target.seen`` so the planner can
  measure the width where it grasps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import DriverError, PerceptionError
from drivers.base import Camera, CameraIntrinsics, RGBDFrame
from perception.heap import TrayWalls
from perception.localize import BedConfig, ToolLocalizerConfig
from states.services import UNKNOWN_LABEL, Outline, Percept, Seen, Target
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
    # Two of the model's masks are one object when this share of the smaller lies inside
    # the larger: the detector's NMS keeps boxes of different classes apart, and a tool it
    # is unsure of comes out twice (B25 scene 11604: one pair of pliers as "wrench" 0.5x
    # and "pliers"; the wrench job carried it, the pliers job then found its tool gone).
    # The higher score is kept, as one target; the other is logged (``class_conflict``).
    same_object_overlap: float = 0.7
    # Unrecognised relief is offered as an unknown target to pick and weigh only when it
    # is shaped like a tool: this long at least, and this many times as long as wide.
    # Two ballast stones side by side (each 3-7 cm, up to 0.45 kg) make a region of up to
    # 14 cm, not this elongated; a stone weighed as a wrench must never be booked one.
    unknown_min_length_m: float = 0.15
    unknown_min_elongation: float = 2.5
    # The bed's tray ([layout.bed_tray]): its walls' points, grown by ``tray_margin_m``,
    # are never a tool's mask nor an unrecognised object, but still points the jaws and
    # the arm must clear. The first look checks that the camera sees all of the tray
    # (``perception.heap.bed_out_of_view``). None: no tray, all the view is bed.
    tray: TrayWalls | None = None
    tray_margin_m: float = 0.012

    def localizer(self) -> ToolLocalizerConfig:
        """``perception.localize`` on this bed (no image-border check: the whole bed is in
        view, which the first look checks where the bed's tray is known, and a tool at its
        edge is still picked)."""
        bed = BedConfig(self.bed_z_m, self.min_height_m, self.min_points, self.max_points_kept)
        return ToolLocalizerConfig(border_px=0, bed=bed)


def box_height_mask(
    frame: RGBDFrame,
    box_xyxy_px: tuple[float, float, float, float],
    T_base_cam: FloatArray,
    bed_z_m: float,
    min_height_m: float,
    max_height_m: float = math.inf,
    close_px: int = 5,
    min_px: int = 40,
    tray: TrayWalls | None = None,
    tray_margin_m: float = 0.0,
) -> NDArray[np.bool_] | None:
    """The object's mask inside a detector's box, from the measured depth: the pixels that
    stand between ``min_height_m`` and ``max_height_m`` above the bed (the arm reaching
    into the box stands higher) and, with the bed's ``tray``, off its walls (grown by
    ``tray_margin_m``: a wall in the box is not the tool), closed over depth holes and
    small gaps, the largest connected part kept (a stone or a neighbour's corner in the
    box drops out). ``None`` when less than ``min_px`` pixels stand up.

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
        p_base = transform_points(T_base_cam, pixels_to_camera(uv, d[vv, uu], frame.intrinsics))
        h_m = p_base[:, 2] - bed_z_m
        stands = (h_m > min_height_m) & (h_m < max_height_m)
        if tray is not None:
            stands &= ~tray.wall_mask(p_base, bed_z_m, tray_margin_m)
        up[vv, uu] = stands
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


def off_the_walls(
    frame: RGBDFrame,
    mask: NDArray[np.bool_],
    T_base_cam: FloatArray,
    bed_z_m: float,
    min_height_m: float,
    tray: TrayWalls,
    tray_margin_m: float,
    min_px: int = 40,
    min_share: float = 0.3,
) -> NDArray[np.bool_] | None:
    """A segmenter's ``mask`` without the pixels of the bed tray's walls (grown by
    ``tray_margin_m``; ``TrayWalls.wall_mask``), or None when the mask is the wall's: of
    its pixels that stand over the bed, fewer than ``min_px`` or under ``min_share`` lie
    off the walls. A mask with nothing standing is returned as it is (the localiser
    judges its depth).

    The model never saw the tray in training, and it takes a stretch of wall for a wrench:
    A42 (scenario A) planned 25 of its 86 grasps on a wall, each closing the jaws at
    20 mm (the wall's thickness) and "slipping" in the hold. A tool against a wall keeps
    its own pixels, and one lying on a wall stands higher than it and keeps all of them.
    """
    from perception.geometry import pixels_to_base

    vv, uu = np.nonzero(mask)
    if vv.size == 0:
        return mask
    d = np.asarray(frame.depth_m, dtype=np.float64)[vv, uu]
    ok = np.isfinite(d) & (d > 0.0)
    if not np.any(ok):
        return mask
    uv = np.column_stack([uu[ok], vv[ok]]).astype(np.float64)
    p_base = pixels_to_base(uv, d[ok], frame.intrinsics, T_base_cam)
    stands = p_base[:, 2] - bed_z_m > min_height_m
    wall = tray.wall_mask(p_base, bed_z_m, tray_margin_m)
    n_stand = int(np.count_nonzero(stands))
    if n_stand == 0:
        return mask
    kept = int(np.count_nonzero(stands & ~wall))
    if kept < min_px or kept < min_share * n_stand:
        return None
    out = np.array(mask, dtype=bool, copy=True)
    out[vv[ok][wall], uu[ok][wall]] = False
    return out


# (key, label, score, mask, outline) of one object in a frame.
_Mask = tuple[str, str, float, NDArray[np.bool_], Outline]


def one_per_object(masks: list[_Mask], overlap: float) -> list[_Mask]:
    """``masks`` with each object once: highest score first, a mask whose share
    ``overlap`` or more (of the smaller of the two) lies inside a kept one is the same
    object seen again and is dropped (logged as ``class_conflict`` when its class
    differs). The kept masks keep their order."""
    kept: list[int] = []
    areas = [int(m[3].sum()) for m in masks]
    for i in sorted(range(len(masks)), key=lambda j: -masks[j][2]):
        key, label, score, mask, _ = masks[i]
        same = None
        for j in kept:
            small = min(areas[i], areas[j])
            if small and int(np.logical_and(mask, masks[j][3]).sum()) >= overlap * small:
                same = j
                break
        if same is None:
            kept.append(i)
            continue
        k_key, k_label, k_score = masks[same][:3]
        log.info(
            "class_conflict" if k_label != label else "duplicate_mask",
            kept=f"{k_label} {k_key} {k_score:.2f}",
            dropped=f"{label} {key} {score:.2f}",
        )
    return [masks[i] for i in sorted(kept)]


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
        self._localizer = self._cfg.localizer()
        self._detector = detector
        self._log_localiser = log_localiser
        self._frames = 0  # detections are keyed per frame: "f<frame>d<index>"
        # Where the last look's unrecognised regions lay (xy, base frame): a region there
        # is still one a little shorter (``HeapConfig.region_keep_share``).
        self._regions_xy_m: tuple[tuple[float, float], ...] = ()
        if log_depth_frames < 1:
            raise PerceptionError(f"log_depth_frames must be >= 1, got {log_depth_frames}")
        self._log_depth_frames = log_depth_frames
        self._bed_unseen: tuple[tuple[float, float, float], ...] | None = None  # first look

    def check_bed_in_view(self, intrinsics: CameraIntrinsics) -> None:
        """``PerceptionError`` naming the bed's edge points the camera does not see (the
        inside of ``ToolPerceptionConfig.tray``, its walls' tops included): where part of
        the bed is out of view an empty view is not an empty bed. Nothing to check
        without a tray."""
        tray = self._cfg.tray
        if tray is None:
            return
        if self._bed_unseen is None:
            from perception.heap import bed_out_of_view

            self._bed_unseen = bed_out_of_view(
                tray.inner_xy_m, tray.wall_height_m, intrinsics, self._T_base_cam,
                self._cfg.bed_z_m,
            )  # fmt: skip
        if self._bed_unseen:
            x0, x1, y0, y1 = tray.inner_xy_m
            shown = ", ".join(f"({x:.3f}, {y:.3f}, {z:.3f})" for x, y, z in self._bed_unseen[:4])
            raise PerceptionError(
                f"the bed (tray inside x {x0:.3f}..{x1:.3f} m, y {y0:.3f}..{y1:.3f} m, walls "
                f"{tray.wall_height_m * 1e3:.0f} mm) is not all in the camera's view: "
                f"{len(self._bed_unseen)} of its edge points are not seen, e.g. {shown} m; "
                "an empty view would not prove an empty bed. Aim the camera at all of it "
                "or set [layout.bed_tray] inner_xy_m to what it sees."
            )

    def perceive(self, cell: CellKind, timeout_s: float) -> Percept:
        """One frame, masks, localisation; ``quality_ok`` False when nothing has depth.
        The tool cell's first look checks that the bed is all in view
        (``check_bed_in_view``)."""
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
        self.check_bed_in_view(frame.intrinsics)
        frames = 1
        depths = [frame.depth_m]
        while True:
            masks, low_scored = self._masks(frame)
            masks = masks or low_scored
            located: list[tuple[int, Target]] = []
            for i, (key, label, score, mask, outline) in enumerate(masks):
                t = self._tool_target(frame, key, label, score, mask, outline)
                if t is not None:
                    located.append((i, t))
            if masks or frames >= max(self._cfg.empty_confirm_frames, 1):
                break
            frame = self._camera.capture(timeout_s)  # nothing seen: look again first
            depths.append(frame.depth_m)
            frames += 1
        if not masks and len(depths) > 1:
            # The bed looks empty: whether it is, its relief says from the mean depth of
            # every frame looked at (noise down by their root). One frame's relief of a
            # 5 mm thin wrench was a third of it, too broken to be a region, and the run
            # ended in Done with it on the bed (A34 scene 21703); over four, three quarters.
            from perception.geometry import temporal_mean_depth

            frame = replace(frame, depth_m=temporal_mean_depth(depths))
        targets, regions, unknown, relief = self._in_heap(frame, masks, located)
        missed = len(masks) - len(targets)
        quality_ok = not masks or bool(targets)
        detail = f"{missed} of {len(masks)} masks without enough depth" if missed else ""
        return Percept(tuple(targets), quality_ok, frames, self.source, detail,
                       unrecognised=regions, relief_base_m=relief, unknown=unknown)  # fmt: skip

    def _in_heap(
        self, frame: RGBDFrame, masks: list[_Mask], located: list[tuple[int, Target]]
    ) -> tuple[list[Target], tuple[str, ...], tuple[Target, ...], FloatArray]:
        """The located tools with what the heap says of each (``perception.heap``): the
        other objects' measured points the jaws must clear, the targets lying on it; the
        tool-sized relief no mask explains (the simulator renders its stones into
        the background, so a stone is unrecognised relief here as on a real bed), as
        text and localised as ``UNKNOWN_LABEL`` targets where its depth allows; and all
        the relief, thinned."""
        from perception.heap import HeapConfig, HeapView

        cfg = self._cfg
        heap_cfg = HeapConfig(
            cfg.bed_z_m, cfg.min_height_m, cfg.max_height_m,
            tray=cfg.tray, tray_margin_m=cfg.tray_margin_m,
        )  # fmt: skip
        names = [f"{label} {key}" for key, label, _, _, _ in masks]
        heap = HeapView.of(frame, self._T_base_cam, [m for _, _, _, m, _ in masks], heap_cfg)
        under = heap.lies_on()
        out = []
        for i, t in located:
            obs, ids = heap.obstacles_for(i, t.p_base_m)
            seen = replace(t.seen, obstacles_base_m=obs, obstacle_ids=ids,
                           obstacle_names=tuple(names),
                           under=tuple(names[j] for j in sorted(under[i])))  # fmt: skip
            out.append(replace(t, seen=seen))
        regions = heap.unrecognised_regions(seen_xy_m=self._regions_xy_m)
        self._regions_xy_m = tuple((r.centre_base_m[0], r.centre_base_m[1]) for r in regions)
        unknown = []
        if regions:
            log.info("unrecognised_relief", regions=[r.text() for r in regions])
        # With stable keys (ground truth) every tool has its mask: what is left is no work.
        for k, r in enumerate(() if self.source == "ground_truth" else regions):
            if r.length_m < cfg.unknown_min_length_m or (
                r.length_m < cfg.unknown_min_elongation * r.width_m
            ):
                continue
            assert r.mask is not None
            found = self._tool_target(frame, f"f{self._frames}r{k}", UNKNOWN_LABEL, 0.0,
                                      r.mask, Outline.RELIEF)  # fmt: skip
            if found is None:
                continue
            obs, ids = heap.obstacles_for(-1, found.p_base_m, r.mask)
            seen = replace(found.seen, obstacles_base_m=obs, obstacle_ids=ids,
                           obstacle_names=tuple(names))  # fmt: skip
            unknown.append(replace(found, seen=seen))
        return out, tuple(r.text() for r in regions), tuple(unknown), heap.relief_points()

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
        rendered or segmented mask, ``relief`` for a box-only detection's depth relief.
        The model's detections of one object are one (``one_per_object``)."""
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
                rendered.append((str(i), self._names[cid], 1.0, inst == i, Outline.MASK))
            return rendered, []
        dets = self._detector.detect(frame.rgb)
        self._frames += 1
        out: list[_Mask] = []
        floor = min(self._cfg.min_score, self._cfg.min_score_when_empty)
        for k, d in enumerate(dets):
            if d.score < floor or d.class_name not in self._names:
                continue
            mask: NDArray[np.bool_] | None = None
            outline = Outline.MASK
            if d.mask is not None:
                mask = np.asarray(d.mask, dtype=bool)
                if self._cfg.tray is not None:
                    mask = off_the_walls(
                        frame, mask, self._T_base_cam, self._cfg.bed_z_m,
                        self._cfg.min_height_m, self._cfg.tray, self._cfg.tray_margin_m,
                    )  # fmt: skip
                    if mask is None:
                        log.info("detection_on_tray_wall", label=d.class_name,
                                 score=round(float(d.score), 3), box=d.box_xyxy_px)  # fmt: skip
                        continue
            else:
                outline = Outline.RELIEF  # a detection-only model: what stands up in the box
                mask = box_height_mask(
                    frame, d.box_xyxy_px, self._T_base_cam, self._cfg.bed_z_m,
                    self._cfg.min_height_m, self._cfg.max_height_m,
                    tray=self._cfg.tray, tray_margin_m=self._cfg.tray_margin_m,
                )  # fmt: skip
            if mask is None:
                log.info("detection_without_relief", label=d.class_name, box=d.box_xyxy_px)
                continue
            # A detection's index means nothing in the next frame: a key unique to this
            # frame makes the job book match jobs to detections by label and position.
            out.append((f"f{self._frames}d{k}", d.class_name, float(d.score), mask, outline))
        rows = one_per_object(out, self._cfg.same_object_overlap)
        return ([r for r in rows if r[2] >= self._cfg.min_score],
                [r for r in rows if r[2] < self._cfg.min_score])  # fmt: skip

    def _tool_target(
        self,
        frame: RGBDFrame,
        key: str,
        label: str,
        score: float,
        mask: NDArray[np.bool_],
        outline: Outline = Outline.MASK,
    ) -> Target | None:
        """The tool under ``mask``, localised on the bed (``perception.localize``)."""
        from perception.localize import localize_tool

        box = (0.0, 0.0, float(mask.shape[1]), float(mask.shape[0]))
        loc = localize_tool(
            _MaskedDetection(label, score, box, mask),
            frame.depth_m,
            frame.intrinsics,
            self._T_base_cam,
            self._localizer,
        )
        if not loc.quality_ok or loc.T_base_obj is None:
            return None
        seen = Seen(points_base_m=loc.points_base_m, com_base_m=loc.com_base_m, outline=outline)
        return Target(key, label, score, np.array(loc.T_base_obj), loc.extent_m, seen)


@dataclass(frozen=True)
class _MaskedDetection:
    """A mask and its class, as ``perception.localize.localize_tool`` takes a detection."""

    class_name: str
    score: float
    box_xyxy_px: tuple[float, float, float, float]
    mask: NDArray[np.bool_]
