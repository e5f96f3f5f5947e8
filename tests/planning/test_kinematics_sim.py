"""Contract test: planning.kinematics FK agrees with the simulator's generated URDFs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planning.kinematics import AUBO_I5, KR270, RobotKinematics

pb = pytest.importorskip("pybullet")
urdf = pytest.importorskip("drivers.sim.urdf")


@pytest.mark.parametrize(
    ("name", "kin"),
    [pytest.param("kr270", KR270, id="kr270"), pytest.param("aubo_i5", AUBO_I5, id="aubo_i5")],
)
def test_fk_matches_sim_urdf_flange(name: str, kin: RobotKinematics, tmp_path: Path) -> None:
    """At 20 random configurations pybullet's flange link equals our FK (float32 precision)."""
    model = urdf.kr270_r2700() if name == "kr270" else urdf.aubo_i5(False)
    client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(model.write(tmp_path)), useFixedBase=True, physicsClientId=client)
        n = pb.getNumJoints(body, physicsClientId=client)
        info = [pb.getJointInfo(body, i, physicsClientId=client) for i in range(n)]
        joint = {row[1].decode(): i for i, row in enumerate(info)}
        link = {row[12].decode(): i for i, row in enumerate(info)}
        rng = np.random.default_rng(0)
        lo, hi = np.asarray(kin.limits.lower_rad), np.asarray(kin.limits.upper_rad)
        for _ in range(20):
            q = rng.uniform(lo, hi)
            for j, jname in enumerate(model.arm_joints):
                pb.resetJointState(
                    body, joint[jname], model.joint_signs[j] * q[j], physicsClientId=client
                )
            state = pb.getLinkState(
                body, link[model.flange_link], computeForwardKinematics=True, physicsClientId=client
            )
            R = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            T = kin.fk(q)
            np.testing.assert_allclose(T[:3, 3], state[4], atol=1e-6)
            np.testing.assert_allclose(T[:3, :3], R, atol=1e-6)
    finally:
        pb.disconnect(physicsClientId=client)
