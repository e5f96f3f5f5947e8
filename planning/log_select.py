"""Online log grasp selection: the stored candidates, moved into the scene, first that works.

Paper 000's third step: the candidates planned ahead (``planning.log_grasp``) are
carried into the scene by the registered log pose ``T_base_log`` (the cell frame that
perception and the robots share; KUKA #1 stands at
``MillingStation.T_world_handling_base`` in it). In rank order, each candidate is
checked: it passed the offline screening, the rail is above the log (the gripper comes
from above, not through the infeed), the opened jaws clear the scene (``GraspScene``:
on the way down from the pre-grasp and at the grasp, no pad, carriage or rail part
comes within ``jaw_clearance_m`` of the surface the log lies on, of another log's
measured points or of the log itself), KUKA #1 reaches the grasp and the pre-grasp
(backed off along the grasp z toward the flange) on one IK branch, trying the
gripper's θ joint options, and every joint's milling pose is still reachable. The
first that passes is chosen; when none does the result says ``ik_unreachable``.

A log lying on a table can only be taken from straight above: the jaws hang 6 cm
below the gripper's axis, so a rail tilted by more than a few degrees about the log
drives the lower pad into the table (the jaw is pushed shut and jams). The offline
angle θ is chosen before anyone knows how the log will roll, so ``upright_variants``
gives each stored candidate's (d, L) with θ turned so the rail stands straight above
the log as it lies, screened again by the offline constraints; the planner offers
them after the stored candidates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum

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
from planning.moead import violation

log = structlog.get_logger()
FloatArray = NDArray[np.float64]


class LogSelectReason(StrEnum):
    """Why no stored grasp of a log can be used in the scene (OK when one can)."""

    OK = ""
    IK_UNREACHABLE = "ik_unreachable"  # every candidate was rejected (or there were none)


REJECT_OFFLINE = "infeasible_offline"
REJECT_APPROACH = "approach_blocked"
REJECT_IK = "ik_unreachable"
REJECT_MILLING = "milling_unreachable"
REJECT_JAWS_FLOOR = "jaws_on_floor"
REJECT_JAWS_NEIGHBOUR = "jaws_on_neighbour"
REJECT_JAWS_LOG = "jaws_on_log"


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
    open_width_m: float = 0.20  # the jaws' opening on the way down
    jaw_clearance_m: float = 0.01  # least gap of the opened gripper to anything in the scene
    # The jaws close this far above the log axis (along the grasp z); over a thin part
    # of the log the grasp goes up to ``grasp_raise_max_m`` so the pads clear the floor
    # (the pads reach 6 cm below the gripper's axis: at 4.5 cm they still reach 1.5 cm
    # below the log's widest line).
    grasp_raise_m: float = 0.0
    grasp_raise_max_m: float = 0.0


@dataclass(frozen=True)
class GraspScene:
    """What the opened gripper must clear around the log it takes (cell frame).

    ``floor_z_m``: the top of the surface the log lies on (None: not checked);
    ``obstacles_base_m``: measured points (n, 3) of everything else in view, e.g. the
    other logs on the infeed.
    """

    floor_z_m: float | None = None
    obstacles_base_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class LogGraspSelection:
    """The chosen grasp in the scene, or why there is none."""

    ok: bool
    reason: LogSelectReason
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


def gripper_boxes(
    gripper: DualGripperGeometry, spacing_m: float, open_width_m: float
) -> tuple[FloatArray, FloatArray]:
    """The opened gripper as boxes in the grasp frame: centres (k, 3) and half sizes
    (k, 3) of the four jaw pads, the two carriages and the rail."""
    g = gripper
    x = 0.5 * float(np.clip(spacing_m, g.jaw_distance_min_m, g.jaw_distance_max_m))
    y = 0.5 * open_width_m + 0.5 * g.pad_thickness_m
    pad_half = (0.5 * g.pad_width_m, 0.5 * g.pad_thickness_m, 0.5 * g.pad_height_m)
    z_carriage = g.carriage_bottom_above_axis_m + g.carriage_half_height_m
    carriage_half = (g.carriage_half_length_m, g.carriage_half_width_m, g.carriage_half_height_m)
    centres = [(sx * x, sy * y, g.pad_centre_above_axis_m) for sx in (-1, 1) for sy in (-1, 1)]
    halves = [pad_half] * 4
    centres += [(-x, 0.0, z_carriage), (x, 0.0, z_carriage), (0.0, 0.0, g.rail_above_axis_m)]
    halves += [carriage_half, carriage_half,
               (0.5 * g.rail_length_m, g.rail_half_width_m, g.rail_half_height_m)]  # fmt: skip
    return np.array(centres), np.array(halves)


def _up_T(dz_m: float) -> FloatArray:
    return make_T(np.eye(3), np.array([0.0, 0.0, dz_m]))


def _lowest_z(T_base_grasp: FloatArray, boxes: tuple[FloatArray, FloatArray], dz_m: float) -> float:
    """Height of the gripper's lowest point with the grasp moved ``dz_m`` along its z."""
    centres, halves = boxes
    R, t = T_base_grasp[:3, :3], T_base_grasp[:3, 3] + dz_m * T_base_grasp[:3, 2]
    return float((centres @ R[2] + t[2] - np.abs(R[2]) @ halves.T).min())


def jaw_clearance(
    T_base_grasp: FloatArray,
    boxes: tuple[FloatArray, FloatArray],
    sweep_m: float,
    scene: GraspScene,
    log_points_base_m: FloatArray,
    clearance_m: float,
) -> str:
    """Why the opened gripper, coming down ``sweep_m`` along the grasp z to
    ``T_base_grasp``, would touch the scene ("" when it clears it): ``jaws_on_floor``,
    ``jaws_on_neighbour`` (a point of ``scene.obstacles_base_m``) or ``jaws_on_log``
    (a point of the log taken, e.g. a branch stub under a pad)."""
    centres, halves = boxes
    R, t = T_base_grasp[:3, :3], T_base_grasp[:3, 3]
    floor = scene.floor_z_m
    if floor is not None and _lowest_z(T_base_grasp, boxes, 0.0) < floor + clearance_m - 1e-9:
        return REJECT_JAWS_FLOOR
    # The volume each box passes through on the way down, grown by the clearance.
    swept_c = centres + np.array([0.0, 0.0, 0.5 * sweep_m])
    swept_h = halves + np.array([0.0, 0.0, 0.5 * sweep_m]) + clearance_m

    def hit(points_base: FloatArray) -> bool:
        if len(points_base) == 0:
            return False
        local = (np.asarray(points_base, dtype=np.float64) - t) @ R  # grasp frame
        near = np.all(np.abs(local[:, None, :] - swept_c[None]) <= swept_h[None], axis=2)
        return bool(near.any())

    if hit(scene.obstacles_base_m):
        return REJECT_JAWS_NEIGHBOUR
    if hit(log_points_base_m):
        return REJECT_JAWS_LOG
    return ""


def upright_variants(
    candidates: Sequence[LogGraspCandidate],
    T_base_log: FloatArray,
    model: LogModel,
    config: LogGraspConfig,
    up_base: tuple[float, float, float] = (0.0, 0.0, 1.0),
) -> tuple[LogGraspCandidate, ...]:
    """One variant per candidate, in the same order: its (d, L) with θ turned so that the
    grasp z (the rail) points straight up for the log at ``T_base_log``, with objectives,
    constraints and a score (normalised over the candidates' objectives) recomputed."""
    if not candidates:
        return ()
    problem = LogGraspProblem(model, config)
    up = np.asarray(up_base, dtype=np.float64)
    up_log = np.asarray(T_base_log, dtype=np.float64)[:3, :3].T @ (up / np.linalg.norm(up))
    X = np.array([(c.d_m, c.L_m, c.theta_rad) for c in candidates], dtype=np.float64)
    for _ in range(3):  # θ turns the rail about the local tangent, nearly the chord
        T = problem.grasp_frames(X)
        x, z = T[:, :3, 0], T[:, :3, 2]
        want = up_log[None, :] - (x @ up_log)[:, None] * x
        want /= np.maximum(np.linalg.norm(want, axis=1, keepdims=True), 1e-12)
        phi = np.arctan2(np.sum(x * np.cross(z, want), axis=1), np.sum(z * want, axis=1))
        X[:, 2] = np.angle(np.exp(1j * (X[:, 2] + phi)))
    F, G = problem.evaluate(X)
    CV = violation(G)
    T = problem.grasp_frames(X)
    F0 = np.array([c.objectives for c in candidates], dtype=np.float64)
    lo, hi = F0.min(axis=0), F0.max(axis=0)
    w = np.asarray(config.weights, dtype=np.float64)
    w = w / w.sum()
    score = ((F - lo) / np.where(hi - lo > 1e-12, hi - lo, 1.0)) @ w
    return tuple(
        LogGraspCandidate(
            d_m=float(X[i, 0]),
            L_m=float(X[i, 1]),
            theta_rad=float(X[i, 2]),
            objectives=_ro(F[i]),
            feasible=bool(CV[i] <= 0.0),
            score=float(score[i]),
            T_log_grasp=_ro(T[i]),
            violation=float(CV[i]),
        )
        for i in range(len(candidates))
    )


def select_log_grasp(
    candidates: Sequence[LogGraspCandidate],
    T_base_log: FloatArray,
    model: LogModel,
    config: LogSelectConfig | None = None,
    q_current_rad: ArrayLike | None = None,
    kinematics: RobotKinematics = KR270,
    scene: GraspScene | None = None,
) -> LogGraspSelection:
    """Choose the best candidate that KUKA #1 can execute for the log at ``T_base_log``;
    with a ``scene``, only one whose opened jaws come down clear of it."""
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
    log_points = model.surface_points_m @ T_base_log[:3, :3].T + T_base_log[:3, 3]
    rejections: list[tuple[int, str]] = []
    raise_cap_m = max(cfg.grasp_raise_m, cfg.grasp_raise_max_m)
    for i, stored in enumerate(candidates):
        cand = stored
        if cfg.skip_offline_infeasible and not cand.feasible:
            rejections.append((i, REJECT_OFFLINE))
            continue
        T_base_grasp = T_base_log @ cand.T_log_grasp
        z_up = float(T_base_grasp[:3, 2] @ up)
        if z_up < math.cos(cfg.max_rail_tilt_rad):
            rejections.append((i, REJECT_APPROACH))
            continue
        boxes = gripper_boxes(cfg.gripper, cand.L_m, cfg.open_width_m)
        raise_m = cfg.grasp_raise_m
        if scene is not None and scene.floor_z_m is not None:
            lift = scene.floor_z_m + cfg.jaw_clearance_m - _lowest_z(T_base_grasp, boxes, raise_m)
            raise_m = min(max(raise_m, raise_m + lift / z_up), raise_cap_m)
        if raise_m != 0.0:
            cand = replace(stored, T_log_grasp=_ro(stored.T_log_grasp @ _up_T(raise_m)))
            T_base_grasp = T_base_log @ cand.T_log_grasp
        if scene is not None:
            blocked = jaw_clearance(T_base_grasp, boxes, cfg.approach_offset_m, scene,
                                    log_points, cfg.jaw_clearance_m)  # fmt: skip
            if blocked:
                rejections.append((i, blocked))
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
            reason=LogSelectReason.OK,
            index=i,
            candidate=cand,
            T_base_grasp=_ro(T_base_grasp),
            T_base_flange=_ro(T_base_flange),
            q_grasp_rad=_ro(q_g),
            q_pregrasp_rad=_ro(q_p),
            gripper_theta_rad=float(q_theta),
            rejections=tuple(rejections),
        )
    # Also for an empty list: the fault cause the machine knows.
    reason = LogSelectReason.IK_UNREACHABLE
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
