"""The AUBO driver drives the pybullet AUBO through the ARCS emulator and the world plant."""

from __future__ import annotations

import numpy as np

from drivers.aubo.config import AuboConfig
from drivers.aubo.driver import AuboArm
from drivers.base import JointPath, MotionOutcome
from drivers.sim.aubo_emulator import AuboEmulator
from drivers.sim.layout import default_tool_cell
from drivers.sim.physics_plants import WorldJointPlant
from drivers.sim.world import SimWorld, WorldConfig
from planning.kinematics import AUBO_I5


def test_driver_moves_the_world_aubo_through_the_emulator() -> None:
    """A three-waypoint path over the codec link ends with the physics arm at the goal."""
    with SimWorld(default_tool_cell(), WorldConfig(real_time=True)) as world:
        plant = WorldJointPlant(world, "aubo")
        q0 = plant.joint_positions_rad()
        world.start()
        with AuboEmulator(plant) as emu:
            cfg = AuboConfig(
                host="127.0.0.1",
                port=emu.port,
                link="codec",
                timeout_s=1.0,
                max_acceleration_rad_s2=(10.0,) * 6,
                settle_s=2.0,
            )
            offsets = (
                (0.2, 0.0, 0.0, 0.0, 0.0, 0.0),
                (0.2, -0.15, 0.2, 0.0, 0.1, 0.0),
                (0.0, 0.1, 0.1, 0.2, 0.0, -0.2),
            )
            path = JointPath(tuple(tuple(float(x) for x in q0 + np.asarray(o)) for o in offsets))
            with AuboArm(cfg) as arm:
                arm.connect(timeout_s=5.0)
                result = arm.move_path(path, timeout_s=30.0)
        world.stop()
        assert result.outcome is MotionOutcome.FINISHED
        np.testing.assert_allclose(result.q_rad, path.waypoints_rad[-1], atol=2e-3)
        goal = np.asarray(path.waypoints_rad[-1])
        np.testing.assert_allclose(world.flange_pose("aubo"), AUBO_I5.fk(goal), atol=5e-3)
