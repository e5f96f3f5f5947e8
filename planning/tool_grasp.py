"""Tool grasps for the sorting cell (paper 001): from a detected tool to a pick-and-place plan.

A ``ToolTarget`` (class, pose on the ground, extent) becomes a ``ToolGraspPlan``:

1. grasp point at the class's centre of mass when the full object pose is known, else
   at the tool box's centre; approach from above (TCP z down), the fingers closing
   across the principal axis (both yaw and yaw + π are tried);
2. width across the principal axis within 10-120 mm (Table 1), opening width with a
   clearance;
3. the Fin Ray force model (``planning.finray``): force = safety factor x the slip
   threshold of ``4 μ F_n >= m (g + a_max)``, actuation from the fingertip calibration,
   motor torque from Eq. (7) against the motor's rating;
4. IK of every step through ``planning.kinematics`` with straight Cartesian descend,
   lift (20 cm, the paper's lift test) and release segments (``planning.trajectory``).

Every failed check returns ``ok=False`` with a reason; nothing here raises for an
infeasible tool. Defaults are paper 001's (masses and μ of Table 17, a_max 1.0 m/s²,
10-120 mm) or labelled assumptions (bins, heights, TCP offset, centre-of-mass offsets).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from types import MappingProxyType

import numpy as np
import structlog
from numpy.typing import ArrayLike

from common.errors import PlanningError
from planning.collision import AUBO_I5_LINKS, CellCollisionModel, LinkModel, check_held
from planning.finray import (
    GRIPPER_MOTOR_RATED_TORQUE_NM,
    FingertipCalibration,
    GripForceReason,
    TransmissionParams,
    plan_grip_force,
)
from planning.kinematics import AUBO_I5, FloatArray, RobotKinematics, invert_se3
from planning.trajectory import (
    AUBO_I5_MOTION_LIMITS,
    MotionLimits,
    path_geometry,
    plan_cartesian_line,
    through_geometry,
    time_move,
    time_through,
)

log = structlog.get_logger()

TOOL_CLASSES = ("drill", "hammer", "pliers", "screwdriver", "wrench")


class ToolGraspReason(StrEnum):
    """Why a detected tool gets no pick-and-place plan (OK when it gets one)."""

    OK = ""
    UNKNOWN_CLASS = "unknown_class"  # no ToolClassParams for the class
    LOW_SCORE = "low_score"  # detection score below min_score
    TOO_NARROW = "too_narrow"  # width below the gripper's min_width_m
    TOO_WIDE = "too_wide"  # width above the gripper's max_width_m
    UNREACHABLE = "unreachable"  # no IK / straight-line pick for either grasp yaw
    BIN_UNREACHABLE = "bin_unreachable"  # a pick works, carry/release into the bin does not
    COLLISION = "collision_risk"  # every full plan comes too close to the cell's boxes


@dataclass(frozen=True)
class ToolClassParams:
    """Physical data of one tool class; com_offset_m in the object frame (x to the heavy end).

    The offset is applied only to targets with a full ``T_base_obj``; a bare yaw does not
    say which end is heavy, so those are grasped at their box centre.
    """

    mass_kg: float
    mu: float
    com_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _default_classes() -> Mapping[str, ToolClassParams]:
    # Mass and μ: paper 001 Table 17. Centre-of-mass offsets: assumptions (heavy head
    # or motor end along +x of the detected principal axis).
    return MappingProxyType(
        {
            "drill": ToolClassParams(1.80, 0.46, (0.03, 0.0, 0.0)),
            "hammer": ToolClassParams(1.25, 0.50, (0.08, 0.0, 0.0)),
            "pliers": ToolClassParams(0.62, 0.48, (0.02, 0.0, 0.0)),
            "screwdriver": ToolClassParams(0.35, 0.47, (-0.03, 0.0, 0.0)),
            "wrench": ToolClassParams(0.50, 0.44, (0.0, 0.0, 0.0)),
        }
    )


def _default_bins() -> Mapping[str, tuple[float, float, float]]:
    # Centre of each bin's opening. Same cell as drivers.sim.layout's default tool cell:
    # 0.12 m-high bins behind the AUBO on a 0.5 m arc at 120°, 150°, ..., 240°.
    bins = {}
    for i, name in enumerate(TOOL_CLASSES):
        a = math.radians(120.0 + 30.0 * i)
        bins[name] = (0.5 * math.cos(a), 0.5 * math.sin(a), 0.12)
    return MappingProxyType(bins)


def _default_T_flange_tcp() -> FloatArray:
    # Assumption: fingertip centre 0.20 m along the flange normal.
    T = np.eye(4)
    T[2, 3] = 0.20
    T.setflags(write=False)
    return T


@dataclass(frozen=True)
class ToolGraspConfig:
    """Everything the tool-grasp planner may need to change, in SI units."""

    classes: Mapping[str, ToolClassParams] = field(default_factory=_default_classes)
    # Centre of each class's bin opening in the base frame.
    bins_base_m: Mapping[str, tuple[float, float, float]] = field(default_factory=_default_bins)
    lift_height_m: float = 0.20  # paper 001: lifted 20 cm and held
    # The pregrasp above the grasp: the open jaws come straight down from here. 8 cm
    # clears the tallest tool lying on a heap (a drill on another, ~7.5 cm of relief).
    approach_height_m: float = 0.08
    # The free move to the pregrasp goes through a pose this high over it (TCP z in the
    # base frame): a straight joint-space line from the park pose or a bin dips, and the
    # open fingers swept a 75 mm drill 8 cm along the bed on the way to its neighbour.
    transit_height_m: float = 0.25
    # Lower ways in, tried in this order before transit_height_m when ``plan`` is given
    # a check of the gripper's way against the heap (``approach_clear``): 0.0 is none
    # (the move comes down over the bed as it swings in, 0.44 s quicker on average at
    # the arm's limits from the side bins), a height a via point there. The first whose
    # way the check clears is taken; transit_height_m needs no check.
    low_transit_heights_m: tuple[float, ...] = ()
    carry_height_m: float = 0.25  # above the bin opening before release
    # Above the bin opening, where the fingers open; at carry_height_m or above, the carry
    # ends there and no straight descent follows (a move less, stopped at both ends).
    release_height_m: float = 0.10
    min_width_m: float = 0.010  # Table 1 size range
    max_width_m: float = 0.120
    open_clearance_m: float = 0.020  # total extra opening beyond the object's width
    min_score: float = 0.25
    slip_safety_factor: float = 1.3  # force = factor x slip threshold
    a_max_m_s2: float = 1.0  # §2.2.10
    motor_rated_torque_nm: float = GRIPPER_MOTOR_RATED_TORQUE_NM
    calibration: FingertipCalibration = field(default_factory=FingertipCalibration)
    transmission: TransmissionParams = field(default_factory=TransmissionParams)
    T_flange_tcp: FloatArray = field(default_factory=_default_T_flange_tcp)
    # The descent into the heap, at half the rated joint speed: at 0.3 its 10 cm took
    # 0.57-0.71 s of paper 001's task time (A21), and it is checked against the heap's
    # measured points all the way down (``planning.tool_clearance``).
    approach_speed_scale: float = 0.5
    # The move to the pregrasp runs on into the descent without stopping there (entered
    # at a speed it can stop from in a quarter of the descent: ``time_through``).
    pass_pregrasp: bool = True
    # Lift and release: the arm's full speed, slowed only by the grip's anti-slip bound
    # (the cell's planner times them against 4 μ F_n / m - g).
    loaded_speed_scale: float = 1.0
    cartesian_step_m: float = 0.01
    max_joint_step_rad: float = 0.2
    # The arm's limits the driver times a move in: a free move's curve through its via
    # points depends on them (``planning.trajectory.time_move``), and _clear checks it.
    motion_limits: MotionLimits = AUBO_I5_MOTION_LIMITS
    # The held tool (a capsule from end to end along its length, of ``held_radius_m``)
    # keeps ``held_clearance_m`` from the arm's own links along the carry
    # (``check_held``): a drill held off its middle met the folding arm as the carry
    # ended, and flew off its bin. The carry prefers a turn or posture over the bin, and
    # a way of closing, that keeps it; where none does, the one that comes least near
    # (a preference, never a reason to give a tool up). The radius is a tool's core lying
    # flat in the jaws, not its measured box: in a heap the box's height and width are
    # the heap's (B95 33104: 0.15-0.25 m), and as a veto they gave up every hammer and
    # drill there. None: unchecked.
    held_links: LinkModel | None = AUBO_I5_LINKS
    held_radius_m: float = 0.03
    held_clearance_m: float = 0.02

    def __post_init__(self) -> None:
        missing = [c for c in self.classes if c not in self.bins_base_m]
        if missing:
            raise PlanningError(f"tool classes without a bin: {missing}")
        if not 0.0 < self.min_width_m < self.max_width_m:
            raise PlanningError("need 0 < min_width_m < max_width_m")
        if np.asarray(self.T_flange_tcp).shape != (4, 4):
            raise PlanningError("T_flange_tcp must be a 4x4 transform")


@dataclass(frozen=True)
class ToolTarget:
    """A detected tool: class, confidence, centre in the base frame, principal-axis yaw, extent."""

    class_name: str
    score: float
    p_base_m: FloatArray  # (3,) centre of the tool's box
    yaw_rad: float  # direction of the principal (length) axis in the base xy-plane
    extent_m: tuple[float, float, float]  # (length, width, height)
    T_base_obj: FloatArray | None = None  # full pose when known; overrides p and yaw
    # Where to close when perception measured it (``grasp_stations``); None: the class's
    # prior centre-of-mass offset from the box centre (which needs ``T_base_obj``).
    p_grasp_base_m: FloatArray | None = None


@dataclass(frozen=True)
class HeldTool:
    """A tool in the jaws as the carry checks it against the arm: its two ends along its
    length in the TCP frame, and the radius round that line that holds its cross-section."""

    ends_tcp_m: tuple[tuple[float, float, float], tuple[float, float, float]]
    radius_m: float


@dataclass(frozen=True)
class PlannedSegment:
    """One named step: joint samples to follow (m, 6), its TCP target, speed and gripper act."""

    name: str  # pregrasp, grasp, lift, carry, release
    kind: str  # "joint" (free motion to the last sample) or "cartesian" (follow every sample)
    q_rad: FloatArray
    T_base_tcp: FloatArray
    max_speed_scale: float
    gripper: str  # action at the end: "open", "close", "none"

    def waypoints(self) -> tuple[tuple[float, ...], ...]:
        """The joint samples as nested tuples (the shape of drivers.base.JointPath)."""
        return tuple(tuple(float(v) for v in row) for row in self.q_rad)


@dataclass(frozen=True)
class ToolGraspPlan:
    """The plan for one tool, or why there is none (ok=False, reason, empty waypoints)."""

    ok: bool
    reason: ToolGraspReason | GripForceReason  # GripForceReason: the force model's rejection
    class_name: str
    T_base_tcp_grasp: FloatArray
    width_open_m: float
    width_grasp_m: float
    force_n: float
    actuation_mm: float
    motor_torque_nm: float
    waypoints: tuple[PlannedSegment, ...] = ()


def _xyz(v: ArrayLike) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in np.asarray(v, dtype=np.float64).reshape(3))
    return (x, y, z)


def _frozen(a: ArrayLike) -> FloatArray:
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def _rot_z(yaw: float) -> FloatArray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def top_down_tcp(p: FloatArray, yaw_close: float) -> FloatArray:
    """TCP pose with z down and x (the closing direction) at yaw_close in the base plane."""
    x = np.array([math.cos(yaw_close), math.sin(yaw_close), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = p
    return T


class ToolGraspPlanner:
    """Plans tool grasps for one arm with one configuration."""

    def __init__(
        self,
        config: ToolGraspConfig | None = None,
        robot: RobotKinematics = AUBO_I5,
        collision: CellCollisionModel | None = None,
    ) -> None:
        """``collision``: when given, every segment (joint moves as straight joint-space
        lines) must keep its clearance from the cell's boxes, else ``collision_risk``."""
        self.config = config or ToolGraspConfig()
        self.robot = robot
        self.collision = collision

    def plan(
        self,
        target: ToolTarget,
        q_ref_rad: ArrayLike | None = None,
        q_start_rad: ArrayLike | None = None,
        approach_clear: Callable[[FloatArray], bool] | None = None,
    ) -> ToolGraspPlan:
        """Plan pregrasp, grasp, lift, carry and release for a target, or say why not.

        ``q_ref_rad`` picks the arm's IK branch at the tool. Of the two ways to close
        across it (the jaws turned by half a turn), the plan takes the one whose free
        moves, the approach from ``q_start_rad`` (where the arm is) and the carry, take
        the least time at the arm's limits; without ``q_start_rad``, the pregrasp
        nearest ``q_ref_rad``. ``approach_clear``: whether the arm's joints along a way
        to the pregrasp ((n, 6), from ``q_start_rad`` to the pregrasp, as the driver
        moves it) keep the gripper clear of the heap; given it, the approach takes the
        first of ``low_transit_heights_m`` it clears, else the transit pose."""
        cfg = self.config
        q_ref = np.asarray(self.robot.home_rad if q_ref_rad is None else q_ref_rad, float)
        q_start = None if q_start_rad is None else np.asarray(q_start_rad, dtype=np.float64)
        R_obj, p_obj = self._object_frame(target)
        width = target.extent_m[1]
        # A yaw alone is an axis without a sign (perception wraps it to (-π/2, π/2]), so the
        # centre-of-mass offset, which points to the heavy end, needs the full pose.
        com = (
            cfg.classes[target.class_name].com_offset_m
            if target.class_name in cfg.classes and target.T_base_obj is not None
            else (0.0, 0.0, 0.0)
        )
        p_grasp = (
            p_obj + R_obj @ np.asarray(com)
            if target.p_grasp_base_m is None
            else np.asarray(target.p_grasp_base_m, dtype=np.float64)
        )
        yaw_axis = math.atan2(R_obj[1, 0], R_obj[0, 0])
        T_grasp = _frozen(top_down_tcp(p_grasp, yaw_axis + math.pi / 2))
        width_open = min(width + cfg.open_clearance_m, cfg.max_width_m)

        def reject(
            reason: ToolGraspReason | GripForceReason,
            force: float = 0.0,
            act: float = 0.0,
            tq: float = 0.0,
        ) -> ToolGraspPlan:
            log.info("tool_grasp_rejected", tool=target.class_name, reason=reason, width_m=width)
            return ToolGraspPlan(
                False, reason, target.class_name, T_grasp, width_open, width, force, act, tq
            )

        if target.class_name not in cfg.classes:
            return reject(ToolGraspReason.UNKNOWN_CLASS)
        if target.score < cfg.min_score:
            return reject(ToolGraspReason.LOW_SCORE)
        if width < cfg.min_width_m:
            return reject(ToolGraspReason.TOO_NARROW)
        if width > cfg.max_width_m:
            return reject(ToolGraspReason.TOO_WIDE)
        params = cfg.classes[target.class_name]
        grip = plan_grip_force(
            params.mass_kg,
            params.mu,
            safety_factor=cfg.slip_safety_factor,
            rated_torque_nm=cfg.motor_rated_torque_nm,
            calibration=cfg.calibration,
            transmission=cfg.transmission,
            a_max_m_s2=cfg.a_max_m_s2,
        )
        act_mm = grip.actuation_m * 1e3
        if not grip.ok:
            return reject(grip.reason, grip.force_n, act_mm, grip.motor_torque_nm)

        best: tuple[tuple[bool, float], tuple[PlannedSegment, ...], FloatArray] | None = None
        saw_pick, reason = False, ToolGraspReason.UNREACHABLE
        for flip in (0.0, math.pi):
            T_try = top_down_tcp(p_grasp, yaw_axis + math.pi / 2 + flip)
            pick = self._pick_segments(T_try, q_ref)
            if pick is None:
                continue
            saw_pick = True
            # Where the tool's centre sits in the jaws: the carry puts it, not the grasp
            # point, over the bin's centre (a hammer gripped 14 cm from its middle, where
            # its neighbours left room, had its head over the bin's wall).
            centre_tcp = T_try[:3, :3].T @ (p_obj - p_grasp)
            half = 0.5 * float(target.extent_m[0]) * (T_try[:3, :3].T @ R_obj[:, 0])
            held = HeldTool((_xyz(centre_tcp - half), _xyz(centre_tcp + half)), cfg.held_radius_m)
            placed = self._place_nearest(target.class_name, pick[-1].q_rad[-1], centre_tcp, held)
            if placed is None:
                reason = ToolGraspReason.BIN_UNREACHABLE
                continue
            place, gap = placed
            meets_arm = gap < cfg.held_clearance_m
            if approach_clear is not None and q_start is not None:
                low = self._low_approach(q_start, pick, approach_clear)
                if low is not None:
                    pick = (low, *pick[1:])
            segments: tuple[PlannedSegment, ...] = (*pick, *place)
            if not self._clear(q_ref, segments):
                reason = ToolGraspReason.COLLISION
                continue
            if q_start is None:
                cost = float(np.linalg.norm(pick[0].q_rad[-1] - q_ref))
            else:  # the approach and the carry: the moves that turn the wrist and swing
                cost = self._move_s(q_start, pick[0].q_rad, free=True) + self._move_s(
                    pick[-1].q_rad[-1], place[0].q_rad
                )
            if best is None or (meets_arm, cost) < best[0]:
                best = ((meets_arm, cost), segments, _frozen(T_try))
        if best is None:
            return reject(
                reason if saw_pick else ToolGraspReason.UNREACHABLE,
                grip.force_n,
                act_mm,
                grip.motor_torque_nm,
            )
        _, chosen, T_chosen = best
        log.info(
            "tool_grasp_planned",
            tool=target.class_name,
            width_m=width,
            force_n=grip.force_n,
            motor_torque_nm=grip.motor_torque_nm,
        )
        return ToolGraspPlan(
            True,
            ToolGraspReason.OK,
            target.class_name,
            T_chosen,
            width_open,
            width,
            grip.force_n,
            act_mm,
            grip.motor_torque_nm,
            chosen,
        )

    # -- internals
    def _clear(self, q_start: FloatArray, segments: tuple[PlannedSegment, ...]) -> bool:
        if self.collision is None:
            return True
        # Each segment as the driver moves it: one motion through all its samples, their
        # interior ones passed on the spline through them (a via point is not stopped at).
        # With ``pass_pregrasp`` the move to the pregrasp runs on into the descent: the
        # curve of both as one motion (``time_through``) is what the arm sweeps.
        pieces, q_prev = [], q_start
        through: FloatArray | None = None
        for i, seg in enumerate(segments):
            if through is not None:  # this line was swept as part of the move before it
                through = None
                q_prev = seg.q_rad[-1]
                continue
            free = seg.kind == "joint"
            q = np.vstack([q_prev, seg.q_rad])
            nxt = segments[i + 1] if i + 1 < len(segments) else None
            if self.config.pass_pregrasp and seg.name == "pregrasp" and nxt is not None:
                line = np.vstack([seg.q_rad[-1:], nxt.q_rad])
                through = self._through_curve(q, line, seg, nxt)
            if through is not None:
                pieces.append(through)
            else:
                limits = self._seg_limits(seg)
                pieces.append(path_geometry(q, step_rad=0.05, free=free, limits=limits))
            q_prev = seg.q_rad[-1]
        report = self.collision.check(self.robot, np.concatenate(pieces))
        if not report.ok:
            log.info(
                "tool_grasp_collision_found",
                link=report.link,
                box=report.box,
                distance_m=report.min_distance_m,
            )
        return report.ok

    def _low_approach(
        self,
        q_start: FloatArray,
        pick: tuple[PlannedSegment, PlannedSegment, PlannedSegment],
        approach_clear: Callable[[FloatArray], bool],
    ) -> PlannedSegment | None:
        """The pregrasp move by the first of ``low_transit_heights_m`` whose way from
        ``q_start`` ``approach_clear`` passes; None when none does (or none is set)."""
        cfg = self.config
        pre, down = pick[0], pick[1]
        q_pre = pre.q_rad[-1]
        for height in cfg.low_transit_heights_m:
            via: list[FloatArray] = []
            if height > pre.T_base_tcp[2, 3] + 1e-6:
                T_above = pre.T_base_tcp.copy()
                T_above[2, 3] = height
                above = self.robot.ik_tcp(T_above, cfg.T_flange_tcp, q_pre)
                if not above.ok:
                    continue
                via = [above.best_rad]
            seg = self._segment("pregrasp", np.array([*via, q_pre]), pre.T_base_tcp, "joint",
                                pre.max_speed_scale, pre.gripper)  # fmt: skip
            if approach_clear(self._approach_way(q_start, seg, down)):
                return seg
        return None

    def _approach_way(
        self, q_start: FloatArray, pre: PlannedSegment, down: PlannedSegment
    ) -> FloatArray:
        """The joints from ``q_start`` to the pregrasp as the driver moves them: on the
        curve that runs on into the descent where the plan passes the pregrasp."""
        # Every 0.005 rad: the TCP moves under 1 cm between samples, less than the
        # gripper's envelope is deep (4 cm with the margin).
        q = np.vstack([q_start, pre.q_rad])
        if self.config.pass_pregrasp:
            line = np.vstack([pre.q_rad[-1:], down.q_rad])
            way = self._through_curve(q, line, pre, down, step_rad=0.005, to_join=True)
            if way is not None:
                return way
        return path_geometry(q, step_rad=0.005, free=True, limits=self._seg_limits(pre))

    def _seg_limits(self, seg: PlannedSegment) -> MotionLimits:
        """The limits the driver times ``seg`` in (its speed scale on the velocities)."""
        lim = self.config.motion_limits
        return MotionLimits(
            tuple(v * seg.max_speed_scale for v in lim.max_velocity_rad_s),
            lim.max_acceleration_rad_s2,
            lim.max_jerk_rad_s3,
        )

    def _through_curve(
        self,
        q_free: FloatArray,
        q_line: FloatArray,
        free: PlannedSegment,
        line: PlannedSegment,
        step_rad: float = 0.05,
        to_join: bool = False,
    ) -> FloatArray | None:
        """The joints along the free move into the line as one motion (``to_join``: up
        to the join only), None where it cannot be timed so (the driver then stops at
        the join, as ``path_geometry``)."""
        move = time_through(
            q_free, q_line, self._seg_limits(free), self._seg_limits(line), MOVE_TIMING_STEP_S / 10
        )
        return None if move is None else through_geometry(move, step_rad, to_join)

    @staticmethod
    def _object_frame(target: ToolTarget) -> tuple[FloatArray, FloatArray]:
        if target.T_base_obj is not None:
            T = np.asarray(target.T_base_obj, dtype=np.float64)
            if T.shape != (4, 4):
                raise PlanningError("T_base_obj must be 4x4")
            return T[:3, :3], T[:3, 3]
        p = np.asarray(target.p_base_m, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise PlanningError("p_base_m must be a finite (3,) vector")
        return _rot_z(target.yaw_rad), p

    def _segment(
        self, name: str, q: FloatArray, T: FloatArray, kind: str, scale: float, grip: str
    ) -> PlannedSegment:
        return PlannedSegment(name, kind, _frozen(np.atleast_2d(q)), _frozen(T), scale, grip)

    def _line(self, q0: FloatArray, T_goal: FloatArray) -> FloatArray | None:
        cfg = self.config
        path = plan_cartesian_line(
            self.robot,
            q0,
            T_goal,
            T_flange_tcp=cfg.T_flange_tcp,
            step_m=cfg.cartesian_step_m,
            max_joint_step_rad=cfg.max_joint_step_rad,
        )
        return path.q_rad[1:] if path.ok else None

    def _pick_segments(
        self, T_grasp: FloatArray, q_ref: FloatArray
    ) -> tuple[PlannedSegment, PlannedSegment, PlannedSegment] | None:
        cfg = self.config
        T_pre = T_grasp.copy()
        T_pre[2, 3] += cfg.approach_height_m
        T_lift = T_grasp.copy()
        T_lift[2, 3] += cfg.lift_height_m
        pre = self.robot.ik_tcp(T_pre, cfg.T_flange_tcp, q_ref)
        if not pre.ok:
            return None
        T_above = T_pre.copy()
        T_above[2, 3] = max(T_pre[2, 3], cfg.transit_height_m)
        for q_pre in pre.solutions_rad[:4]:  # the closest few branches
            down = self._line(q_pre, T_grasp)
            if down is None:
                continue
            up = self._line(down[-1], T_lift)
            if up is None:
                continue
            above = self.robot.ik_tcp(T_above, cfg.T_flange_tcp, q_pre)
            via = [above.best_rad] if above.ok and T_above[2, 3] > T_pre[2, 3] + 1e-6 else []
            s = cfg.approach_speed_scale
            return (
                self._segment("pregrasp", np.array([*via, q_pre]), T_pre, "joint", 1.0, "open"),
                self._segment("grasp", down, T_grasp, "cartesian", s, "close"),
                self._segment("lift", up, T_lift, "cartesian", cfg.loaded_speed_scale, "none"),
            )
        return None

    def place_segments(
        self,
        class_name: str,
        q_lift: FloatArray,
        centre_tcp_m: ArrayLike | None = None,
        held: HeldTool | None = None,
    ) -> tuple[PlannedSegment, ...] | None:
        """``carry`` (a joint move over ``class_name``'s bin) and ``release`` (straight
        down into it, unless ``release_height_m`` is not below ``carry_height_m``) from
        the arm at ``q_lift``; None when no turn of the TCP reaches. ``centre_tcp_m``:
        the held tool's centre in the TCP frame; that point, not the TCP, ends over the
        bin's centre (None: the TCP does). With ``held``, the first carry whose way keeps
        the tool ``held_clearance_m`` from the arm's links (``check_held``) is taken, else
        the one that comes least near."""
        placed = self._place_nearest(class_name, q_lift, centre_tcp_m, held)
        return None if placed is None else placed[0]

    def _place_nearest(
        self,
        class_name: str,
        q_lift: FloatArray,
        centre_tcp_m: ArrayLike | None,
        held: HeldTool | None,
    ) -> tuple[tuple[PlannedSegment, ...], float] | None:
        """``place_segments`` with how near its carry brings ``held`` to the arm (inf
        unchecked)."""
        cfg = self.config
        b = np.asarray(cfg.bins_base_m[class_name], dtype=np.float64)
        T_lift_tcp = self.robot.fk(q_lift) @ cfg.T_flange_tcp
        yaw = math.atan2(T_lift_tcp[1, 0], T_lift_tcp[0, 0])
        # The bins face the robot, their long side radial: a long tool (a drill up to 0.41 m)
        # goes in along it, so the TCP (which closes across the tool) turns square to the
        # radius, either way round (the jaws are alike), in each of the arm's few nearest
        # postures there: the quickest move from the lift. Only where none of those
        # reaches, the other turns, the first that does.
        along = math.atan2(b[1], b[0]) + math.pi / 2
        d0 = _wrap_half_turn(along - yaw)
        for turns, branches in (((d0, d0 + math.pi), CARRY_BRANCHES),
                                ((0.0, math.pi / 2, -math.pi / 2, math.pi), 1)):  # fmt: skip
            options: list[tuple[float, FloatArray, FloatArray]] = []
            for dyaw in turns:
                T_carry = top_down_tcp(b + np.array([0.0, 0.0, cfg.carry_height_m]), yaw + dyaw)
                if centre_tcp_m is not None:
                    v = T_carry[:3, :3] @ np.asarray(centre_tcp_m, dtype=np.float64)
                    T_carry[:2, 3] -= v[:2]
                carry = self.robot.ik(T_carry @ invert_se3(cfg.T_flange_tcp), q_lift)
                if carry.ok:
                    options.extend((self._move_s(q_lift, q[None]), q, T_carry)
                                   for q in carry.solutions_rad[:branches])  # fmt: skip
                if options and branches == 1:
                    break  # the fallback turns: the first that reaches
            nearest: tuple[tuple[PlannedSegment, ...], float] | None = None
            for _, q_carry, T_carry in sorted(options, key=lambda o: o[0]):
                placed = self._place(q_carry, T_carry, b)
                if placed is None:
                    continue
                gap = self._held_gap(q_lift, placed[0], held)
                if gap >= cfg.held_clearance_m:
                    return placed, gap
                if nearest is None or gap > nearest[1]:
                    nearest = (placed, gap)
            if nearest is not None:
                log.info("carry_nears_arm", tool=class_name, gap_m=round(nearest[1], 4))
                return nearest
        return None

    def _held_gap(self, q_lift: FloatArray, carry: PlannedSegment, held: HeldTool | None) -> float:
        """How near the tool ``held`` comes to the arm's own links along ``carry`` from
        ``q_lift``, as the driver moves it (surface to surface; inf when unchecked)."""
        cfg = self.config
        if held is None or cfg.held_links is None:
            return math.inf
        q = np.vstack([q_lift, carry.q_rad])
        way = path_geometry(q, step_rad=0.05, free=True, limits=self._seg_limits(carry))
        report = check_held(self.robot, way, cfg.held_links, cfg.T_flange_tcp,
                            held.ends_tcp_m, held.radius_m, cfg.held_clearance_m)  # fmt: skip
        return report.min_distance_m

    def _place(
        self, q_carry: FloatArray, T_carry: FloatArray, bin_m: FloatArray
    ) -> tuple[PlannedSegment, ...] | None:
        """The carry to ``q_carry`` over the bin, and the release's line down into it
        where ``release_height_m`` asks for one (None when that line fails)."""
        cfg = self.config
        ends = cfg.release_height_m >= cfg.carry_height_m
        over = self._segment("carry", q_carry, T_carry, "joint", 1.0, "open" if ends else "none")
        if ends:
            return (over,)
        T_rel = T_carry.copy()
        T_rel[2, 3] = bin_m[2] + cfg.release_height_m
        down = self._line(q_carry, T_rel)
        if down is None:
            return None
        return (
            over,
            self._segment("release", down, T_rel, "cartesian", cfg.loaded_speed_scale, "open"),
        )

    def _move_s(self, q_from: FloatArray, q_path: FloatArray, free: bool = False) -> float:
        """How long the driver takes from ``q_from`` through ``q_path`` (via points when
        ``free``) at the arm's full limits (``time_move``)."""
        q = np.vstack([np.asarray(q_from, dtype=np.float64), np.asarray(q_path).reshape(-1, 6)])
        return time_move(q, self.config.motion_limits, MOVE_TIMING_STEP_S, free=free)[0]


# The carry over a bin is chosen among this many of the arm's postures there (nearest
# the lift first), by the time of the move; the moves are timed at this step.
CARRY_BRANCHES = 4
MOVE_TIMING_STEP_S = 0.05


def _wrap_half_turn(a_rad: float) -> float:
    """An axis angle (direction without sign) wrapped to [-π/2, π/2)."""
    return (a_rad + math.pi / 2) % math.pi - math.pi / 2


def plan_tool_grasp(
    target: ToolTarget,
    config: ToolGraspConfig | None = None,
    *,
    robot: RobotKinematics = AUBO_I5,
    q_ref_rad: ArrayLike | None = None,
) -> ToolGraspPlan:
    """One-shot convenience around ToolGraspPlanner(config, robot).plan(target, q_ref)."""
    return ToolGraspPlanner(config, robot).plan(target, q_ref_rad)


def width_at(points_base_m: FloatArray, T_base_obj: FloatArray, x_obj_m: float,
             half_window_m: float = 0.012) -> tuple[float, float] | None:  # fmt: skip
    """The object's extent across its axis near ``x_obj_m`` along it, and the middle of
    that extent (object-frame y), from robust percentiles; None with too few points."""
    q = station_points(points_base_m, T_base_obj, x_obj_m, half_window_m, in_object=True)
    if q is None:
        return None
    lo, hi = np.percentile(q[:, 1], [2.0, 98.0])
    return float(hi - lo), float((lo + hi) / 2.0)


def station_points(
    points_base_m: FloatArray,
    T_base_obj: FloatArray,
    x_obj_m: float,
    half_window_m: float,
    *,
    in_object: bool = False,
) -> FloatArray | None:
    """The object's points within ``half_window_m`` of ``x_obj_m`` along its axis (in the
    base frame, or the object's with ``in_object``); None with fewer than 8."""
    p = np.asarray(points_base_m, dtype=np.float64)
    T = np.asarray(T_base_obj, dtype=np.float64)
    q = (p - T[:3, 3]) @ T[:3, :3]
    sel = np.abs(q[:, 0] - x_obj_m) <= half_window_m
    if int(sel.sum()) < 8:
        return None
    return q[sel] if in_object else p[sel]


def grasp_stations(
    points_base_m: FloatArray,
    T_base_obj: FloatArray,
    length_m: float,
    x_pref_m: float,
    width_range_m: tuple[float, float],
    step_m: float = 0.01,
) -> list[tuple[float, float, float]]:
    """The places along the axis to close at, nearest ``x_pref_m`` first: every station
    whose measured width lies in ``width_range_m``, as (x, y-middle, width) in the object
    frame."""
    xs = np.arange(-length_m / 2.0, length_m / 2.0 + 1e-9, step_m)
    out: list[tuple[float, float, float]] = []
    for x in sorted(xs, key=lambda v: abs(v - x_pref_m)):
        w = width_at(points_base_m, T_base_obj, float(x))
        if w is not None and width_range_m[0] <= w[0] <= width_range_m[1]:
            out.append((float(x), w[1], w[0]))
    return out


@dataclass(frozen=True)
class GraspStation:
    """Where along a seen tool the jaws close: the point in the base frame, its place on
    the tool's axis and the width measured across the tool there."""

    p_base_m: FloatArray
    x_obj_m: float
    width_m: float


def station_candidates(
    T_base_obj: FloatArray,
    extent_m: tuple[float, float, float],
    points_base_m: FloatArray | None,
    com_base_m: FloatArray | None,
    prior_com_x_m: float,
    width_range_m: tuple[float, float],
    fallback_width_range_m: tuple[float, float] | None = None,
) -> list[GraspStation]:
    """Where the jaws may close, best first: the stations nearest the seen centre of mass
    (``com_base_m``; without it the class's prior ``prior_com_x_m`` along the axis) whose
    measured width lies in ``width_range_m``, else in ``fallback_width_range_m`` (a depth
    relief that a neighbour joins is wider than the tool all along: try where it is
    narrowest enough). Without measured points: the preferred place, the tool's extent as
    its width. Empty when no station fits; a heap planner takes the first whose jaws clear
    the neighbours."""
    T0 = np.asarray(T_base_obj, dtype=np.float64)
    x_pref = (
        float((np.asarray(com_base_m) - T0[:3, 3]) @ T0[:3, 0])
        if com_base_m is not None
        else float(prior_com_x_m)
    )
    if points_base_m is None:
        p = T0[:3, 3] + T0[:3, :3] @ np.array([x_pref, 0.0, 0.0])
        return [GraspStation(_frozen(p), x_pref, extent_m[1])]
    found = grasp_stations(points_base_m, T0, extent_m[0], x_pref, width_range_m)
    if not found and fallback_width_range_m is not None:
        found = grasp_stations(points_base_m, T0, extent_m[0], x_pref, fallback_width_range_m)
    out = []
    for x, y_mid, width in found:
        p = T0[:3, 3] + T0[:3, :3] @ np.array([x, y_mid, 0.0])
        out.append(GraspStation(_frozen(p), x, width))
    return out
