"""Link faults between the Modbus driver and the emulator become the right DriverErrors."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import pytest
import structlog.testing
from gripperrig import Rig, finray_rig

from common.errors import DeviceUnavailable, DriverError, DriverProtocolError, DriverTimeout
from drivers.gripper import FinRayGripper, ModbusExceptionResponse
from drivers.gripper.framing import READ_INPUT_REGISTERS
from drivers.gripper.units import AxisScale
from drivers.sim.gripper_emulator import LinkFault

FAST = AxisScale(0.010, 0.120, speed_min_m_s=0.05, speed_max_m_s=1.0, force_max_n=15.47)


@pytest.fixture
def rig() -> Iterator[Rig]:
    with finray_rig(FAST, line_timeout_s=0.1, connect=True) as r:
        yield r


def _works(g: FinRayGripper) -> bool:
    return g.status().activated and not g.open(0.1, 5.0).object_detected


def test_no_response_is_a_timeout_and_recovers(rig: Rig) -> None:
    """A slave that stops answering gives DriverTimeout; once it answers, calls work again."""
    emu, _, g = rig
    emu.set_link_fault(LinkFault.SILENT)
    with pytest.raises(DriverTimeout) as info:
        g.status()
    assert info.value.timeout_s == 0.1
    emu.set_link_fault(LinkFault.NONE)
    assert _works(g)


def test_bad_crc_is_a_protocol_error_with_the_frame(rig: Rig) -> None:
    """An answer with a corrupted CRC raises DriverProtocolError carrying the 11 bytes."""
    emu, _, g = rig
    emu.set_link_fault(LinkFault.CORRUPT_CRC)
    with pytest.raises(DriverProtocolError, match="CRC") as info:
        g.status()
    assert len(info.value.data) == 11
    assert info.value.data[:2] == bytes((9, READ_INPUT_REGISTERS))
    emu.set_link_fault(LinkFault.NONE)
    assert _works(g)


@pytest.mark.parametrize("code", [0x04, 0x06])
def test_exception_response_carries_its_code(rig: Rig, code: int) -> None:
    """An exception answer raises ModbusExceptionResponse, a DriverProtocolError, with the code."""
    emu, _, g = rig
    emu.set_link_fault(LinkFault.EXCEPTION, exception_code=code)
    with pytest.raises(DriverProtocolError) as info:
        g.grip(0.02, 5.0, 0.5, 1.0)
    assert isinstance(info.value, ModbusExceptionResponse)
    assert info.value.exception_code == code
    assert f"0x{code:02X}" in str(info.value)
    emu.set_link_fault(LinkFault.NONE)
    assert _works(g)


def test_illegal_address_is_exception_02(rig: Rig) -> None:
    """Reading outside the register map is answered with illegal data address."""
    _, _, g = rig
    with pytest.raises(ModbusExceptionResponse) as info:
        g.client.read_registers(9, 0x0100, 2, READ_INPUT_REGISTERS)
    assert info.value.exception_code == 0x02
    assert "illegal_data_address" in str(info.value)


def test_unplug_is_device_unavailable_and_replug_recovers(rig: Rig) -> None:
    """Pulling the port gives DeviceUnavailable; after replug the driver reopens and works."""
    emu, plant, g = rig
    old_tty = emu.tty_path
    assert old_tty is not None
    emu.unplug()
    assert not os.path.exists(emu.port)
    assert not os.path.exists(old_tty)
    with structlog.testing.capture_logs() as logs:
        with pytest.raises(DeviceUnavailable):
            g.status()
        with pytest.raises(DeviceUnavailable):
            g.grip(0.02, 5.0, 0.5, 1.0)
        with pytest.raises(DeviceUnavailable):
            g.status()
    events = {e["event"] for e in logs}
    assert "modbus_port_lost" in events
    assert "modbus_reopen_failed" in events
    emu.replug()
    assert os.path.realpath(emu.port) == emu.tty_path
    deadline = time.monotonic() + 10.0
    while True:
        try:
            status = g.status()
            break
        except DeviceUnavailable:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)
    assert status.activated  # the device kept its state: only the cable was pulled
    plant.object_width_m = 0.030
    assert g.grip(0.010, 5.0, 1.0, 5.0).object_detected


def test_reopen_backs_off_after_failed_attempts(rig: Rig) -> None:
    """While the port stays gone, a call inside the back-off window fails without trying."""
    emu, _, g = rig
    emu.unplug()
    with pytest.raises(DeviceUnavailable):
        g.status()  # loses the port
    with pytest.raises(DeviceUnavailable, match="cannot reopen"):
        g.status()  # tries and fails: back-off starts
    with pytest.raises(DeviceUnavailable, match="next reopen attempt"):
        g.status()
    emu.replug()


def test_every_fault_in_a_row_leaves_the_process_and_driver_alive(rig: Rig) -> None:
    """Cycling through all link faults raises only DriverErrors and ends with a working grip."""
    emu, plant, g = rig
    for fault in (LinkFault.SILENT, LinkFault.CORRUPT_CRC, LinkFault.EXCEPTION):
        emu.set_link_fault(fault)
        for call in (g.status, lambda: g.open(0.1, 0.5), lambda: g.grip(0.02, 5.0, 0.5, 0.5)):
            with pytest.raises(DriverError):
                call()
    emu.set_link_fault(LinkFault.NONE)
    plant.object_width_m = 0.070
    assert g.grip(0.010, 5.0, 1.0, 5.0).object_detected
