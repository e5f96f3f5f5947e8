"""Plants on the world: emulator-facing joint and jaw seams move the pybullet robots."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
import pytest
import trimesh

from drivers.sim.layout import default_log_cell, default_tool_cell
from drivers.sim.physics_plants import WorldAxisPlant, WorldJawPlant, WorldJointPlant
from drivers.sim.world import SimWorld, WorldConfig
from planning.kinematics import AUBO_I5, KR270


def _wait(cond: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Poll ``cond`` until it holds or the timeout passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def test_kuka_joint_plant_tracks_in_kuka_convention() -> None:
    """KUKA #1 reaches a commanded pose; its flange matches planning's FK of those joints."""
    with SimWorld(default_log_cell(), WorldConfig(real_time=False)) as world:
        plant = WorldJointPlant(world, "kuka1")
        np.testing.assert_allclose(plant.joint_positions_rad(),
                                   np.radians([0, -90, 90, 0, 90, 0]), atol=1e-3)  # fmt: skip
        q = np.radians([20.0, -80.0, 100.0, 15.0, 60.0, -30.0])
        plant.command_joint_positions_rad(q)
        world.step(720)
        np.testing.assert_allclose(plant.joint_positions_rad(), q, atol=2e-3)
        np.testing.assert_allclose(world.flange_pose("kuka1")[:3, 3], KR270.fk(q)[:3, 3], atol=5e-3)


def test_kuka_spindle_robot_faces_the_gripper_robot() -> None:
    """KUKA #2's flange pose is its base pose times planning's FK."""
    lay = default_log_cell()
    with SimWorld(lay, WorldConfig(real_time=False)) as world:
        q = np.radians([-10.0, -70.0, 95.0, 0.0, 40.0, 0.0])
        WorldJointPlant(world, "kuka2").command_joint_positions_rad(q)
        world.step(720)
        expected = lay.spindle_robot_base.matrix() @ KR270.fk(q)
        np.testing.assert_allclose(world.flange_pose("kuka2"), expected, atol=5e-3)


def test_aubo_plant_moves_the_arm_in_the_running_world() -> None:
    """With the physics thread running, an AUBO setpoint is reached and matches planning FK."""
    with SimWorld(default_tool_cell(), WorldConfig(real_time=False)) as world:
        plant = WorldJointPlant(world, "aubo")
        q = np.array([0.5, -0.1, 1.5, 0.3, 1.2, 0.4])
        world.start()
        plant.command_joint_positions_rad(q)
        assert _wait(lambda: bool(np.allclose(plant.joint_positions_rad(), q, atol=2e-3)))
        world.stop()
        np.testing.assert_allclose(world.flange_pose("aubo"), AUBO_I5.fk(q), atol=5e-3)


def test_jaw_plant_closes_on_object_and_reports_current() -> None:
    """The Fin Ray plant stops on a box, reports contact and force current, then opens."""
    over_bed = dataclasses.replace(
        default_tool_cell(), home_q_rad=(0.0, -0.26, 1.75, 0.44, 1.57, 0.0)
    )
    with SimWorld(over_bed, WorldConfig(real_time=False)) as world:
        T = world.tcp_pose("aubo")
        T_obj = np.eye(4)
        T_obj[:3, 3] = [T[0, 3], T[1, 3], 0.08]
        world.add_object(trimesh.creation.box((0.04, 0.05, 0.16)), 0.5, None, 0.5, T_obj)
        jaw = WorldJawPlant(world, "aubo", amps_per_newton=0.02, idle_current_a=0.1)
        assert jaw.width_m() == pytest.approx(0.12, abs=1e-3)
        assert not jaw.contact()
        assert jaw.current_a() == pytest.approx(0.1)
        world.start()
        jaw.command(0.0, 12.0, 0.1)
        assert _wait(jaw.contact)
        world.stop()
        assert jaw.width_m() == pytest.approx(0.04, abs=2e-3)
        assert jaw.current_a() == pytest.approx(0.1 + 0.02 * 12.0)
        jaw.command(0.10, 12.0, 0.1)
        world.step(240)
        assert not jaw.contact()
        assert jaw.width_m() == pytest.approx(0.10, abs=2e-3)


def test_axis_plants_set_spacing_and_angle() -> None:
    """The dual gripper's jaw spacing L and angle θ follow their plants' commands."""
    with SimWorld(default_log_cell(), WorldConfig(real_time=False)) as world:
        spacing = WorldAxisPlant(world, "kuka1", "spacing")
        theta = WorldAxisPlant(world, "kuka1", "theta")
        spacing.command(0.9, 2000.0, 0.4)
        theta.command(math.radians(30.0), 1000.0, 1.0)
        world.step(720)
        assert spacing.width_m() == pytest.approx(0.9, abs=2e-3)
        assert theta.width_m() == pytest.approx(math.radians(30.0), abs=2e-3)
        assert not spacing.contact()
        with pytest.raises(ValueError, match="unknown axis"):
            WorldAxisPlant(world, "kuka1", "tilt")


def test_joint_speed_limit_caps_a_jump() -> None:
    """A 1 rad setpoint jump on A1 is followed no faster than the 105 °/s limit."""
    with SimWorld(default_log_cell(), WorldConfig(real_time=False)) as world:
        plant = WorldJointPlant(world, "kuka1")
        q0 = plant.joint_positions_rad()
        q = q0.copy()
        q[0] += 1.0
        plant.command_joint_positions_rad(q)
        world.step(48)  # 0.2 s
        moved = abs(plant.joint_positions_rad()[0] - q0[0])
        assert 0.5 * math.radians(105.0) * 0.2 < moved <= math.radians(105.0) * 0.2 * 1.02
