"""Generated URDFs: they load in pybullet, match planning's kinematics, and are stable text."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
from pybullet_utils.bullet_client import BulletClient

from drivers.sim import urdf
from planning.kinematics import AUBO_I5, KR270


@pytest.fixture
def client() -> Iterator[BulletClient]:
    """A DIRECT pybullet client, closed after the test."""
    c = BulletClient(connection_mode=pb.DIRECT)
    yield c
    c.disconnect()


def _load(c: BulletClient, model: urdf.RobotModel, tmp_path: Path) -> tuple[int, dict[str, int]]:
    body = c.loadURDF(str(model.write(tmp_path)), useFixedBase=True)
    names = {}
    for i in range(c.getNumJoints(body)):
        info = c.getJointInfo(body, i)
        names[info[1].decode()] = i
        names[info[12].decode()] = i
    return body, names


def _flange(
    c: BulletClient,
    body: int,
    names: dict[str, int],
    model: urdf.RobotModel,
    q: np.ndarray,
    *,
    link: str = "flange",
) -> np.ndarray:
    for joint, value, sign in zip(model.arm_joints, q, model.joint_signs, strict=True):
        c.resetJointState(body, names[joint], sign * float(value))
    state = c.getLinkState(body, names[link], computeForwardKinematics=True)
    T = np.eye(4)
    T[:3, :3] = np.reshape(c.getMatrixFromQuaternion(state[5]), (3, 3))
    T[:3, 3] = state[4]
    return T


def test_kuka_home_flange_position(client: BulletClient, tmp_path: Path) -> None:
    """At KUKA {0, -90, 90, 0, 90, 0} deg the flange is at (1.550, 0, 1.544) m, face down."""
    model = urdf.kr270_r2700("dual_gripper")
    body, names = _load(client, model, tmp_path)
    T = _flange(client, body, names, model, np.radians([0.0, -90.0, 90.0, 0.0, 90.0, 0.0]))
    np.testing.assert_allclose(T[:3, 3], [1.550, 0.0, 1.544], atol=1e-6)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)


@pytest.mark.parametrize("tool", ["none", "dual_gripper", "spindle"])
def test_kuka_matches_planning_fk(client: BulletClient, tmp_path: Path, tool: str) -> None:
    """The KUKA URDF flange pose equals planning's OPW FK over random in-limit joints."""
    model = urdf.kr270_r2700(tool)
    body, names = _load(client, model, tmp_path)
    rng = np.random.default_rng(7)
    lo = np.array(KR270.limits.lower_rad)
    hi = np.array(KR270.limits.upper_rad)
    for _ in range(20):
        q = rng.uniform(np.maximum(lo, -2.5), np.minimum(hi, 2.5))
        np.testing.assert_allclose(_flange(client, body, names, model, q), KR270.fk(q), atol=1e-6)


def test_aubo_matches_planning_fk(client: BulletClient, tmp_path: Path) -> None:
    """The AUBO URDF flange pose equals planning's UR-type FK over random joints."""
    model = urdf.aubo_i5()
    body, names = _load(client, model, tmp_path)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-3.0, 3.0, 6)
        np.testing.assert_allclose(_flange(client, body, names, model, q), AUBO_I5.fk(q), atol=1e-6)


def test_kuka_limits_follow_axis_signs(client: BulletClient, tmp_path: Path) -> None:
    """A negated KUKA axis gets its range mirrored; A2's asymmetric range is kept."""
    model = urdf.kr270_r2700()
    body, names = _load(client, model, tmp_path)
    a2 = client.getJointInfo(body, names["a2"])
    assert a2[8] == pytest.approx(math.radians(-140.0))
    assert a2[9] == pytest.approx(math.radians(-5.0))
    a5 = client.getJointInfo(body, names["a5"])
    assert a5[9] == pytest.approx(math.radians(122.5))


def test_end_effectors_have_their_joints(client: BulletClient, tmp_path: Path) -> None:
    """Fin Ray fingers open 10-120 mm; the dual gripper has θ, two slides and four fingers."""
    aubo = urdf.aubo_i5()
    body, names = _load(client, aubo, tmp_path)
    (jaw,) = aubo.jaws
    for joint in jaw.finger_joints:
        info = client.getJointInfo(body, names[joint])
        assert info[2] == pb.JOINT_PRISMATIC
        assert (info[8], info[9]) == pytest.approx((0.005, 0.060))
    kuka = urdf.kr270_r2700("dual_gripper")
    body, names = _load(client, kuka, tmp_path)
    assert client.getJointInfo(body, names["dg_theta"])[2] == pb.JOINT_REVOLUTE
    assert [client.getJointInfo(body, names[j])[2] for j in kuka.extra_joints[1:]] == [
        pb.JOINT_PRISMATIC
    ] * 2
    assert len(kuka.jaws) == 2
    assert all(len(j.finger_joints) == 2 for j in kuka.jaws)
    spindle = urdf.kr270_r2700("spindle")
    body, names = _load(client, spindle, tmp_path)
    tcp = _flange(client, body, names, spindle, np.radians([0, -90, 90, 0, 90, 0]), link="tcp")
    expected = urdf.SPINDLE_BODY_LENGTH_M + urdf.CUTTER_LENGTH_M
    assert tcp[2, 3] == pytest.approx(1.544 - expected)


def test_masses_are_plausible(client: BulletClient, tmp_path: Path) -> None:
    """Every link has positive mass and inertia; the AUBO arm weighs about its 24 kg."""
    model = urdf.aubo_i5(with_gripper=False)
    body, _ = _load(client, model, tmp_path)
    total = client.getDynamicsInfo(body, -1)[0]
    for i in range(client.getNumJoints(body)):
        info = client.getDynamicsInfo(body, i)
        assert info[0] > 0.0
        assert min(info[2]) > 0.0
        total += info[0]
    assert 20.0 < total < 28.0


def test_text_is_deterministic_and_cached(tmp_path: Path) -> None:
    """Two generations give the same text; writing twice reuses one content-named file."""
    a, b = urdf.kr270_r2700("spindle"), urdf.kr270_r2700("spindle")
    assert a.urdf == b.urdf
    assert a.write(tmp_path) == b.write(tmp_path)
    assert len(list(tmp_path.glob("*.urdf"))) == 1
    assert urdf.kr270_r2700("dual_gripper").write(tmp_path) != a.write(tmp_path)


def test_unknown_tool_is_rejected() -> None:
    """Asking for a tool that does not exist is a broken contract."""
    with pytest.raises(ValueError, match="unknown KUKA tool"):
        urdf.kr270_r2700("laser")
