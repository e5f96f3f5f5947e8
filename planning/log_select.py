"""Online log grasp selection: the stored candidates, moved into the scene, first that works.

Paper 000's third step: the candidates planned ahead (``planning.log_grasp``) are
carried into the scene by the registered log pose ``T_base_log`` (the cell frame that
perception and the robots share; KUKA #1 stands at
``MillingStation.T_world_handling_base`` in it). In rank order, each candidate is
checked: it passed the offline screening, the rail is above the log (the gripper comes
from above, not through the infeed), KUKA #1 reaches the grasp and the pre-grasp
(backed off along the grasp z toward the flange) on one IK branch, trying the
gripper's θ joint options, and every joint's milling pose is still reachable. The
first that passes is chosen; when none does the result says ``ik_unreachable``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import structlog
from numpy.typing import ArrayLike, NDArray

from common.errors import PlanningError
from common.frames import invert_T, make_T
from planning.kinematics import KR270, RobotKinematics
from planning.log_grasp import (
    DualGripperGeometry,
    LogGraspCandidate,
    LogGraspConfig,
    LogGraspProblem,
    MillingStation,
)
from planning.log_model import LogModel

log = structlog.get_logger()
FloatArray = NDArray[np.float64]
REASON_IK_UNREACHABLE = "ik_unreachable"
REJECT_OFFLINE = "infeasible_offline"
REJECT_APPROACH = "approach_blocked"
REJECT_IK = "ik_unreachable"
REJECT_MILLING = "milling_unreachable"


@dataclass(frozen=True)
class LogSelectConfig:
    """Cell geometry and the online checks."""

    gripper: DualGripperGeometry = field(default_factory=DualGripperGeometry)
    station: MillingStation = field(default_factory=MillingStation)
    approach_offset_m: float = 0.15
    max_rail_tilt_rad: float = math.radians(75.0)  # grasp z against the cell's up
    up_base: tuple[float, float, float] = (0.0, 0.0, 1.0)
    skip_offline_infeasible: bool = True
    check_milling: bool = True


@dataclass(frozen=True)
class LogGraspSelection:
    """The chosen grasp in the scene, or why there is none."""

    ok: bool
    reason: str  # "" | "ik_unreachable"
    index: int  # position in the candidate list, -1 when none
    candidate: LogGraspCandidate | None
    T_base_grasp: FloatArray  # (4, 4)
    T_base_flange: FloatArray  # KUKA #1 flange at the grasp, cell frame
    q_grasp_rad: FloatArray  # (6,), empty when not ok
    q_pregrasp_rad: FloatArray  # (6,), empty when not ok
    gripper_theta_rad: float
    rejections: tuple[tuple[int, str], ...]


def _ro(a: ArrayLike) -> FloatArray:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


def select_log_grasp(
    candidates: Sequence[LogGraspCandidate],
    T_base_log: FloatArray,
    model: LogModel,
    config: LogSelectConfig | None = None,
    q_current_rad: ArrayLike | None = None,
    kinematics: RobotKinematics = KR270,
) -> LogGraspSelection:
    """Choose the best candidate that KUKA #1 can execute for the log at ``T_base_log``."""
    cfg = config or LogSelectConfig()
    T_base_log = np.asarray(T_base_log, dtype=np.float64)
    if T_base_log.shape != (4, 4):
        raise PlanningError(f"T_base_log must be (4, 4), got {T_base_log.shape}")
    up = np.asarray(cfg.up_base, dtype=np.float64)
    up /= np.linalg.norm(up)
    T_robot_base = invert_T(cfg.station.T_world_handling_base)
    q_ref = np.asarray(
        kinematics.home_rad if q_current_rad is None else q_current_rad, dtype=np.float64
    )
    T_back = make_T(np.eye(3), np.array([0.0, 0.0, cfg.approach_offset_m]))
    problem = (
        LogGraspProblem(model, LogGraspConfig(gripper=cfg.gripper, station=cfg.station))
        if cfg.check_milling and model.design_joints
        else None
    )
    rejections: list[tuple[int, str]] = []
    for i, cand in enumerate(candidates):
        if cfg.skip_offline_infeasible and not cand.feasible:
            rejections.append((i, REJECT_OFFLINE))
            continue
        T_base_grasp = T_base_log @ cand.T_log_grasp
        if float(T_base_grasp[:3, 2] @ up) < math.cos(cfg.max_rail_tilt_rad):
            rejections.append((i, REJECT_APPROACH))
            continue
        found = None
        for q_theta in cfg.station.gripper_theta_options_rad:
            T_gf = cfg.gripper.T_grasp_flange(q_theta)
            grasp, pre = kinematics.ik_batch(
                np.stack(
                    [
                        T_robot_base @ T_base_grasp @ T_gf,
                        T_robot_base @ T_base_grasp @ T_back @ T_gf,
                    ]
                ),
                q_ref,
            )
            if grasp.ok and pre.ok:
                q_g = grasp.best_rad
                sols = pre.solutions_rad
                q_p = sols[int(np.argmin(np.linalg.norm(sols - q_g, axis=1)))]
                found = (q_theta, q_g, q_p, T_base_grasp @ T_gf)
                break
        if found is None:
            rejections.append((i, REJECT_IK))
            continue
        if problem is not None and problem.reach_violation(cand.T_log_grasp[None])[0] > 0:
            rejections.append((i, REJECT_MILLING))
            continue
        q_theta, q_g, q_p, T_base_flange = found
        log.info(
            "log_grasp_selected",
            log_id=model.log_id,
            index=i,
            score=round(cand.score, 4),
            gripper_theta_rad=round(q_theta, 4),
            rejected=len(rejections),
        )
        return LogGraspSelection(
            ok=True,
            reason="",
            index=i,
            candidate=cand,
            T_base_grasp=_ro(T_base_grasp),
            T_base_flange=_ro(T_base_flange),
            q_grasp_rad=_ro(q_g),
            q_pregrasp_rad=_ro(q_p),
            gripper_theta_rad=float(q_theta),
            rejections=tuple(rejections),
        )
    reason = REASON_IK_UNREACHABLE  # also for an empty list: the fault cause the machine knows
    log.info("log_grasp_unselectable", log_id=model.log_id, reason=reason, rejected=len(rejections))
    return LogGraspSelection(
        ok=False,
        reason=reason,
        index=-1,
        candidate=None,
        T_base_grasp=_ro(np.eye(4)),
        T_base_flange=_ro(np.eye(4)),
        q_grasp_rad=_ro(np.zeros(0)),
        q_pregrasp_rad=_ro(np.zeros(0)),
        gripper_theta_rad=0.0,
        rejections=tuple(rejections),
    )
