"""Joint trajectories: ruckig jerk-limited motion, straight Cartesian segments, quintic baseline.

* ``plan_joint_motion`` times a joint path through waypoints with ruckig (offline
  ``Ruckig.calculate``, one segment per waypoint pair; the open-source ruckig computes
  intermediate waypoints only through its cloud service, which this cell never calls).
  Interior waypoints are passed with a via velocity (the mean of the neighbouring
  segments' rest-to-rest speeds, zero where a joint reverses) and zero acceleration.
* ``plan_cartesian_line`` samples a straight line (position linear, rotation along the
  geodesic) in the base frame, solves IK per sample keeping the solution closest to the
  previous one, and fails with a reason on an unreachable sample or a joint jump.
* ``time_path`` times a dense joint path (a sampled Cartesian line) by following its
  spline with a 1-DoF ruckig profile, so the joints stay on the sampled geometry.
* ``time_move`` is how a streamed move is timed: a free move through a few via points by
  ``plan_joint_motion`` (each joint at its own limits: 2.2 s where the spline's one
  bound for the whole path took 2.7 s on the tool cell's approach), anything else by
  ``time_path``; ``path_geometry`` gives the same curve for the collision check.
* ``quintic_duration_s`` / ``plan_quintic`` are paper 001's quintic interpolation, scaled
  so no velocity, acceleration or jerk limit is exceeded; the baseline for the bench.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
import ruckig
import structlog
from numpy.typing import ArrayLike

from common.errors import PlanningError
from planning.kinematics import (
    FloatArray,
    RobotKinematics,
    SE3Array,
    invert_se3,
    rotation_error_rad,
)
from planning.robots import AUBO_I5_LIMITS, KR270_R2700_LIMITS

log = structlog.get_logger()


class TrajectoryReason(StrEnum):
    """Why a joint trajectory or Cartesian line could not be planned (OK when it was)."""

    OK = ""
    RUCKIG = "ruckig_failed"  # ruckig found no profile for a segment
    IK_UNREACHABLE = "ik_unreachable"  # a sample of the line has no IK solution
    JOINT_JUMP = "joint_jump"  # consecutive samples jump more than max_joint_step_rad


# Quintic rest-to-rest q = q0 + Δ (10 s³ - 15 s⁴ + 6 s⁵): peak |q'|, |q''|, |q'''| per Δ/Tⁿ.
_QUINTIC_PEAK_VEL = 15.0 / 8.0
_QUINTIC_PEAK_ACC = 10.0 / math.sqrt(3.0)
_QUINTIC_PEAK_JERK = 60.0


@dataclass(frozen=True)
class MotionLimits:
    """Per-joint velocity, acceleration and jerk limits (rad/s, rad/s², rad/s³)."""

    max_velocity_rad_s: tuple[float, ...]
    max_acceleration_rad_s2: tuple[float, ...]
    max_jerk_rad_s3: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.max_velocity_rad_s)
        arrays = (self.max_velocity_rad_s, self.max_acceleration_rad_s2, self.max_jerk_rad_s3)
        if any(len(a) != n for a in arrays) or any(v <= 0 for a in arrays for v in a):
            raise PlanningError("motion limits need equal lengths and positive values")

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.max_velocity_rad_s)

    def scaled(self, speed_scale: float) -> MotionLimits:
        """Limits for a slower move: velocity x s, acceleration x s², jerk x s³."""
        if not 0.0 < speed_scale <= 1.0:
            raise PlanningError(f"speed_scale must lie in (0, 1], got {speed_scale}")
        s = speed_scale
        return MotionLimits(
            tuple(v * s for v in self.max_velocity_rad_s),
            tuple(a * s * s for a in self.max_acceleration_rad_s2),
            tuple(j * s**3 for j in self.max_jerk_rad_s3),
        )


def _limits_from(speeds: tuple[float, ...], ramp_s: float, jerk_ramp_s: float) -> MotionLimits:
    acc = tuple(v / ramp_s for v in speeds)
    return MotionLimits(speeds, acc, tuple(a / jerk_ramp_s for a in acc))


# Speeds are the datasheet values of planning.robots. Acceleration and jerk are not
# published: assumed full speed in 0.5 s (KR 270) / 0.4 s (AUBO i5), jerk ramp 0.1 s.
KR270_MOTION_LIMITS = _limits_from(KR270_R2700_LIMITS.max_speed_rad_s, 0.5, 0.1)
AUBO_I5_MOTION_LIMITS = _limits_from(AUBO_I5_LIMITS.max_speed_rad_s, 0.4, 0.1)


@dataclass(frozen=True)
class SampledTrajectory:
    """A trajectory sampled at a fixed cycle: times (m,); q, qd, qdd (m, dof)."""

    t_s: FloatArray
    q_rad: FloatArray
    qd_rad_s: FloatArray
    qdd_rad_s2: FloatArray


@dataclass(frozen=True)
class JointTrajectory:
    """A timed joint path through waypoints; ok=False carries a reason and no segments."""

    ok: bool
    reason: TrajectoryReason
    waypoints_rad: FloatArray  # (n, dof), read-only
    segment_durations_s: tuple[float, ...]
    _segments: tuple[ruckig.Trajectory, ...] = field(default=(), repr=False, compare=False)

    @property
    def duration_s(self) -> float:
        """Total duration of all segments."""
        return float(sum(self.segment_durations_s))

    def at_time(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration at time t (clamped to [0, duration])."""
        if not self.ok:
            raise PlanningError(f"trajectory not planned: {self.reason}")
        t = min(max(t_s, 0.0), self.duration_s)
        for seg, dur in zip(self._segments, self.segment_durations_s, strict=True):
            if t <= dur or seg is self._segments[-1]:
                p, v, a = seg.at_time(min(t, dur))
                return np.asarray(p), np.asarray(v), np.asarray(a)
            t -= dur
        raise PlanningError("trajectory has no segments")  # pragma: no cover

    def sample(self, cycle_s: float) -> SampledTrajectory:
        """Sample every cycle_s from 0 to the end (the end state is always the last sample)."""
        if cycle_s <= 0.0:
            raise PlanningError("cycle_s must be positive")
        n = math.floor(self.duration_s / cycle_s + 1e-9) + 1
        times: FloatArray = np.arange(n, dtype=np.float64) * cycle_s
        if self.duration_s - times[-1] > 1e-9:
            times = np.append(times, self.duration_s)
        states = [self.at_time(float(t)) for t in times]
        return SampledTrajectory(
            t_s=times,
            q_rad=np.array([s[0] for s in states]),
            qd_rad_s=np.array([s[1] for s in states]),
            qdd_rad_s2=np.array([s[2] for s in states]),
        )


def _checked_waypoints(waypoints_rad: ArrayLike, dof: int) -> FloatArray:
    w = np.array(waypoints_rad, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != dof or w.shape[0] < 2 or not np.all(np.isfinite(w)):
        raise PlanningError(f"waypoints must be finite with shape (n >= 2, {dof})")
    w.setflags(write=False)
    return w


def _ruckig_segment(
    q0: FloatArray, v0: FloatArray, q1: FloatArray, v1: FloatArray, limits: MotionLimits
) -> ruckig.Trajectory | None:
    dof = limits.dof
    inp = ruckig.InputParameter(dof)
    inp.current_position = q0.tolist()
    inp.current_velocity = v0.tolist()
    inp.current_acceleration = [0.0] * dof
    inp.target_position = q1.tolist()
    inp.target_velocity = v1.tolist()
    inp.target_acceleration = [0.0] * dof
    inp.max_velocity = list(limits.max_velocity_rad_s)
    inp.max_acceleration = list(limits.max_acceleration_rad_s2)
    inp.max_jerk = list(limits.max_jerk_rad_s3)
    traj = ruckig.Trajectory(dof)
    try:
        result = ruckig.Ruckig(dof).calculate(inp, traj)
    except ruckig.RuckigError:
        return None
    return traj if result == ruckig.Result.Working else None


def _via_velocities(w: FloatArray, limits: MotionLimits) -> FloatArray:
    """Pass-through velocities: mean rest-to-rest speed of both neighbours, 0 on reversal."""
    vmax = np.asarray(limits.max_velocity_rad_s)
    v = np.zeros_like(w)
    if len(w) <= 2:
        return v
    rest = [_ruckig_segment(w[i], v[0], w[i + 1], v[0], limits) for i in range(len(w) - 1)]
    durations = np.array([r.duration if r is not None else np.inf for r in rest])
    seg_vel = np.diff(w, axis=0) / np.maximum(durations, 1e-9)[:, None]
    prev, nxt = seg_vel[:-1], seg_vel[1:]
    same_dir = np.sign(prev) * np.sign(nxt) > 0
    v[1:-1] = np.where(same_dir, np.clip(0.5 * (prev + nxt), -vmax, vmax), 0.0)
    return v


def plan_joint_motion(
    waypoints_rad: ArrayLike,
    limits: MotionLimits,
    *,
    stop_at_waypoints: bool = False,
    v_end_rad_s: ArrayLike | None = None,
) -> JointTrajectory:
    """Time-optimal jerk-limited motion per segment through waypoints (n, dof), from rest
    to rest, or to ``v_end_rad_s`` at the last waypoint (a move that goes on from there:
    ``time_through``; not ok when ruckig cannot end there at that velocity)."""
    w = _checked_waypoints(waypoints_rad, limits.dof)
    v = np.zeros_like(w) if stop_at_waypoints else _via_velocities(w, limits)
    if v_end_rad_s is not None:
        v[-1] = np.asarray(v_end_rad_s, dtype=np.float64)
    segments: list[ruckig.Trajectory] = []
    for i in range(len(w) - 1):
        seg = _ruckig_segment(w[i], v[i], w[i + 1], v[i + 1], limits)
        if seg is None and not stop_at_waypoints and i + 1 < len(w) - 1:
            # A via velocity ruckig cannot meet: stop at this waypoint instead.
            v[i + 1] = 0.0
            seg = _ruckig_segment(w[i], v[i], w[i + 1], v[i + 1], limits)
        if seg is None:
            log.warning("trajectory_failed", segment=i, reason=TrajectoryReason.RUCKIG)
            return JointTrajectory(False, TrajectoryReason.RUCKIG, w, ())
        segments.append(seg)
    durations = tuple(float(s.duration) for s in segments)
    return JointTrajectory(True, TrajectoryReason.OK, w, durations, tuple(segments))


# ----------------------------------------------------------------------------- path following


def _path_limits(
    d1: FloatArray, d2: FloatArray, d3: FloatArray, limits: MotionLimits
) -> tuple[float, float, float]:
    """Path-parameter v, a, j so that every joint stays inside its limits along the path.

    With q(s) the joint rates are q' ṡ, q' s̈ + q'' ṡ² and q' s⃛ + 3 q'' ṡ s̈ + q''' ṡ³.
    The curvature terms get at most half of each joint's acceleration and jerk budget;
    the path terms get what is left (bounds use the maxima over the whole path).
    """
    vmax = np.asarray(limits.max_velocity_rad_s)
    amax = np.asarray(limits.max_acceleration_rad_s2)
    jmax = np.asarray(limits.max_jerk_rad_s3)
    m1, m2, m3 = (np.abs(d).max(axis=0) + 1e-12 for d in (d1, d2, d3))
    v = float(np.min(np.minimum(vmax / m1, np.sqrt(0.5 * amax / m2))))
    a = float(np.min((amax - m2 * v**2) / m1))
    for _ in range(60):  # shrink v and a until the curvature jerk terms fit in half
        if np.all(3 * m2 * v * a + m3 * v**3 <= 0.5 * jmax):
            break
        v, a = 0.9 * v, 0.9 * a
    j = float(np.min((jmax - 3 * m2 * v * a - m3 * v**3) / m1))
    return v, a, j


_DENSE_SAMPLES = 4  # more samples than this: a sampled curve, not via points


def _path_spline(w: FloatArray) -> tuple[Any, FloatArray, float]:
    """The cubic spline through the distinct samples of w over joint-space arc length
    (None for a path that does not move), the samples kept and the length (rad)."""
    from scipy.interpolate import CubicSpline

    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    w, s_knots = w[keep], np.concatenate([[0.0], np.cumsum(seg[seg > 1e-12])])
    length = float(s_knots[-1])
    if len(w) < 2:
        return None, w, 0.0
    # Dense samples of a smooth curve (a Cartesian line's IK): not-a-knot ends keep the
    # curve's own curvature there (natural ends would force it to zero within one sample
    # step, a jerk spike that slows the whole path); a few via points: the natural
    # spline, the least bent curve through them.
    bc = "not-a-knot" if len(w) > _DENSE_SAMPLES or len(w) < 3 else "natural"
    return CubicSpline(s_knots, w, bc_type=bc), w, length


def _free_timing(w: FloatArray, limits: MotionLimits) -> JointTrajectory | None:
    """A free move's per-joint timing through its distinct points, for 3 up to
    ``_DENSE_SAMPLES`` of them (two are a straight line, which ``time_path`` times as
    fast; more are a sampled curve to follow); None otherwise or when ruckig fails."""
    w = _distinct(w)
    if not 3 <= len(w) <= _DENSE_SAMPLES:
        return None
    traj = plan_joint_motion(w, limits)
    return traj if traj.ok else None


def time_move(
    q_path_rad: ArrayLike, limits: MotionLimits, cycle_s: float, *, free: bool = False
) -> tuple[float, SampledTrajectory]:
    """Time a move through ``q_path_rad`` (its first row: where the arm is) as the driver
    streams it, sampled every ``cycle_s``. ``free`` (a move whose interior points are via
    points, not a line to follow) with 3 to ``_DENSE_SAMPLES`` distinct points: each joint
    time-optimal at its own limits through them, passing each via point at the via
    velocity ``plan_joint_motion`` gives it. Otherwise (and if ruckig fails): ``time_path``.
    """
    w = _checked_waypoints(q_path_rad, limits.dof)
    if cycle_s <= 0.0:
        raise PlanningError("cycle_s must be positive")
    traj = _free_timing(w, limits) if free else None
    if traj is None:
        return time_path(w, limits, cycle_s)
    return traj.duration_s, traj.sample(cycle_s)


def path_geometry(
    q_path_rad: ArrayLike,
    step_rad: float = 0.01,
    *,
    free: bool = False,
    limits: MotionLimits | None = None,
) -> FloatArray:
    """The joints (m, dof) along the curve the driver moves through ``q_path_rad``
    (``time_move``), every ``step_rad`` of joint-space arc length or closer: what a
    collision check of a blended move must look at, since the interior samples are
    passed, not stopped at. A ``free`` move's curve depends on the ``limits`` it is timed
    in (the same at any uniform time scaling of them); without them it is not free."""
    w = np.array(q_path_rad, dtype=np.float64)
    if w.ndim != 2 or len(w) < 1 or not np.all(np.isfinite(w)):
        raise PlanningError("q_path_rad must be finite with shape (n >= 1, dof)")
    if len(w) == 1:
        return w
    traj = (
        _free_timing(w, limits)
        if free and limits is not None and w.shape[1] == limits.dof
        else None
    )
    if traj is not None:
        return _by_arc(traj.sample(0.005).q_rad, step_rad, w[0], w[-1])
    spline, w, length = _path_spline(w)
    if spline is None:
        return w[:1]
    n = max(2, math.ceil(length / step_rad) + 1, 2 * len(w))
    q: FloatArray = spline(np.linspace(0.0, length, n))
    q[0], q[-1] = w[0], w[-1]
    return q


def _by_arc(q_t: FloatArray, step_rad: float, first: FloatArray, last: FloatArray) -> FloatArray:
    """Of a densely sampled curve ``q_t``, samples about ``step_rad`` of joint-space arc
    length apart, from ``first`` to ``last`` exactly."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q_t, axis=0), axis=1))])
    n = max(2, math.ceil(arc[-1] / step_rad) + 1)
    idx = np.unique(np.searchsorted(arc, np.linspace(0.0, arc[-1], n)).clip(0, len(q_t) - 1))
    q: FloatArray = q_t[idx]
    q[0], q[-1] = first, last
    return q


def tcp_acceleration_m_s2(
    robot: RobotKinematics, sampled: SampledTrajectory, T_flange_tcp: SE3Array | None = None
) -> FloatArray:
    """Magnitude of the TCP's linear acceleration (m/s²) at each sample of a timed path,
    from the FK positions by central differences (the end samples take their neighbour's);
    the centripetal part of a fast joint move is in it, which a joint limit alone misses."""
    q, t = sampled.q_rad, sampled.t_s
    if len(t) < 3:
        return np.zeros(len(t))
    T_ft = np.eye(4) if T_flange_tcp is None else np.asarray(T_flange_tcp, dtype=np.float64)
    p = (robot.fk_batch(np.asarray(q, dtype=np.float64)) @ T_ft)[:, :3, 3]
    dt_prev, dt_next = np.diff(t)[:-1], np.diff(t)[1:]
    v_prev = (p[1:-1] - p[:-2]) / dt_prev[:, None]
    v_next = (p[2:] - p[1:-1]) / dt_next[:, None]
    a = np.linalg.norm((v_next - v_prev) / (0.5 * (dt_prev + dt_next))[:, None], axis=1)
    return np.concatenate([a[:1], a, a[-1:]])


def time_path(
    q_path_rad: ArrayLike, limits: MotionLimits, cycle_s: float
) -> tuple[float, SampledTrajectory]:
    """Time a dense joint path (a sampled Cartesian line) by following it; sample every cycle_s.

    The path is a cubic spline through the samples over joint-space arc length s; a
    1-DoF ruckig profile times s from rest to rest with limits that keep every joint
    inside its velocity, acceleration and jerk limits along the whole path. The joints
    stay on the sampled geometry, which per-segment ruckig timing would not.
    """
    w = _checked_waypoints(q_path_rad, limits.dof)
    if cycle_s <= 0.0:
        raise PlanningError("cycle_s must be positive")
    spline, w, length = _path_spline(w)
    if spline is None:
        zero = np.zeros_like(w[:1])
        return 0.0, SampledTrajectory(np.zeros(1), w[:1].copy(), zero, zero)
    v, a, j = _line_path_limits(spline, len(w), length, limits)
    profile = _rest_to_rest(length, (v, a, j))
    # The bounds hold over the whole path at once; the profile reaches them at one place
    # at most. Run it faster, uniformly in time, until a joint meets one of its limits.
    c = _headroom(spline, profile, (v, a, j), limits)
    if c > 1.0 + 1e-3:
        profile = _rest_to_rest(length, (v * c, a * c * c, j * c**3))
    dur = float(profile.duration)
    n = math.floor(dur / cycle_s + 1e-9) + 1
    t: FloatArray = np.arange(n, dtype=np.float64) * cycle_s
    if dur - t[-1] > 1e-9:
        t = np.append(t, dur)
    states = np.array([[x[0] for x in profile.at_time(float(ti))] for ti in t])
    s, sd, sdd = np.clip(states[:, 0], 0.0, length), states[:, 1], states[:, 2]
    d1, d2 = spline(s, 1), spline(s, 2)
    q = spline(s)
    q[-1] = w[-1]
    qdd = d2 * (sd**2)[:, None] + d1 * sdd[:, None]
    return dur, SampledTrajectory(t, q, d1 * sd[:, None], qdd)


def _line_path_limits(
    spline: Any, n_samples: int, length: float, limits: MotionLimits
) -> tuple[float, float, float]:
    """``_path_limits`` of the spline ``time_path`` follows, over its whole length."""
    s = np.linspace(0.0, length, max(200, 10 * n_samples))
    return _path_limits(spline(s, 1), spline(s, 2), spline(s, 3), limits)


def _rest_to_rest(length: float, path_limits: tuple[float, float, float]) -> ruckig.Trajectory:
    v, a, j = path_limits
    profile = _ruckig_segment(
        np.zeros(1), np.zeros(1), np.array([length]), np.zeros(1), MotionLimits((v,), (a,), (j,))
    )
    if profile is None:
        raise PlanningError("ruckig could not time a 1-DoF rest-to-rest profile")
    return profile


# Of the limits a profile reaches on its samples, the share a uniform speed-up may take
# (the peaks between the samples, and the jerk bound's estimate).
_HEADROOM_SAFETY = 0.98


def _headroom(
    spline: Any,
    profile: ruckig.Trajectory,
    path_limits: tuple[float, float, float],
    limits: MotionLimits,
) -> float:
    """How much faster (uniformly in time: velocities x c, accelerations x c², jerks x c³)
    the path ``spline`` timed by ``profile`` may run before a joint meets its velocity,
    acceleration or jerk limit (q' ṡ, q' s̈ + q'' ṡ² and q' s⃛ + 3 q'' ṡ s̈ + q‴ ṡ³ on
    400 samples of it)."""
    t = np.linspace(0.0, float(profile.duration), 400)
    st = np.array([[x[0] for x in profile.at_time(float(ti))] for ti in t])
    s, sd, sdd = st[:, 0], st[:, 1][:, None], st[:, 2][:, None]
    # ruckig's jerk is piecewise constant: the differences of s̈ give it (between
    # pieces, a value between both); never more than the profile's bound.
    sddd = np.clip(np.gradient(st[:, 2], t), -path_limits[2], path_limits[2])[:, None]
    d1, d2, d3 = (spline(s, k) for k in (1, 2, 3))
    vel = np.abs(d1 * sd)
    acc = np.abs(d1 * sdd + d2 * sd**2)
    jerk = np.abs(d1 * sddd + 3.0 * d2 * sd * sdd + d3 * sd**3)
    ratios = (
        (vel / np.asarray(limits.max_velocity_rad_s)).max(),
        np.sqrt((acc / np.asarray(limits.max_acceleration_rad_s2)).max()),
        np.cbrt((jerk / np.asarray(limits.max_jerk_rad_s3)).max()),
    )
    peak = max(ratios)
    return _HEADROOM_SAFETY / peak if peak > 0.0 else 1.0


# ----------------------------------------------------------------------------- through a join

# How fast a free move enters the line it runs into: stopping from that speed on the
# line (``brake_on_line``) takes at most this share of the line's length.
JOIN_BRAKE_SHARE = 0.25


@dataclass(frozen=True)
class ThroughMove:
    """A free move through via points that runs into a line to follow, with no stop at
    the join (the pregrasp, where the descent begins).

    ``sampled``: every cycle from where the arm is to the line's end; from ``join_index``
    on the samples lie on the line, which is entered at ``join_speed`` (path speed in rad
    of joint-space arc length per s) and followed as ``time_path`` follows it, inside the
    path limits ``line_path_limits`` (speed, acceleration, jerk) of the line's joint limits.
    """

    sampled: SampledTrajectory
    join_index: int
    join_t_s: float  # when the join is passed (between samples join_index - 1 and join_index)
    join_speed: float
    line_rad: FloatArray  # the line's distinct samples from the join, read-only
    line_path_limits: tuple[float, float, float]

    @property
    def duration_s(self) -> float:
        """From where the arm is to the end of the line."""
        return float(self.sampled.t_s[-1])


def _distinct(w: FloatArray) -> FloatArray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(w, axis=0), axis=1) > 1e-12])
    out: FloatArray = w[keep]
    return out


def time_through(
    q_free_rad: ArrayLike,
    q_line_rad: ArrayLike,
    limits_free: MotionLimits,
    limits_line: MotionLimits,
    cycle_s: float,
) -> ThroughMove | None:
    """Time a free move (its first row: where the arm is; then its via points, the last
    one the join) into the line ``q_line_rad`` (first row: the join) without a stop at
    the join: the free move ends there moving along the line's tangent at the line's
    entry speed (``JOIN_BRAKE_SHARE``), the line goes on from that speed to rest at its
    end. None where it cannot be timed so (ruckig finds no profile, nothing to move) or
    where that is no quicker than stopping at the join (``time_move``'s timing: a joint
    that must turn round to enter the line moving): the caller stops there instead."""
    wf = _distinct(_checked_waypoints(q_free_rad, limits_free.dof))
    wl = _checked_waypoints(q_line_rad, limits_line.dof)
    if cycle_s <= 0.0:
        raise PlanningError("cycle_s must be positive")
    if np.max(np.abs(wf[-1] - wl[0])) > 1e-9:
        raise PlanningError("the line must begin where the free move ends")
    spline, wl, length = _path_spline(wl)
    if spline is None or len(wf) < 2:
        return None
    v_s, a_s, j_s = _line_path_limits(spline, len(wl), length, limits_line)
    tangent = np.asarray(spline(0.0, 1), dtype=np.float64)
    vmax_free = np.asarray(limits_free.max_velocity_rad_s)
    speed = min(
        v_s,
        math.sqrt(2.0 * a_s * JOIN_BRAKE_SHARE * length),
        float(np.min(vmax_free / (np.abs(tangent) + 1e-12))),
    )
    free = plan_joint_motion(wf, limits_free, v_end_rad_s=tangent * speed)
    path_limits = MotionLimits((v_s,), (a_s,), (j_s,))
    line = _ruckig_segment(
        np.zeros(1), np.array([speed]), np.array([length]), np.zeros(1), path_limits
    )
    if not free.ok or line is None:
        return None
    t_free, total = free.duration_s, free.duration_s + float(line.duration)
    # A joint that moves against the line's tangent before the join has to turn round
    # to enter it moving: where that costs more than the stop, stop.
    stopping_s = time_move(wf, limits_free, 1.0, free=True)[0]
    if total >= stopping_s + float(_rest_to_rest(length, (v_s, a_s, j_s)).duration):
        return None
    n = math.floor(total / cycle_s + 1e-9) + 1
    t: FloatArray = np.arange(n, dtype=np.float64) * cycle_s
    if total - t[-1] > 1e-9:
        t = np.append(t, total)
    join = int(np.count_nonzero(t <= t_free))
    states = [free.at_time(float(ti)) for ti in t[:join]]
    q = np.empty((len(t), limits_free.dof))
    qd, qdd = np.empty_like(q), np.empty_like(q)
    if states:
        q[:join] = [x[0] for x in states]
        qd[:join] = [x[1] for x in states]
        qdd[:join] = [x[2] for x in states]
    on_line = np.array([[x[0] for x in line.at_time(float(ti - t_free))] for ti in t[join:]])
    s, sd, sdd = np.clip(on_line[:, 0], 0.0, length), on_line[:, 1], on_line[:, 2]
    d1, d2 = spline(s, 1), spline(s, 2)
    q[join:], qd[join:] = spline(s), d1 * sd[:, None]
    qdd[join:] = d2 * (sd**2)[:, None] + d1 * sdd[:, None]
    q[-1] = wl[-1]
    wl.setflags(write=False)
    return ThroughMove(SampledTrajectory(t, q, qd, qdd), join, t_free, speed, wl, (v_s, a_s, j_s))


def through_geometry(
    move: ThroughMove, step_rad: float = 0.01, to_join: bool = False
) -> FloatArray:
    """The joints along a ``ThroughMove`` every ``step_rad`` of joint-space arc length or
    closer (``path_geometry`` for a move that runs through its join); ``to_join``: only
    the free move, from where the arm is to the join."""
    q_t = move.sampled.q_rad
    if to_join:
        q_t = np.vstack([q_t[: move.join_index], move.line_rad[:1]])
    return _by_arc(q_t, step_rad, q_t[0], q_t[-1])


def brake_on_line(move: ThroughMove, cycle_s: float) -> tuple[FloatArray, FloatArray]:
    """Stop on the line of ``move`` from its entry speed as quickly as its path limits
    let it: the joints every ``cycle_s`` on from sample ``join_index - 1`` (the first
    where sample ``join_index`` would be, the last at rest), and the rest of the line
    from there (first row) to its end, to follow from rest later."""
    if cycle_s <= 0.0:
        raise PlanningError("cycle_s must be positive")
    spline, wl, length = _path_spline(move.line_rad)
    v_s, a_s, j_s = move.line_path_limits
    inp = ruckig.InputParameter(1)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position = [0.0]
    inp.current_velocity = [move.join_speed]
    inp.current_acceleration = [0.0]
    inp.target_velocity = [0.0]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [max(v_s, move.join_speed)]
    inp.max_acceleration = [a_s]
    inp.max_jerk = [j_s]
    traj = ruckig.Trajectory(1)
    if ruckig.Ruckig(1).calculate(inp, traj) != ruckig.Result.Working:
        raise PlanningError("ruckig could not time a stop on the line")
    dur = float(traj.duration)
    t_first = float(move.sampled.t_s[move.join_index - 1]) + cycle_s - move.join_t_s
    t: FloatArray = np.arange(t_first, dur + 1e-9, cycle_s)
    if len(t) == 0 or dur - t[-1] > 1e-9:
        t = np.append(t, dur)
    s = np.clip([traj.at_time(float(ti))[0][0] for ti in t], 0.0, length)
    knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wl, axis=0), axis=1))])
    rest = np.vstack([spline(s[-1]), wl[knots > s[-1] + 1e-9]])
    return np.asarray(spline(s)), rest


# ----------------------------------------------------------------------------- quintic


def quintic_duration_s(q0: ArrayLike, q1: ArrayLike, limits: MotionLimits) -> float:
    """Shortest rest-to-rest quintic duration that respects every joint's v, a and j limit."""
    d = np.abs(np.asarray(q1, dtype=np.float64) - np.asarray(q0, dtype=np.float64))
    v = np.asarray(limits.max_velocity_rad_s)
    a = np.asarray(limits.max_acceleration_rad_s2)
    j = np.asarray(limits.max_jerk_rad_s3)
    t = np.maximum.reduce(
        [
            _QUINTIC_PEAK_VEL * d / v,
            np.sqrt(_QUINTIC_PEAK_ACC * d / a),
            np.cbrt(_QUINTIC_PEAK_JERK * d / j),
        ]
    )
    return float(t.max())


def plan_quintic(
    waypoints_rad: ArrayLike, limits: MotionLimits, cycle_s: float
) -> tuple[float, SampledTrajectory]:
    """Paper 001's quintic interpolation, rest at every waypoint, sampled every cycle_s."""
    w = _checked_waypoints(waypoints_rad, limits.dof)
    ts, qs, qds, qdds = [], [], [], []
    t_offset = 0.0
    for i in range(len(w) - 1):
        dur = quintic_duration_s(w[i], w[i + 1], limits)
        n = max(1, math.ceil(dur / cycle_s))
        tau = np.arange(n + (1 if i == len(w) - 2 else 0)) * (dur / n)
        s = tau / dur if dur > 0 else np.zeros_like(tau)
        delta = w[i + 1] - w[i]
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5
        dblend = (30 * s**2 - 60 * s**3 + 30 * s**4) / (dur if dur > 0 else 1.0)
        ddblend = (60 * s - 180 * s**2 + 120 * s**3) / (dur**2 if dur > 0 else 1.0)
        ts.append(t_offset + tau)
        qs.append(w[i] + blend[:, None] * delta)
        qds.append(dblend[:, None] * delta)
        qdds.append(ddblend[:, None] * delta)
        t_offset += dur
    sampled = SampledTrajectory(
        np.concatenate(ts), np.concatenate(qs), np.concatenate(qds), np.concatenate(qdds)
    )
    return t_offset, sampled


# ----------------------------------------------------------------------------- Cartesian


@dataclass(frozen=True)
class CartesianPath:
    """Joint samples along a straight Cartesian segment, or the reason it is infeasible."""

    ok: bool
    # A TrajectoryReason, except on an IK failure: "ik_unreachable:<IKReason>".
    reason: str
    q_rad: FloatArray  # (m, 6) joint samples, first = q_start; empty when not ok
    T_base_flange: FloatArray  # (m, 4, 4) the sampled flange poses
    failed_at_fraction: float = float("nan")  # where along the line it broke (0..1)


def _log_so3(R: FloatArray) -> FloatArray:
    """Rotation vector of R (angle < π assumed away from π within 1e-6)."""
    angle = float(rotation_error_rad(np.eye(3), R))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-12:
        return np.asarray(0.5 * w)
    if math.pi - angle < 1e-6:
        # Near π the skew part vanishes: the axis is a column of (R + I) / 2 = k kᵀ.
        M = (R + np.eye(3)) / 2.0
        j = int(np.argmax(np.diag(M)))
        return np.asarray(M[:, j] / math.sqrt(M[j, j]) * angle)
    return np.asarray(w * angle / (2.0 * math.sin(angle)))


def _exp_so3(rv: FloatArray) -> FloatArray:
    """Rotations (m, 3, 3) of rotation vectors (m, 3) (Rodrigues)."""
    theta = np.linalg.norm(rv, axis=-1)
    k = rv / np.where(theta > 0, theta, 1.0)[:, None]
    K = np.zeros((len(rv), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    out: FloatArray = np.eye(3) + s * K + (1.0 - c) * (K @ K)
    return out


def interpolate_line(
    T_start: SE3Array, T_goal: SE3Array, *, step_m: float = 0.005, step_rad: float = 0.02
) -> FloatArray:
    """Poses (m, 4, 4) from T_start to T_goal: straight position, geodesic rotation."""
    dp = T_goal[:3, 3] - T_start[:3, 3]
    rv = _log_so3(T_start[:3, :3].T @ T_goal[:3, :3])
    n = max(
        1,
        math.ceil(float(np.linalg.norm(dp)) / step_m),
        math.ceil(float(np.linalg.norm(rv)) / step_rad),
    )
    s = np.linspace(0.0, 1.0, n + 1)
    T = np.tile(np.eye(4), (n + 1, 1, 1))
    T[:, :3, 3] = T_start[:3, 3] + s[:, None] * dp
    T[:, :3, :3] = T_start[:3, :3] @ _exp_so3(s[:, None] * rv)
    T[-1] = T_goal
    return T


def plan_cartesian_line(
    robot: RobotKinematics,
    q_start_rad: ArrayLike,
    T_base_goal: SE3Array,
    *,
    T_flange_tcp: SE3Array | None = None,
    step_m: float = 0.005,
    step_rad: float = 0.02,
    max_joint_step_rad: float = 0.15,
) -> CartesianPath:
    """Straight line of the TCP (flange if T_flange_tcp is None) from FK(q_start) to a goal."""
    q0 = np.asarray(q_start_rad, dtype=np.float64)
    if q0.shape != (6,):
        raise PlanningError("q_start_rad must have shape (6,)")
    T_ft = np.eye(4) if T_flange_tcp is None else np.asarray(T_flange_tcp, dtype=np.float64)
    T_start_tcp = robot.fk(q0) @ T_ft
    poses_tcp = interpolate_line(
        T_start_tcp, np.asarray(T_base_goal), step_m=step_m, step_rad=step_rad
    )
    poses = poses_tcp @ invert_se3(T_ft)
    results = robot.ik_batch(poses[1:], q0)
    qs = [q0]
    empty = np.zeros((0, 6))
    m = len(poses) - 1
    for i, res in enumerate(results, start=1):
        if not res.ok:
            log.info(
                "cartesian_line_failed", reason=TrajectoryReason.IK_UNREACHABLE, fraction=i / m
            )
            return CartesianPath(
                False, f"{TrajectoryReason.IK_UNREACHABLE}:{res.reason}", empty, poses, i / m
            )
        d = np.abs(res.solutions_rad - qs[-1]).max(axis=1)
        k = int(np.argmin(d))
        if d[k] > max_joint_step_rad:
            log.info(
                "cartesian_line_failed",
                reason=TrajectoryReason.JOINT_JUMP,
                fraction=i / m,
                jump_rad=float(d[k]),
            )
            return CartesianPath(False, TrajectoryReason.JOINT_JUMP, empty, poses, i / m)
        qs.append(res.solutions_rad[k])
    q = np.array(qs)
    q.setflags(write=False)
    return CartesianPath(True, TrajectoryReason.OK, q, poses)


def joint_speeds_ok(sampled: SampledTrajectory, limits: MotionLimits, tol: float = 1e-6) -> bool:
    """Whether sampled velocities and accelerations stay inside the limits."""
    v = np.abs(sampled.qd_rad_s) <= np.asarray(limits.max_velocity_rad_s) * (1 + tol) + tol
    a = np.abs(sampled.qdd_rad_s2) <= np.asarray(limits.max_acceleration_rad_s2) * (1 + tol) + tol
    return bool(v.all() and a.all())
