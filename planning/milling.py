"""Half-lap pocket milling (paper 000): toolpaths, presentation, and KUKA #2 joint paths.

A half-lap joint is a pocket with a linear profile: a flat floor ``depth_m`` (≤ 50 mm)
below the mean surface, walls ``width_m`` apart along the log, running through the
log across it. It is cleared level by level (``step_down_m``), each level by straight
zig-zag passes across the log (the feed direction), ``stepover`` apart; the cutter's
centre stays ``cutter radius`` inside the walls and runs out past both sides.

Frames: the path is generated in the pocket frame (``LogModel.T_log_joint``: z out
of the pocket, x along the log) and returned in the log frame. At the milling station
KUKA #1 presents the log so the pocket frame sits on the station frame (optionally
turned by a presentation yaw about the pocket normal); the cutter tip then follows the
path with its axis along −z of the pocket, and KUKA #2's joint path comes from
``planning.kinematics.KR270``, each sample taking the solution nearest the previous.
Feed 400–500 mm/min by species, spindle 18,000 rpm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import PlanningError
from common.frames import invert_T, make_T, rot_z
from planning.kinematics import KR270, RobotKinematics
from planning.log_grasp import DualGripperGeometry, MillingStation
from planning.log_model import MAX_JOINT_DEPTH_M, HalfLapJoint, LogModel

log = structlog.get_logger()
FloatArray = NDArray[np.float64]


class MillingReason(StrEnum):
    """Why a half-lap joint has no milling plan (OK when it has one)."""

    OK = ""
    IK_UNREACHABLE = "ik_unreachable"  # no presentation gives a continuous in-reach path


FEED_RANGE_MM_MIN = (400.0, 500.0)
# Cutter axis along −z of the pocket frame, x along the log.
_R_POCKET_TOOL = np.column_stack([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class MillingConfig:
    """Cutter, cutting strategy, speeds and the cell geometry used for the joint paths."""

    cutter_diameter_m: float = 0.02
    step_down_m: float = 0.01
    stepover_ratio: float = 0.6
    sample_spacing_m: float = 0.005
    safe_height_m: float = 0.03  # above the highest scanned surface at the pocket
    spindle_rpm: float = 18000.0
    max_joint_step_rad: float = 0.25  # continuity limit between path samples
    station: MillingStation = field(default_factory=MillingStation)
    gripper: DualGripperGeometry = field(default_factory=DualGripperGeometry)


@dataclass(frozen=True)
class MillingPlan:
    """Toolpath and joint paths for one half-lap joint."""

    joint: HalfLapJoint
    ok: bool
    reason: MillingReason
    path_log_m: FloatArray  # (n, 3) cutter-tip positions in the log frame
    is_cut: NDArray[np.bool_]  # (n,) True on feed moves, False on approach/retract
    q_milling_rad: FloatArray  # (n, 6) KUKA #2, empty when not ok
    feed_m_s: float
    spindle_rpm: float
    presentation_yaw_rad: float
    T_world_log: FloatArray  # the log pose while this joint is milled
    q_handling_rad: FloatArray  # (6,) KUKA #1 presenting the log, empty when not ok
    gripper_theta_rad: float

    @property
    def cut_length_m(self) -> float:
        """Length of the feed moves."""
        p = self.path_log_m
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        return float(np.sum(seg[self.is_cut[1:] & self.is_cut[:-1]]))

    @property
    def cut_time_s(self) -> float:
        """Time spent on feed moves at the planned feed."""
        return self.cut_length_m / self.feed_m_s


def feed_m_s_for(model: LogModel) -> float:
    """Species feed, clamped to paper 000's 400–500 mm/min."""
    mm_min = float(np.clip(model.species.feed_mm_min, *FEED_RANGE_MM_MIN))
    return mm_min / 1000.0 / 60.0


def _ro(a: FloatArray) -> FloatArray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def pocket_toolpath(
    joint: HalfLapJoint, cfg: MillingConfig, top_z_m: float = 0.0
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Cutter-tip path in the pocket frame and its cut mask.

    ``top_z_m`` is the highest surface above the pocket origin (bark, knots); passes
    start from ``safe_height_m`` above it.
    """
    if not 0.0 < joint.depth_m <= MAX_JOINT_DEPTH_M:
        raise PlanningError(f"half-lap depth {joint.depth_m} m outside (0, 0.05]")
    r_c = 0.5 * cfg.cutter_diameter_m
    if joint.width_m < cfg.cutter_diameter_m:
        raise PlanningError(f"pocket width {joint.width_m} m below the cutter diameter")
    if not 0.0 < cfg.stepover_ratio <= 1.0 or cfg.step_down_m <= 0.0:
        raise PlanningError("stepover ratio must lie in (0, 1] and step-down be positive")
    half_w = 0.5 * joint.width_m - r_c
    n_pass = max(int(np.ceil(2 * half_w / (cfg.stepover_ratio * cfg.cutter_diameter_m))), 0) + 1
    xs = np.linspace(-half_w, half_w, n_pass) if half_w > 0 else np.zeros(1)
    y_end = 0.5 * joint.length_m + r_c
    n_y = max(int(np.ceil(2 * y_end / cfg.sample_spacing_m)), 1) + 1
    ys = np.linspace(-y_end, y_end, n_y)
    n_lvl = int(np.ceil(joint.depth_m / cfg.step_down_m - 1e-9))
    levels = -np.minimum(np.arange(1, n_lvl + 1) * cfg.step_down_m, joint.depth_m)
    pts: list[FloatArray] = []
    cut: list[bool] = []
    safe = top_z_m + cfg.safe_height_m
    forward = True
    for z in levels:
        for x in xs:
            line = ys if forward else ys[::-1]
            pts.append(np.column_stack([np.full(n_y, x), line, np.full(n_y, z)]))
            cut.extend([True] * n_y)
            forward = not forward
    path = np.vstack(pts)
    start = np.array([[path[0, 0], path[0, 1], safe]])
    end = np.array([[path[-1, 0], path[-1, 1], safe]])
    path = np.vstack([start, path, end])
    mask = np.array([False, *cut, False])
    return path, mask


def plan_joint_milling(
    model: LogModel,
    joint: HalfLapJoint,
    T_log_grasp: FloatArray,
    config: MillingConfig | None = None,
    kinematics: RobotKinematics = KR270,
) -> MillingPlan:
    """Plan one joint: toolpath, presentation by KUKA #1, joint path of KUKA #2."""
    cfg = config or MillingConfig()
    st = cfg.station
    T_log_joint = model.T_log_joint(joint)
    # Highest scanned surface over the pocket footprint, in the pocket frame.
    P = model.surface_points_m @ T_log_joint[:3, :3] - T_log_joint[:3, 3] @ T_log_joint[:3, :3]
    over = (np.abs(P[:, 0]) < 0.5 * joint.width_m + 0.01) & (P[:, 2] > 0.0)
    top = float(P[over, 2].max()) if over.any() else 0.0
    path_j, is_cut = pocket_toolpath(joint, cfg, top)
    path_log = path_j @ T_log_joint[:3, :3].T + T_log_joint[:3, 3]
    feed = feed_m_s_for(model)
    T_b2_world = invert_T(st.T_world_milling_base)
    T_tcp_flange = invert_T(st.T_flange_spindle_tcp)
    T_b1_world = invert_T(st.T_world_handling_base)
    T_joint_log = invert_T(T_log_joint)
    empty6 = np.zeros((0, 6))
    for yaw in st.presentation_yaws_rad:
        T_world_joint = st.T_world_station @ make_T(rot_z(yaw), np.zeros(3))
        T_world_log = T_world_joint @ T_joint_log
        # KUKA #1: the flange holding the grasp, trying the gripper's θ joint options.
        q_hand, theta_used = None, 0.0
        for q_theta in st.gripper_theta_options_rad:
            T_b1_flange = (
                T_b1_world @ T_world_log @ T_log_grasp @ cfg.gripper.T_grasp_flange(q_theta)
            )
            r = kinematics.ik(T_b1_flange)
            if r.ok:
                q_hand, theta_used = r.best_rad, q_theta
                break
        if q_hand is None:
            continue
        poses = np.empty((len(path_j), 4, 4))
        poses[:] = np.eye(4)
        poses[:, :3, :3] = _R_POCKET_TOOL
        poses[:, :3, 3] = path_j
        T_b2_flange = T_b2_world @ T_world_joint @ poses @ T_tcp_flange
        results = kinematics.ik_batch(T_b2_flange)
        if not all(res.ok for res in results):
            continue
        q_path = np.empty((len(results), 6))
        q_prev = np.asarray(kinematics.home_rad, dtype=np.float64)
        for i, res in enumerate(results):
            sols = res.solutions_rad
            q_prev = sols[int(np.argmin(np.linalg.norm(sols - q_prev, axis=1)))]
            q_path[i] = q_prev
        step = np.abs(np.diff(q_path, axis=0)).max() if len(q_path) > 1 else 0.0
        if step > cfg.max_joint_step_rad:
            continue
        plan = MillingPlan(
            joint=joint,
            ok=True,
            reason=MillingReason.OK,
            path_log_m=_ro(path_log),
            is_cut=is_cut,
            q_milling_rad=_ro(q_path),
            feed_m_s=feed,
            spindle_rpm=cfg.spindle_rpm,
            presentation_yaw_rad=float(yaw),
            T_world_log=_ro(T_world_log),
            q_handling_rad=_ro(np.asarray(q_hand)),
            gripper_theta_rad=float(theta_used),
        )
        log.info(
            "milling_planned",
            log_id=model.log_id,
            s_m=round(joint.s_m, 4),
            depth_m=joint.depth_m,
            samples=len(path_log),
            cut_time_s=round(plan.cut_time_s, 1),
            feed_m_s=round(feed, 6),
        )
        return plan
    log.info("milling_unreachable", log_id=model.log_id, s_m=round(joint.s_m, 4))
    return MillingPlan(
        joint=joint,
        ok=False,
        reason=MillingReason.IK_UNREACHABLE,
        path_log_m=_ro(path_log),
        is_cut=is_cut,
        q_milling_rad=_ro(empty6),
        feed_m_s=feed,
        spindle_rpm=cfg.spindle_rpm,
        presentation_yaw_rad=0.0,
        T_world_log=_ro(np.eye(4)),
        q_handling_rad=_ro(np.zeros(0)),
        gripper_theta_rad=0.0,
    )


def plan_log_milling(
    model: LogModel,
    T_log_grasp: FloatArray,
    config: MillingConfig | None = None,
    kinematics: RobotKinematics = KR270,
) -> tuple[MillingPlan, ...]:
    """One ``MillingPlan`` per design joint, in the model's joint order."""
    return tuple(
        plan_joint_milling(model, j, T_log_grasp, config, kinematics) for j in model.design_joints
    )
