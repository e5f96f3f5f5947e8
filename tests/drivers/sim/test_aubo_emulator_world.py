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


def test_the_drivers_torque_reads_weigh_a_load_the_world_arm_holds() -> None:
    """``getJointCurrents`` over the codec link, from the pybullet arm's joint motors
    (with the emulator's current noise): a 0.62 kg load fixed 5 cm off the TCP, then
    taken away, weighs 0.62 kg within 0.08 kg by ``planning.payload``, and the arm's own
    weight cancels."""
    import pybullet as pb

    from planning.payload import payload_change

    with SimWorld(default_tool_cell(), WorldConfig(real_time=False)) as world:
        plant = WorldJointPlant(world, "aubo")
        q = plant.joint_positions_rad() + np.array([0.6, -0.2, 0.3, 0.2, 0.1, 0.3])
        world.command_joints_rad("aubo", q)
        world.step(600)
        with AuboEmulator(plant) as emu:
            cfg = AuboConfig(host="127.0.0.1", port=emu.port, link="codec", timeout_s=1.0)
            with AuboArm(cfg) as arm:
                arm.connect(timeout_s=5.0)

                def mean_torques() -> np.ndarray:
                    return np.mean([arm.joint_torques_nm() for _ in range(4)], axis=0)

                c = world.client
                tcp = world._robots["aubo"].tcp  # the test's load hangs where a tool would
                body = c.createMultiBody(0.62, c.createCollisionShape(pb.GEOM_SPHERE, radius=0.01))
                c.setCollisionFilterGroupMask(body, -1, 0, 0)
                cid = c.createConstraint(
                    world._robots["aubo"].body, tcp, body, -1, pb.JOINT_FIXED,
                    [0, 0, 0], [0.05, 0.0, 0.03], [0, 0, 0],
                )  # fmt: skip
                world.step(300)
                q_read = tuple(float(v) for v in arm.joint_positions_rad())
                loaded = mean_torques()
                c.removeConstraint(cid)
                c.removeBody(body)
                world.step(300)
                empty = mean_torques()
    change = payload_change(AUBO_I5, q_read, loaded, empty)
    assert abs(change.mass_kg - 0.62) < 0.08
    assert change.residual_nm < 0.5


def test_the_empty_world_arm_learnt_at_the_tare_poses_weighs_a_lifted_load() -> None:
    """The tool planner's tare poses, read through the driver and the emulator (with
    its current noise) with the pybullet arm empty at rest at each: the learnt empty arm
    weighs a 0.62 kg load at three lift poses it was never read at within 0.05 kg."""
    import math

    import pybullet as pb

    from cells.tool_planner import ToolPlanner, ToolPlannerConfig
    from planning.tool_grasp import top_down_tcp

    planner = ToolPlanner(ToolPlannerConfig())
    poses = planner.tare_poses("picker")
    with SimWorld(default_tool_cell(), WorldConfig(real_time=False)) as world:
        plant = WorldJointPlant(world, "aubo")
        with AuboEmulator(plant) as emu:
            cfg = AuboConfig(host="127.0.0.1", port=emu.port, link="codec", timeout_s=1.0)
            with AuboArm(cfg) as arm:
                arm.connect(timeout_s=5.0)

                def read_at(q: tuple[float, ...]) -> tuple[tuple[float, ...], tuple[float, ...]]:
                    world.command_joints_rad("aubo", np.asarray(q))
                    world.step(400)
                    tau = np.mean([arm.joint_torques_nm() for _ in range(8)], axis=0)
                    q_read = tuple(float(v) for v in arm.joint_positions_rad())
                    return q_read, tuple(float(v) for v in tau)

                reads = [read_at(q) for q in poses]
                fit = planner.learn_empty_arm("picker", *map(tuple, zip(*reads, strict=True)))
                assert fit.ok, fit.detail
                c = world.client
                robot = world._robots["aubo"]
                body = c.createMultiBody(0.62, c.createCollisionShape(pb.GEOM_SPHERE, radius=0.01))
                c.setCollisionFilterGroupMask(body, -1, 0, 0)
                c.createConstraint(
                    robot.body, robot.tcp, body, -1, pb.JOINT_FIXED,
                    [0, 0, 0], [0.04, 0.0, 0.02], [0, 0, 0],
                )  # fmt: skip
                masses = []
                for x, y, yaw in ((0.4, 0.1, 0.3), (0.6, -0.2, 2.0), (0.5, 0.3, -1.2)):
                    T = top_down_tcp(np.array([x, y, 0.24]), yaw)
                    ik = planner._robot.ik(T @ np.linalg.inv(planner._T_ft), poses[0])
                    assert ik.ok
                    q_read, tau = read_at(tuple(float(v) for v in ik.best_rad))
                    held = planner.load_held("picker", q_read, tau)
                    assert held is not None
                    masses.append(held.mass_kg)
    assert all(math.isfinite(m) and abs(m - 0.62) < 0.05 for m in masses), masses
