"""Tests of planning.kinematics: FK against published checks, all-solution IK round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from common.errors import PlanningError
from planning.kinematics import (
    AUBO_I5,
    KR270,
    IKReason,
    RobotKinematics,
    T_tool0_kukaflange,
    rotation_error_rad,
)

ROBOTS = [pytest.param(KR270, id="kr270"), pytest.param(AUBO_I5, id="aubo_i5")]


def _random_q(robot: RobotKinematics, n: int, seed: int) -> NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    lo = np.asarray(robot.limits.lower_rad)
    hi = np.asarray(robot.limits.upper_rad)
    return rng.uniform(lo, hi, size=(n, 6))


def _rpy(r: float, p: float, y: float) -> NDArray[np.float64]:
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    Ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    Rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


# Joint origins of the vendor description (AuboRobot/aubo_robot, aubo_i5.urdf),
# with its rounded 3.1416 / 1.5708 read as π and π/2.
_AUBO_URDF = [
    ((0.0, 0.0, 0.122), (0.0, 0.0, math.pi)),
    ((0.0, 0.1215, 0.0), (-math.pi / 2, -math.pi / 2, 0.0)),
    ((0.408, 0.0, 0.0), (-math.pi, 0.0, 0.0)),
    ((0.376, 0.0, 0.0), (math.pi, 0.0, math.pi / 2)),
    ((0.0, 0.1025, 0.0), (-math.pi / 2, 0.0, 0.0)),
    ((0.0, -0.094, 0.0), (math.pi / 2, 0.0, 0.0)),
]


def _aubo_urdf_fk(q: NDArray[np.float64]) -> NDArray[np.float64]:
    T = np.eye(4)
    for (xyz, rpy), qi in zip(_AUBO_URDF, q, strict=True):
        origin = np.eye(4)
        origin[:3, :3] = _rpy(*rpy)
        origin[:3, 3] = xyz
        joint = np.eye(4)
        joint[:3, :3] = _rpy(0.0, 0.0, float(qi))
        T = T @ origin @ joint
    return T


def test_kr270_flange_at_published_check_pose() -> None:
    """At KUKA joints {0, -90, 90, 0, 90, 0} deg the flange is at (1.550, 0, 1.544) m, down."""
    T = KR270.fk(np.radians([0.0, -90.0, 90.0, 0.0, 90.0, 0.0]))
    np.testing.assert_allclose(T[:3, 3], [1.550, 0.0, 1.544], atol=1e-9)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)


def test_kr270_axis_signs_follow_kuka() -> None:
    """A positive KUKA A1 turns the arm clockwise seen from above (A1 negated against the model)."""
    T = KR270.fk(np.radians([30.0, -90.0, 90.0, 0.0, 90.0, 0.0]))
    assert T[1, 3] < -0.5
    T_a2 = KR270.fk(np.radians([0.0, -60.0, 90.0, 0.0, 90.0, 0.0]))
    assert T_a2[0, 3] > 1.55  # A2 towards -5 deg leans the arm forward


def test_aubo_fk_matches_vendor_urdf_chain() -> None:
    """AUBO i5 FK equals the vendor URDF joint chain composed link by link."""
    q = _random_q(AUBO_I5, 50, seed=11)
    T = AUBO_I5.fk_batch(q)
    for qi, Ti in zip(q, T, strict=True):
        np.testing.assert_allclose(Ti, _aubo_urdf_fk(qi), atol=1e-12)


def test_aubo_zero_pose_is_upright() -> None:
    """At q = 0 the AUBO i5 stands straight up: flange 1.0085 m high, 0.2155 m aside."""
    T = AUBO_I5.fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.2155, 1.0085], atol=1e-12)


@pytest.mark.parametrize("robot", ROBOTS)
def test_ik_round_trip_10000_random_poses(robot: RobotKinematics) -> None:
    """For 10,000 random in-limit configurations IK returns the original among valid solutions."""
    q = _random_q(robot, 10_000, seed=20240)
    T = robot.fk_batch(q)
    results = robot.ik_batch(T)
    assert len(results) == len(q)
    all_sols, owner = [], []
    for i, res in enumerate(results):
        assert res.ok, res.reason
        assert res.reason == ""
        all_sols.append(res.solutions_rad)
        owner.extend([i] * len(res.solutions_rad))
        # The configuration that produced the pose is one of the solutions.
        assert np.abs(res.solutions_rad - q[i]).max(axis=1).min() < 1e-6
    sols = np.concatenate(all_sols)
    idx = np.asarray(owner)
    assert robot.within_limits(sols).all()
    T_sol = robot.fk_batch(sols)
    pos_err = np.linalg.norm(T_sol[:, :3, 3] - T[idx, :3, 3], axis=-1)
    rot_err = rotation_error_rad(T_sol[:, :3, :3], T[idx, :3, :3])
    assert pos_err.max() < 1e-6
    assert rot_err.max() < 1e-6


@pytest.mark.parametrize("robot", ROBOTS)
def test_solutions_ranked_by_distance_to_reference(robot: RobotKinematics) -> None:
    """Solutions come closest-to-q_ref first, and the reference's own pose returns it first."""
    q = _random_q(robot, 200, seed=5)
    q_ref = _random_q(robot, 200, seed=6)
    for res, qr in zip(robot.ik_batch(robot.fk_batch(q), q_ref), q_ref, strict=True):
        d = np.linalg.norm(res.solutions_rad - qr, axis=1)
        assert np.all(np.diff(d) >= -1e-12)
    own = robot.ik_batch(robot.fk_batch(q_ref), q_ref)
    for res, qr in zip(own, q_ref, strict=True):
        np.testing.assert_allclose(res.best_rad, qr, atol=1e-8)


def test_aubo_generic_pose_has_eight_solutions() -> None:
    """A generic AUBO pose well inside the workspace has the full 2x2x2 set of branches."""
    q = np.array([0.1, 0.3, 1.5, -0.3, 1.2, 0.3])
    res = AUBO_I5.ik(AUBO_I5.fk(q))
    assert res.ok
    assert res.solutions_rad.shape == (8, 6)


def test_kr270_multiturn_wrist_alternatives_are_listed() -> None:
    """A4 and A6 span ±350 deg, so each solution also appears with A4 and A6 shifted by 2π."""
    q = np.radians([10.0, -80.0, 100.0, 40.0, 50.0, -30.0])
    res = KR270.ik(KR270.fk(q), q)
    shifted = q + np.array([0.0, 0.0, 0.0, -2 * math.pi, 0.0, 2 * math.pi])
    assert np.abs(res.solutions_rad - shifted).max(axis=1).min() < 1e-9
    assert len(res.solutions_rad) > 8
    np.testing.assert_allclose(res.best_rad, q, atol=1e-9)


@pytest.mark.parametrize("robot", ROBOTS)
def test_wrist_singular_pose_is_solved(robot: RobotKinematics) -> None:
    """With the wrist stretched (q5 = 0) IK reproduces the pose, keeping q_ref's free joint."""
    q = np.array([0.2, -1.2 if robot is KR270 else 0.3, 1.1, 0.7, 0.0, 0.4])
    T = robot.fk(q)
    res = robot.ik(T, q)
    assert res.ok
    T_back = robot.fk(res.best_rad)
    assert np.linalg.norm(T_back[:3, 3] - T[:3, 3]) < 1e-9
    assert rotation_error_rad(T_back[:3, :3], T[:3, :3]) < 1e-9
    np.testing.assert_allclose(res.best_rad, q, atol=1e-9)


@pytest.mark.parametrize("robot", ROBOTS)
def test_far_pose_is_out_of_reach(robot: RobotKinematics) -> None:
    """A flange 10 m away gives ok=False, reason out_of_reach, no solutions, and no exception."""
    T = np.eye(4)
    T[:3, 3] = [10.0, 0.0, 1.0]
    res = robot.ik(T)
    assert not res.ok
    assert res.reason == IKReason.OUT_OF_REACH
    assert res.solutions_rad.shape == (0, 6)
    with pytest.raises(PlanningError):
        _ = res.best_rad


@pytest.mark.parametrize(
    ("robot", "q"),
    [
        # Found by a seeded search over the full ±π box: every branch breaks a limit.
        pytest.param(KR270, [-0.436, 0.545, 1.494, 2.867, -1.356, 0.933], id="kr270"),
        pytest.param(AUBO_I5, [-2.049, 1.683, 2.75, 0.241, -3.085, -2.738], id="aubo_i5"),
    ],
)
def test_pose_reachable_only_outside_limits(robot: RobotKinematics, q: list[float]) -> None:
    """A pose whose every arm solution breaks a joint limit gives reason joint_limits."""
    res = robot.ik(robot.fk(np.asarray(q)))
    assert not res.ok
    assert res.reason == IKReason.JOINT_LIMITS


@pytest.mark.parametrize("robot", ROBOTS)
def test_ik_tcp_accounts_for_tool_offset(robot: RobotKinematics) -> None:
    """ik_tcp solves for the flange such that flange @ T_flange_tcp lands on the TCP target."""
    T_flange_tcp = np.eye(4)
    T_flange_tcp[:3, :3] = _rpy(0.1, -0.2, 0.3)
    T_flange_tcp[:3, 3] = [0.01, -0.02, 0.15]
    q = _random_q(robot, 1, seed=9)[0]
    T_base_tcp = robot.fk(q) @ T_flange_tcp
    res = robot.ik_tcp(T_base_tcp, T_flange_tcp, q)
    assert res.ok
    np.testing.assert_allclose(robot.fk(res.best_rad) @ T_flange_tcp, T_base_tcp, atol=1e-9)


def test_results_are_read_only() -> None:
    """Returned solution arrays cannot be modified in place."""
    res = AUBO_I5.ik(AUBO_I5.fk(np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])))
    with pytest.raises(ValueError, match="read-only"):
        res.solutions_rad[0, 0] = 1.0


@pytest.mark.parametrize(
    "bad",
    [np.eye(3), np.full((4, 4), np.nan), np.diag([2.0, 1.0, 1.0, 1.0]), np.diag([-1.0, 1, 1, 1])],
    ids=["shape", "nan", "not_orthonormal", "reflection"],
)
def test_malformed_pose_raises_planning_error(bad: NDArray[np.float64]) -> None:
    """Poses that are not rigid transforms break the contract and raise PlanningError."""
    with pytest.raises(PlanningError):
        KR270.ik(bad)


def test_bad_reference_shape_raises() -> None:
    """A q_ref of the wrong shape raises PlanningError instead of broadcasting silently."""
    T = np.stack([AUBO_I5.fk(np.zeros(6))] * 3)
    with pytest.raises(PlanningError):
        AUBO_I5.ik_batch(T, np.zeros((2, 6)))


def test_instances_satisfy_protocol() -> None:
    """Both module-level arms satisfy the RobotKinematics protocol."""
    assert isinstance(KR270, RobotKinematics)
    assert isinstance(AUBO_I5, RobotKinematics)


def test_kuka_flange_convention_constant() -> None:
    """KUKA's $FLANGE x axis is tool0's z axis (the flange normal)."""
    np.testing.assert_allclose(T_tool0_kukaflange[:3, 0], [0.0, 0.0, 1.0])
    R = T_tool0_kukaflange[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize("robot", ROBOTS)
def test_link_points_form_rigid_chain(robot: RobotKinematics) -> None:
    """Link points start at the base, end at the flange and keep constant link lengths."""
    q = _random_q(robot, 100, seed=4)
    pts = robot.link_points_batch(q)
    np.testing.assert_allclose(pts[:, 0], 0.0)
    np.testing.assert_allclose(pts[:, -1], robot.fk_batch(q)[:, :3, 3], atol=1e-12)
    lengths = np.linalg.norm(np.diff(pts, axis=1), axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape), atol=1e-12)


def test_aubo_link_points_at_zero_match_urdf_joints() -> None:
    """At q = 0 the AUBO link points are the vendor URDF's joint origins."""
    pts = AUBO_I5.link_points_batch(np.zeros((1, 6)))[0]
    expected = [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.122],
        [0.0, -0.1215, 0.122],
        [0.0, -0.1215, 0.530],
        [0.0, -0.1215, 0.906],
        [0.0, -0.1215, 1.0085],
        [0.0, -0.2155, 1.0085],
    ]
    np.testing.assert_allclose(pts, expected, atol=1e-12)


@pytest.mark.parametrize("robot", ROBOTS)
def test_slightly_non_orthonormal_pose_is_solved(robot: RobotKinematics) -> None:
    """A pose rounded to float32 (rotation off by ~1e-7) is still solved, not rejected."""
    q = _random_q(robot, 50, seed=8)
    T32 = robot.fk_batch(q).astype(np.float32).astype(np.float64)
    for res, qi in zip(robot.ik_batch(T32, q), q, strict=True):
        assert res.ok, res.reason
        assert np.abs(res.best_rad - qi).max() < 1e-5


@pytest.mark.parametrize("robot", ROBOTS)
def test_reachable_batch_matches_ik_ok(robot: RobotKinematics) -> None:
    """reachable_batch gives exactly ik_batch's ok flags, on reachable and unreachable poses."""
    rng = np.random.default_rng(12)
    q = rng.uniform(-math.pi, math.pi, (2000, 6))  # the full box: some break limits
    T = robot.fk_batch(q)
    T[::7, :3, 3] *= 3.0  # and some far out of reach
    expected = np.array([r.ok for r in robot.ik_batch(T)])
    assert 0 < expected.sum() < len(expected)
    np.testing.assert_array_equal(robot.reachable_batch(T), expected)
