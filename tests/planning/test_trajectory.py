"""Tests of planning.trajectory and bench.trajectory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.trajectory import bench_trajectory, format_trajectory_bench
from common.errors import PlanningError
from planning.kinematics import AUBO_I5, rotation_error_rad
from planning.trajectory import (
    AUBO_I5_MOTION_LIMITS,
    JOIN_BRAKE_SHARE,
    KR270_MOTION_LIMITS,
    MotionLimits,
    TrajectoryReason,
    brake_on_line,
    interpolate_line,
    joint_speeds_ok,
    path_geometry,
    plan_cartesian_line,
    plan_joint_motion,
    plan_quintic,
    quintic_duration_s,
    through_geometry,
    time_move,
    time_path,
    time_through,
)

WAYPOINTS = np.array(
    [
        [0.0, 0.0, 1.5, 0.0, 1.5, 0.0],
        [0.5, 0.3, 1.2, 0.2, 1.4, 0.3],
        [1.0, 0.5, 1.0, 0.4, 1.2, 0.1],
        [1.0, 0.0, 1.5, 0.0, 1.5, 0.0],
    ]
)
Q_AUBO = np.array([0.1, 0.3, 1.5, -0.3, 1.2, 0.3])


def test_ruckig_path_passes_waypoints_within_limits() -> None:
    """The ruckig path hits every waypoint and never exceeds velocity or acceleration limits."""
    lim = AUBO_I5_MOTION_LIMITS
    traj = plan_joint_motion(WAYPOINTS, lim)
    assert traj.ok, traj.reason
    s = traj.sample(0.001)
    assert joint_speeds_ok(s, lim)
    t_cum = np.cumsum((0.0, *traj.segment_durations_s))
    for t, w in zip(t_cum, WAYPOINTS, strict=True):
        np.testing.assert_allclose(traj.at_time(float(t))[0], w, atol=1e-9)
    # Finite differences agree with the reported velocities (no hidden jumps).
    fd = np.diff(s.q_rad, axis=0) / np.diff(s.t_s)[:, None]
    assert np.all(np.abs(fd) <= np.asarray(lim.max_velocity_rad_s) * 1.001)
    jerk = np.diff(s.qdd_rad_s2, axis=0) / np.diff(s.t_s)[:, None]
    assert np.all(np.abs(jerk) <= np.asarray(lim.max_jerk_rad_s3) * 1.01)
    np.testing.assert_allclose(s.qd_rad_s[-1], 0.0, atol=1e-9)


def test_via_velocities_beat_stopping_at_waypoints() -> None:
    """Passing interior waypoints with a via velocity is faster than stopping at each."""
    lim = AUBO_I5_MOTION_LIMITS
    flowing = plan_joint_motion(WAYPOINTS, lim)
    stopping = plan_joint_motion(WAYPOINTS, lim, stop_at_waypoints=True)
    assert flowing.duration_s < stopping.duration_s


def test_sample_includes_end_state() -> None:
    """Sampling at 4 ms starts at the start and ends exactly at the final waypoint and time."""
    traj = plan_joint_motion(WAYPOINTS[:2], KR270_MOTION_LIMITS)
    s = traj.sample(0.004)
    assert s.t_s[0] == 0.0
    assert s.t_s[-1] == pytest.approx(traj.duration_s)
    assert np.all(np.diff(s.t_s) <= 0.004 + 1e-12)
    np.testing.assert_allclose(s.q_rad[-1], WAYPOINTS[1], atol=1e-12)


def test_quintic_duration_respects_each_limit() -> None:
    """The scaled quintic touches its binding limit and exceeds none."""
    lim = AUBO_I5_MOTION_LIMITS
    q0, q1 = WAYPOINTS[0], WAYPOINTS[2]
    dur, s = plan_quintic(np.stack([q0, q1]), lim, 0.0005)
    assert dur == pytest.approx(quintic_duration_s(q0, q1, lim))
    assert joint_speeds_ok(s, lim, tol=1e-3)
    v_ratio = np.abs(s.qd_rad_s).max(axis=0) / np.asarray(lim.max_velocity_rad_s)
    a_ratio = np.abs(s.qdd_rad_s2).max(axis=0) / np.asarray(lim.max_acceleration_rad_s2)
    jerk = np.diff(s.qdd_rad_s2, axis=0) / np.diff(s.t_s)[:, None]
    j_ratio = np.abs(jerk).max(axis=0) / np.asarray(lim.max_jerk_rad_s3)
    assert j_ratio.max() <= 1.0 + 1e-3
    assert max(v_ratio.max(), a_ratio.max(), j_ratio.max()) > 0.98
    np.testing.assert_allclose(s.q_rad[-1], q1, atol=1e-12)


def test_ruckig_faster_than_quintic_at_equal_limits() -> None:
    """A single rest-to-rest move is shorter with ruckig than with the scaled quintic."""
    lim = KR270_MOTION_LIMITS
    q0 = np.radians([0.0, -90.0, 90.0, 0.0, 90.0, 0.0])
    q1 = np.radians([60.0, -60.0, 60.0, 30.0, 45.0, 90.0])
    traj = plan_joint_motion(np.stack([q0, q1]), lim)
    assert traj.duration_s < quintic_duration_s(q0, q1, lim)


def test_scaled_limits() -> None:
    """Scaling by s multiplies velocity by s, acceleration by s², jerk by s³; s > 1 is refused."""
    lim = AUBO_I5_MOTION_LIMITS.scaled(0.5)
    assert lim.max_velocity_rad_s[0] == pytest.approx(
        AUBO_I5_MOTION_LIMITS.max_velocity_rad_s[0] / 2
    )
    assert lim.max_jerk_rad_s3[0] == pytest.approx(AUBO_I5_MOTION_LIMITS.max_jerk_rad_s3[0] / 8)
    with pytest.raises(PlanningError):
        AUBO_I5_MOTION_LIMITS.scaled(1.5)
    with pytest.raises(PlanningError):
        MotionLimits((1.0,), (1.0, 2.0), (1.0,))


def test_bad_waypoints_raise() -> None:
    """A single waypoint or the wrong joint count breaks the contract."""
    with pytest.raises(PlanningError):
        plan_joint_motion(WAYPOINTS[:1], AUBO_I5_MOTION_LIMITS)
    with pytest.raises(PlanningError):
        plan_joint_motion(WAYPOINTS[:, :5], AUBO_I5_MOTION_LIMITS)


def test_interpolate_line_is_straight_and_geodesic() -> None:
    """Interpolated poses lie on the segment and rotate at a uniform rate about one axis."""
    T0 = AUBO_I5.fk(Q_AUBO)
    T1 = AUBO_I5.fk(Q_AUBO + np.array([0.2, -0.1, 0.1, 0.3, -0.2, 0.5]))
    T = interpolate_line(T0, T1, step_m=0.01, step_rad=0.05)
    d = T1[:3, 3] - T0[:3, 3]
    rel = T[:, :3, 3] - T0[:3, 3]
    cross = np.linalg.norm(np.cross(rel, d), axis=1) / np.linalg.norm(d)
    assert cross.max() < 1e-12
    ang = rotation_error_rad(T[:-1, :3, :3], T[1:, :3, :3])
    np.testing.assert_allclose(ang, ang[0], rtol=1e-6)
    np.testing.assert_allclose(T[-1], T1)


def test_cartesian_line_straight_up_keeps_branch() -> None:
    """A 20 cm lift keeps the TCP on the vertical line with continuous joints."""
    T_ft = np.eye(4)
    T_ft[2, 3] = 0.15
    T_goal = AUBO_I5.fk(Q_AUBO) @ T_ft
    T_goal[2, 3] += 0.20
    path = plan_cartesian_line(AUBO_I5, Q_AUBO, T_goal, T_flange_tcp=T_ft)
    assert path.ok, path.reason
    tcp = AUBO_I5.fk_batch(path.q_rad) @ T_ft
    assert np.abs(tcp[:, :2, 3] - tcp[0, :2, 3]).max() < 1e-9
    assert tcp[-1, 2, 3] == pytest.approx(T_goal[2, 3])
    assert np.abs(np.diff(path.q_rad, axis=0)).max() < 0.15
    np.testing.assert_allclose(path.q_rad[0], Q_AUBO)


def test_cartesian_line_out_of_reach_fails_with_reason() -> None:
    """A line that leaves the workspace stops with ik_unreachable or joint_jump and its fraction."""
    T_goal = AUBO_I5.fk(Q_AUBO).copy()
    T_goal[2, 3] += 2.0
    path = plan_cartesian_line(AUBO_I5, Q_AUBO, T_goal)
    assert not path.ok
    assert path.reason.split(":")[0] in {
        TrajectoryReason.IK_UNREACHABLE,
        TrajectoryReason.JOINT_JUMP,
    }
    assert 0.0 < path.failed_at_fraction < 1.0
    assert path.q_rad.shape == (0, 6)


def test_cartesian_line_rejects_jump_threshold() -> None:
    """A tiny joint-step threshold turns a feasible line into a joint_jump failure."""
    T_goal = AUBO_I5.fk(Q_AUBO).copy()
    T_goal[0, 3] += 0.1
    path = plan_cartesian_line(AUBO_I5, Q_AUBO, T_goal, max_joint_step_rad=1e-4)
    assert not path.ok
    assert path.reason == TrajectoryReason.JOINT_JUMP


def test_bench_reports_ratio_and_cycle_time() -> None:
    """The bench returns ratios below 1 (ruckig faster) and positive per-cycle times."""
    d = bench_trajectory(moves=5, seed=1)
    for arm in ("aubo_i5", "kr270"):
        assert 0.0 < d[f"ratio_mean_{arm}"] < 1.0
    assert d["update_us_mean"] > 0.0
    assert d["update_us_p99"] > 0.0
    assert d["cycles"] > 5
    text = format_trajectory_bench(d)
    assert "ruckig/quintic" in text
    assert "p99" in text
    assert math.isfinite(d["first_update_us_mean"])


def test_time_path_follows_cartesian_line_within_limits() -> None:
    """Timing a sampled 20 cm lift keeps the TCP on the line and every joint inside its limits."""
    T_goal = AUBO_I5.fk(Q_AUBO).copy()
    T_goal[2, 3] += 0.2
    line = plan_cartesian_line(AUBO_I5, Q_AUBO, T_goal, step_m=0.01)
    lim = AUBO_I5_MOTION_LIMITS.scaled(0.3)
    dur, s = time_path(line.q_rad, lim, 0.001)
    assert dur > 0.0
    assert s.t_s[-1] == pytest.approx(dur)
    p = AUBO_I5.fk_batch(s.q_rad)[:, :3, 3]
    assert np.abs(p[:, :2] - p[0, :2]).max() < 1e-4  # on the vertical line
    np.testing.assert_allclose(s.q_rad[0], Q_AUBO, atol=1e-12)
    np.testing.assert_allclose(s.q_rad[-1], line.q_rad[-1], atol=1e-12)
    np.testing.assert_allclose(s.qd_rad_s[[0, -1]], 0.0, atol=1e-9)
    assert joint_speeds_ok(s, lim)
    jerk = np.diff(s.qdd_rad_s2, axis=0) / np.diff(s.t_s)[:, None]
    assert np.all(np.abs(jerk) <= np.asarray(lim.max_jerk_rad_s3) * 1.01)
    # The path-wide bounds sped up until some joint meets one of its limits.
    reached = max(
        (np.abs(s.qd_rad_s) / lim.max_velocity_rad_s).max(),
        (np.abs(s.qdd_rad_s2) / lim.max_acceleration_rad_s2).max(),
        (np.abs(jerk) / lim.max_jerk_rad_s3).max(),
    )
    assert reached > 0.94  # (0.91 with the path-wide bounds alone)
    # Far faster than stopping at every 1 cm sample.
    assert dur < plan_joint_motion(line.q_rad, lim, stop_at_waypoints=True).duration_s


def test_time_path_of_a_standing_path_is_instant() -> None:
    """A path whose samples all coincide takes no time and stays put."""
    dur, s = time_path(np.stack([Q_AUBO, Q_AUBO, Q_AUBO]), AUBO_I5_MOTION_LIMITS, 0.004)
    assert dur == 0.0
    np.testing.assert_allclose(s.q_rad, [Q_AUBO])


def test_a_free_move_through_a_via_point_is_timed_per_joint_and_keeps_its_limits() -> None:
    """``time_move``: a free move through a via point is each joint's own ruckig timing
    (faster than one bound for the whole spline), passes the via point, keeps speed,
    acceleration and jerk limits and ends at rest on the goal; not free, or with two
    points, it is ``time_path``; ``path_geometry`` of the free move is its curve."""
    lim = AUBO_I5_MOTION_LIMITS
    w = WAYPOINTS[:3]
    dur, s = time_move(w, lim, 0.001, free=True)
    assert dur == pytest.approx(plan_joint_motion(w, lim).duration_s)
    assert dur < time_path(w, lim, 0.001)[0]
    assert joint_speeds_ok(s, lim)
    jerk = np.diff(s.qdd_rad_s2, axis=0) / np.diff(s.t_s)[:, None]
    assert np.all(np.abs(jerk) <= np.asarray(lim.max_jerk_rad_s3) * 1.01)
    assert np.linalg.norm(s.q_rad - w[1], axis=1).min() < 0.01  # through the via point
    np.testing.assert_allclose(s.q_rad[-1], w[-1], atol=1e-9)
    np.testing.assert_allclose(s.qd_rad_s[-1], 0.0, atol=1e-9)
    assert time_move(w, lim, 0.001)[0] == time_path(w, lim, 0.001)[0]
    assert time_move(w[[0, 2]], lim, 0.001, free=True)[0] == time_path(w[[0, 2]], lim, 0.001)[0]
    geo = path_geometry(w, 0.02, free=True, limits=lim)
    np.testing.assert_allclose(geo[[0, -1]], w[[0, -1]])
    assert np.linalg.norm(np.diff(geo, axis=0), axis=1).max() <= 0.02 + 0.02
    gaps = np.linalg.norm(s.q_rad[:, None, :] - geo[None, :, :], axis=2).min(axis=1)
    assert gaps.max() < 0.02
    spline = path_geometry(w, 0.02)
    assert np.abs(spline[len(spline) // 3] - geo[len(geo) // 3]).max() > 1e-3  # another curve


def _pregrasp_and_descent() -> tuple[np.ndarray, np.ndarray, MotionLimits, MotionLimits]:
    """A free move from the first waypoint through a via point to Q_AUBO, and the 8 cm
    straight descent from there at half speed (the tool cell's pregrasp and grasp)."""
    T_goal = AUBO_I5.fk(Q_AUBO).copy()
    T_goal[2, 3] -= 0.08
    line = plan_cartesian_line(AUBO_I5, Q_AUBO, T_goal, step_m=0.01)
    assert line.ok
    lim = AUBO_I5_MOTION_LIMITS
    slow = MotionLimits(
        tuple(0.5 * v for v in lim.max_velocity_rad_s),
        lim.max_acceleration_rad_s2,
        lim.max_jerk_rad_s3,
    )
    up = AUBO_I5.fk(Q_AUBO).copy()
    up[2, 3] += 0.15
    above = plan_cartesian_line(AUBO_I5, Q_AUBO, up, step_m=0.01)
    assert above.ok
    free = np.array([WAYPOINTS[2], above.q_rad[-1], Q_AUBO])  # down onto the pregrasp
    return free, line.q_rad, lim, slow


def test_a_free_move_runs_on_into_its_line_without_a_stop_and_keeps_its_limits() -> None:
    """``time_through``: the free move arrives at the join moving along the line, the
    line after it is the same straight descent ``time_path`` follows; quicker than
    stopping at the join, inside each part's speed and acceleration limits, continuous,
    at rest only at both ends; its ``through_geometry`` is the curve it samples."""
    free, line, lim, slow = _pregrasp_and_descent()
    cycle = 0.004
    move = time_through(free, line, lim, slow, cycle)
    assert move is not None
    s, j = move.sampled, move.join_index
    stop_s = time_move(free, lim, cycle, free=True)[0] + time_path(line, slow, cycle)[0]
    assert move.duration_s < stop_s - 0.1
    assert move.join_speed > 0.0
    assert s.t_s[j - 1] <= move.join_t_s < s.t_s[j]
    speed = np.linalg.norm(s.qd_rad_s, axis=1)
    assert speed[[0, -1]].max() < 1e-9
    assert speed[1:-1].min() > 0.0  # no stop on the way, the join included
    np.testing.assert_allclose(s.q_rad[0], free[0], atol=1e-12)
    np.testing.assert_allclose(s.q_rad[-1], line[-1], atol=1e-12)
    assert np.all(np.abs(s.qd_rad_s[:j]) <= np.asarray(lim.max_velocity_rad_s) + 1e-6)
    assert np.all(np.abs(s.qd_rad_s[j:]) <= np.asarray(slow.max_velocity_rad_s) + 1e-6)
    assert np.all(np.abs(s.qdd_rad_s2) <= np.asarray(lim.max_acceleration_rad_s2) + 1e-6)
    steps = np.abs(np.diff(s.q_rad, axis=0))
    assert np.all(steps <= np.asarray(lim.max_velocity_rad_s) * cycle * 1.01)
    p = AUBO_I5.fk_batch(s.q_rad[j:])[:, :3, 3]
    assert np.abs(p[:, :2] - p[-1, :2]).max() < 2e-4  # straight down after the join
    geo = through_geometry(move, 0.02)
    np.testing.assert_allclose(geo[[0, -1]], s.q_rad[[0, -1]])
    gaps = np.linalg.norm(s.q_rad[:, None, :] - geo[None, :, :], axis=2).min(axis=1)
    assert gaps.max() < 0.02
    with pytest.raises(PlanningError, match="begin where"):
        time_through(free, line[1:], lim, slow, cycle)
    # Down onto the join to go straight back up from it: turning round costs more than
    # the stop, so there is no blend.
    up = AUBO_I5.fk(Q_AUBO).copy()
    up[2, 3] += 0.15
    back_up = plan_cartesian_line(AUBO_I5, Q_AUBO, up, step_m=0.01).q_rad
    assert time_through(free, back_up, lim, slow, cycle) is None


def test_a_move_stopped_at_its_join_brakes_on_the_line_and_goes_on_from_rest() -> None:
    """``brake_on_line`` goes on from the join's sample grid, slowing on the line to
    rest within twice ``JOIN_BRAKE_SHARE`` of it (the jerk ramps add to v²/2a), never
    faster than it entered; what is left of the line starts there and ends at its end."""
    free, line, lim, slow = _pregrasp_and_descent()
    cycle = 0.004
    move = time_through(free, line, lim, slow, cycle)
    assert move is not None
    braked, rest = brake_on_line(move, cycle)
    j = move.join_index
    steps = np.linalg.norm(np.diff(np.vstack([move.sampled.q_rad[j - 1], braked]), axis=0), axis=1)
    assert steps[0] == pytest.approx(np.linalg.norm(move.sampled.qd_rad_s[j - 1]) * cycle, rel=0.2)
    assert np.all(np.diff(steps) <= 1e-9)  # slowing all the way
    assert steps[-1] < 1e-6
    length = np.linalg.norm(np.diff(line, axis=0), axis=1).sum()
    gone = np.linalg.norm(np.diff(np.vstack([line[0], braked]), axis=0), axis=1).sum()
    assert 0.0 < gone < 2 * JOIN_BRAKE_SHARE * length
    p = AUBO_I5.fk_batch(np.vstack([braked, rest]))[:, :3, 3]
    assert np.abs(p[:, :2] - p[-1, :2]).max() < 2e-4  # on the descent's line
    np.testing.assert_allclose(rest[0], braked[-1], atol=1e-12)
    np.testing.assert_allclose(rest[-1], line[-1], atol=1e-12)
