"""FinRayGripper against the Modbus RTU emulator over a real pseudo-terminal."""

from __future__ import annotations

import threading
import time
import tomllib
from collections.abc import Iterator

import pytest
import structlog.testing
from gripperrig import Rig, finray_rig

from common.errors import ConfigError, DeviceUnavailable, DriverError, DriverTimeout
from drivers.gripper import FinRayGripper, finray_config_from_mapping
from drivers.gripper.registers import ActionRequest
from drivers.gripper.units import AxisScale

FAST = AxisScale(0.010, 0.120, speed_min_m_s=0.02, speed_max_m_s=1.0, force_max_n=15.47)


@pytest.fixture
def rig() -> Iterator[Rig]:
    with finray_rig(FAST, line_timeout_s=0.2, connect=False) as r:
        yield r


def test_connect_activates_and_reports_open(rig: Rig) -> None:
    """connect() homes the gripper; status then reads activated, fully open, no object."""
    _, _, g = rig
    g.connect(timeout_s=5.0)
    s = g.status()
    assert s.activated
    assert not s.object_detected
    assert s.fault == ""
    assert s.width_m == pytest.approx(0.120, abs=FAST.width_per_count_m)


def test_grip_detects_object_at_its_width(rig: Rig) -> None:
    """Closing on a 40 mm object stops there with contact, the force held and current drawn."""
    _, plant, g = rig
    g.connect(timeout_s=5.0)
    plant.object_width_m = 0.040
    result = g.grip(width_m=0.010, force_n=10.0, speed_m_s=0.5, timeout_s=5.0)
    assert result.object_detected
    assert result.width_m == pytest.approx(0.040, abs=FAST.width_per_count_m)
    assert result.force_n == pytest.approx(10.0, abs=FAST.force_max_n / 255)
    s = g.status()
    assert s.object_detected
    assert s.current_a > 0.1
    assert s.width_m == pytest.approx(0.040, abs=FAST.width_per_count_m)


def test_open_and_grip_without_object_reach_the_width(rig: Rig) -> None:
    """With nothing between the jaws, open and grip end at the asked width without contact."""
    _, _, g = rig
    g.connect(timeout_s=5.0)
    opened = g.open(width_m=0.080, timeout_s=5.0)
    assert not opened.object_detected
    assert opened.force_n == 0.0
    assert opened.width_m == pytest.approx(0.080, abs=FAST.width_per_count_m)
    closed = g.grip(width_m=0.030, force_n=5.0, speed_m_s=1.0, timeout_s=5.0)
    assert not closed.object_detected
    assert closed.width_m == pytest.approx(0.030, abs=FAST.width_per_count_m)


def test_slip_clears_object_detection(rig: Rig) -> None:
    """When the object leaves the jaws the gripper closes on and reports no object."""
    _, plant, g = rig
    g.connect(timeout_s=5.0)
    plant.object_width_m = 0.050
    assert g.grip(0.020, 8.0, 1.0, 5.0).object_detected
    plant.object_width_m = None
    deadline = time.monotonic() + 5.0
    while g.status().object_detected and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not g.status().object_detected


def test_calls_before_connect_raise_device_unavailable(rig: Rig) -> None:
    """A driver that was never connected refuses calls instead of opening the port."""
    _, _, g = rig
    with pytest.raises(DeviceUnavailable, match="not open"):
        g.status()


def test_force_limits_and_extrapolation_warning(rig: Rig) -> None:
    """A force above force_max_n is refused; one off the fitted line is allowed and logged."""
    _, plant, g = rig
    g.connect(timeout_s=5.0)
    with pytest.raises(DriverError, match="force_max_n"):
        g.grip(0.02, 16.0, 0.5, 5.0)
    plant.object_width_m = 0.060
    with structlog.testing.capture_logs() as logs:
        assert g.grip(0.02, 1.0, 1.0, 5.0).object_detected
    warned = [e for e in logs if e["event"] == "finray_force_extrapolated"]
    assert warned
    assert warned[0]["force_n"] == 1.0
    assert g.actuation_displacement_m(10.0) == pytest.approx((10.0 - 0.11) / 2560.0)


def test_stop_now_from_another_thread_halts_a_grip(rig: Rig) -> None:
    """stop_now() during a slow close ends the grip early and the jaws stay put."""
    _, plant, g = rig
    g.connect(timeout_s=5.0)
    timer = threading.Timer(0.15, g.stop_now)
    timer.start()
    result = g.grip(width_m=0.010, force_n=5.0, speed_m_s=0.02, timeout_s=10.0)
    timer.join()
    assert not result.object_detected
    assert result.width_m > 0.05
    held = plant.width_m()
    time.sleep(0.1)
    assert plant.width_m() == pytest.approx(held, abs=1e-9)


def test_stop_now_when_idle_halts_through_a_thread(rig: Rig) -> None:
    """stop_now() with no call running still clears go-to and the jaws stop."""
    _, plant, g = rig
    g.connect(timeout_s=5.0)
    # A slow close left running (as by another tool on the line), no driver call waiting.
    g.axis.write(ActionRequest(True, True, FAST.position_byte(0.010), 0, 50))
    assert g.axis.read().go_to
    g.stop_now()
    deadline = time.monotonic() + 5.0
    while g.axis.read().go_to and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not g.axis.read().go_to
    held = plant.width_m()
    time.sleep(0.05)
    assert plant.width_m() == pytest.approx(held, abs=1e-9)
    assert held > 0.05


def test_grip_timeout_raises_and_halts(rig: Rig) -> None:
    """A grip that cannot finish in time raises DriverTimeout and leaves the jaws halted."""
    _, plant, g = rig
    g.connect(timeout_s=5.0)
    with pytest.raises(DriverTimeout) as info:
        g.grip(width_m=0.010, force_n=5.0, speed_m_s=0.02, timeout_s=0.1)
    assert info.value.timeout_s == 0.1
    held = plant.width_m()
    time.sleep(0.1)
    assert plant.width_m() == pytest.approx(held, abs=1e-9)
    assert held > 0.05


def test_device_fault_is_raised_with_its_name(rig: Rig) -> None:
    """A gFLT overcurrent reported mid-motion becomes a DriverError naming it."""
    emu, _, g = rig
    g.connect(timeout_s=5.0)
    emu.set_device_fault(9, 0x0E)
    with pytest.raises(DriverError, match="overcurrent"):
        g.grip(0.02, 5.0, 0.5, 5.0)
    assert g.status().fault == "overcurrent"


def test_config_from_toml_and_bad_keys() -> None:
    """The TOML table parses into the config; a wrong key or type names the key."""
    text = """
    [gripper]
    port = "/dev/ttyUSB0"
    slave_id = 7
    timeout_s = 0.3
    stroke_min_m = 0.012
    stroke_max_m = 0.110
    force_max_n = 12.0
    [gripper.registers]
    input_address = 0x0800
    read_function = 3
    """
    cfg = finray_config_from_mapping(tomllib.loads(text)["gripper"], "cell.toml")
    assert cfg.port == "/dev/ttyUSB0"
    assert cfg.slave_id == 7
    assert cfg.line.timeout_s == 0.3
    assert cfg.stroke_m == (0.012, 0.110)
    assert cfg.force_max_n == 12.0
    assert cfg.registers.input_address == 0x0800
    assert cfg.registers.output_address == 0x03E8
    with pytest.raises(ConfigError, match=r"gripper\.stroke_mm"):
        finray_config_from_mapping({"port": "/dev/x", "stroke_mm": 3}, "cell.toml")
    with pytest.raises(ConfigError, match=r"gripper\.timeout_s"):
        finray_config_from_mapping({"port": "/dev/x", "timeout_s": "fast"}, "cell.toml")
    with pytest.raises(ConfigError, match=r"gripper\.registers: read_function"):
        finray_config_from_mapping({"port": "/dev/x", "registers": {"read_function": 6}}, "c.toml")


def test_reconnect_keeps_a_held_object(rig: Rig) -> None:
    """A fresh driver connecting to an activated gripper does not re-home and drop the object."""
    _, plant, g = rig
    g.connect(timeout_s=5.0)
    plant.object_width_m = 0.035
    assert g.grip(0.010, 8.0, 1.0, 5.0).object_detected
    g.close()
    again = FinRayGripper(g.fin_ray_config)
    try:
        again.connect(timeout_s=5.0)
        s = again.status()
        assert s.object_detected
        assert s.width_m == pytest.approx(0.035, abs=FAST.width_per_count_m)
    finally:
        again.close()
