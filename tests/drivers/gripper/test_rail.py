"""RailDualGripper: three Modbus slaves (spacing, jaw A, jaw B) on one emulated line."""

from __future__ import annotations

import threading
import time
import tomllib
from collections.abc import Iterator

import pytest

from common.errors import ConfigError, DeviceUnavailable, DriverError
from drivers.gripper import RailDualGripper, RailDualGripperConfig, rail_config_from_mapping
from drivers.gripper.config import AxisConfig
from drivers.gripper.units import AxisScale
from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
from drivers.sim.plants import KinematicJawPlant

JAW = AxisScale(0.040, 0.200, speed_min_m_s=0.05, speed_max_m_s=1.0, force_max_n=800.0)
SPACING = AxisScale(0.20, 1.00, speed_min_m_s=0.02, speed_max_m_s=2.0, force_max_n=400.0)
Rig = tuple[GripperEmulator, dict[str, KinematicJawPlant], RailDualGripper]


@pytest.fixture
def rig() -> Iterator[Rig]:
    plants = {
        "spacing": KinematicJawPlant(0.99, 0.20, 1.00),
        "jaw_a": KinematicJawPlant(0.199, 0.040, 0.200),
        "jaw_b": KinematicJawPlant(0.199, 0.040, 0.200),
    }
    axes = [
        EmulatedAxis(1, plants["spacing"], scale=SPACING, calibration=None),
        EmulatedAxis(2, plants["jaw_a"], scale=JAW, calibration=None),
        EmulatedAxis(3, plants["jaw_b"], scale=JAW, calibration=None),
    ]
    emu = GripperEmulator(axes)
    emu.start()
    cfg = RailDualGripperConfig(
        line=emu.line_config(0.2, retries=1),
        spacing=AxisConfig(slave_id=1, scale=SPACING, poll_period_s=0.005, open_force_n=100.0),
        jaw_a=AxisConfig(slave_id=2, scale=JAW, poll_period_s=0.005, open_speed_m_s=1.0),
        jaw_b=AxisConfig(slave_id=3, scale=JAW, poll_period_s=0.005, open_speed_m_s=1.0),
        spacing_speed_m_s=2.0,
    )
    rail = RailDualGripper(cfg)
    try:
        yield emu, plants, rail
    finally:
        rail.close()
        emu.stop()


def test_connect_activates_all_axes(rig: Rig) -> None:
    """connect() homes spacing and both jaws; status reports them activated and open."""
    _, _, rail = rig
    rail.connect(timeout_s=5.0)
    s = rail.status()
    assert s.activated
    assert s.fault == ""
    assert s.spacing_m == pytest.approx(1.00, abs=SPACING.width_per_count_m)
    assert s.jaw_a.width_m == pytest.approx(0.200, abs=JAW.width_per_count_m)


def test_set_spacing_reaches_the_jaw_distance(rig: Rig) -> None:
    """set_spacing_m moves the jaws to L and reports the measured distance."""
    _, plants, rail = rig
    rail.connect(timeout_s=5.0)
    result = rail.set_spacing_m(0.600, timeout_s=5.0)
    assert result.reached
    assert not result.blocked
    assert result.spacing_m == pytest.approx(0.600, abs=SPACING.width_per_count_m)
    assert plants["spacing"].width_m() == pytest.approx(0.600, abs=SPACING.width_per_count_m)
    assert rail.spacing_m() == pytest.approx(result.spacing_m)


def test_blocked_spacing_is_reported_not_reached(rig: Rig) -> None:
    """Something between the jaws stops the spacing axis: blocked, not reached, at the obstacle."""
    _, plants, rail = rig
    rail.connect(timeout_s=5.0)
    plants["spacing"].object_width_m = 0.500
    result = rail.set_spacing_m(0.300, timeout_s=5.0)
    assert result.blocked
    assert not result.reached
    assert result.spacing_m == pytest.approx(0.500, abs=SPACING.width_per_count_m)
    with pytest.raises(DriverError, match="outside"):
        rail.set_spacing_m(1.5, timeout_s=1.0)


def test_jaws_are_independent_slaves(rig: Rig) -> None:
    """Jaw A closes on a log while jaw B closes on nothing; each reports its own state."""
    _, plants, rail = rig
    rail.connect(timeout_s=5.0)
    plants["jaw_a"].object_width_m = 0.110
    a = rail.jaw_a.grip(width_m=0.040, force_n=300.0, speed_m_s=1.0, timeout_s=5.0)
    b = rail.jaw_b.grip(width_m=0.080, force_n=300.0, speed_m_s=1.0, timeout_s=5.0)
    assert a.object_detected
    assert a.width_m == pytest.approx(0.110, abs=JAW.width_per_count_m)
    assert not b.object_detected
    assert b.width_m == pytest.approx(0.080, abs=JAW.width_per_count_m)
    s = rail.status()
    assert s.jaw_a.object_detected
    assert not s.jaw_b.object_detected


def test_stop_now_halts_a_spacing_move(rig: Rig) -> None:
    """stop_now() from another thread ends a slow spacing move early, marked stopped."""
    _, plants, rail = rig
    rail.connect(timeout_s=5.0)
    slow = RailDualGripper(
        RailDualGripperConfig(
            line=rail.config.line,
            spacing=rail.config.spacing,
            jaw_a=rail.config.jaw_a,
            jaw_b=rail.config.jaw_b,
            spacing_speed_m_s=0.02,
        )
    )
    rail.close()
    slow.connect(timeout_s=5.0)
    try:
        timer = threading.Timer(0.15, slow.stop_now)
        timer.start()
        result = slow.set_spacing_m(0.20, timeout_s=10.0)
        timer.join()
        assert result.stopped
        assert not result.reached
        held = plants["spacing"].width_m()
        time.sleep(0.05)
        assert plants["spacing"].width_m() == pytest.approx(held, abs=1e-9)
        assert held > 0.5
    finally:
        slow.close()


def test_unplug_and_replug_on_the_shared_line(rig: Rig) -> None:
    """A pulled line makes every axis unavailable; after replug all three answer again."""
    emu, _, rail = rig
    rail.connect(timeout_s=5.0)
    emu.unplug()
    with pytest.raises(DeviceUnavailable):
        rail.status()
    with pytest.raises(DeviceUnavailable):
        rail.jaw_b.status()
    emu.replug()
    deadline = time.monotonic() + 10.0
    while True:
        try:
            assert rail.status().activated
            break
        except DeviceUnavailable:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)
    assert rail.set_spacing_m(0.8, timeout_s=5.0).reached


def test_rail_config_from_toml() -> None:
    """The rail table with per-axis sub-tables parses; duplicate slave ids are refused."""
    text = """
    [rail_gripper]
    port = "/dev/ttyUSB1"
    spacing_force_n = 150.0
    [rail_gripper.spacing]
    slave_id = 4
    stroke_min_m = 0.3
    stroke_max_m = 1.2
    force_max_n = 400.0
    [rail_gripper.jaw_a]
    slave_id = 5
    [rail_gripper.jaw_b]
    slave_id = 6
    """
    cfg = rail_config_from_mapping(tomllib.loads(text)["rail_gripper"], "log.toml")
    assert (cfg.spacing.slave_id, cfg.jaw_a.slave_id, cfg.jaw_b.slave_id) == (4, 5, 6)
    assert cfg.spacing.scale.width_max_m == 1.2
    assert cfg.spacing_force_n == 150.0
    assert cfg.line.port == "/dev/ttyUSB1"
    dup = {"port": "/dev/x", "jaw_a": {"slave_id": 3}}
    with pytest.raises(ConfigError, match="three different slave ids"):
        rail_config_from_mapping(dup, "log.toml")
    with pytest.raises(ConfigError, match=r"rail_gripper\.jaw_b\.stroke"):
        rail_config_from_mapping({"port": "/dev/x", "jaw_b": {"stroke": 1}}, "log.toml")
