"""Contract: every Modbus gripper implementation satisfies drivers.base.Gripper and behaves so."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterator

import pytest

from drivers.base import Gripper, GripperStatus, GripResult
from drivers.gripper import (
    FinRayGripper,
    FinRayGripperConfig,
    RailDualGripper,
    RailDualGripperConfig,
)
from drivers.gripper.config import AxisConfig
from drivers.gripper.units import AxisScale
from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
from drivers.sim.plants import KinematicJawPlant

FINRAY = AxisScale(0.010, 0.120, speed_min_m_s=0.05, speed_max_m_s=1.0, force_max_n=15.47)
JAW = AxisScale(0.040, 0.200, speed_min_m_s=0.05, speed_max_m_s=1.0, force_max_n=800.0)
SPACING = AxisScale(0.20, 1.00, speed_min_m_s=0.05, speed_max_m_s=2.0, force_max_n=400.0)
# (gripper, plant, object width m, grip force N)
Case = tuple[Gripper, KinematicJawPlant, float, float]


def _finray() -> Iterator[Case]:
    plant = KinematicJawPlant(0.119, 0.010, 0.120)
    with GripperEmulator([EmulatedAxis(9, plant, scale=FINRAY)]) as emu:
        axis = AxisConfig(scale=FINRAY, poll_period_s=0.005, open_speed_m_s=1.0)
        g = FinRayGripper(FinRayGripperConfig(line=emu.line_config(0.2, retries=1), axis=axis))
        try:
            yield g, plant, 0.045, 10.0
        finally:
            g.close()


def _rail_jaw() -> Iterator[Case]:
    plant = KinematicJawPlant(0.199, 0.040, 0.200)
    axes = [
        EmulatedAxis(1, KinematicJawPlant(0.99, 0.20, 1.00), scale=SPACING, calibration=None),
        EmulatedAxis(2, plant, scale=JAW, calibration=None),
        EmulatedAxis(3, KinematicJawPlant(0.199, 0.040, 0.200), scale=JAW, calibration=None),
    ]
    with GripperEmulator(axes) as emu:
        cfg = RailDualGripperConfig(
            line=emu.line_config(0.2, retries=1),
            spacing=AxisConfig(slave_id=1, scale=SPACING, poll_period_s=0.005, open_force_n=100.0),
            jaw_a=AxisConfig(slave_id=2, scale=JAW, poll_period_s=0.005, open_speed_m_s=1.0),
            jaw_b=AxisConfig(slave_id=3, scale=JAW, poll_period_s=0.005, open_speed_m_s=1.0),
        )
        rail = RailDualGripper(cfg)
        try:
            yield rail.jaw_a, plant, 0.100, 300.0
        finally:
            rail.close()


FACTORIES: dict[str, Callable[[], Iterator[Case]]] = {"finray": _finray, "rail_jaw": _rail_jaw}


@pytest.fixture(params=sorted(FACTORIES))
def case(request: pytest.FixtureRequest) -> Iterator[Case]:
    yield from FACTORIES[request.param]()


def test_is_a_gripper_with_the_protocol_signatures(case: Case) -> None:
    """It passes isinstance(Gripper) and its methods take the Protocol's parameters."""
    g, _, _, _ = case
    assert isinstance(g, Gripper)
    assert isinstance(g.name, str)
    assert g.name
    for method in ("connect", "close", "status", "open", "grip", "stop_now"):
        want = list(inspect.signature(getattr(Gripper, method)).parameters)[1:]
        have = list(inspect.signature(getattr(g, method)).parameters)
        assert have == want, method


def test_connect_open_grip_status_close(case: Case) -> None:
    """connect activates; open reaches its width; grip stops on the object; close is idempotent."""
    g, plant, obj_m, force_n = case
    g.connect(timeout_s=5.0)
    s = g.status()
    assert isinstance(s, GripperStatus)
    assert s.activated
    opened = g.open(width_m=plant.width_m() - 0.01, timeout_s=5.0)
    assert isinstance(opened, GripResult)
    assert not opened.object_detected
    plant.object_width_m = obj_m
    gripped = g.grip(width_m=0.0, force_n=force_n, speed_m_s=1.0, timeout_s=5.0)
    assert gripped.object_detected
    assert gripped.width_m == pytest.approx(obj_m, abs=0.001)
    assert gripped.force_n == pytest.approx(force_n, rel=0.01)
    assert g.status().object_detected
    g.stop_now()
    g.close()
    g.close()
