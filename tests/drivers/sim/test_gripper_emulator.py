"""The Modbus gripper emulator on its own: raw frames over the pty, firmware behaviour, plugs."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator, Sequence
from typing import Any

import minimalmodbus
import pytest
import serial

from drivers.gripper.framing import (
    READ_INPUT_REGISTERS,
    WRITE_MULTIPLE_REGISTERS,
    Request,
    decode_response,
    encode_request,
    with_crc,
)
from drivers.gripper.registers import (
    ROBOTIQ_REGISTER_MAP,
    ActionRequest,
    ActivationStatus,
    ObjectStatus,
    decode_status,
    encode_action,
)
from drivers.gripper.units import PAPER_001_FINRAY, AxisScale
from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
from drivers.sim.plants import KinematicJawPlant

FAST = AxisScale(0.010, 0.120, speed_min_m_s=0.05, speed_max_m_s=1.0, force_max_n=15.47)
M = ROBOTIQ_REGISTER_MAP


class RecordingPlant(KinematicJawPlant):
    """A kinematic plant that remembers every command it was given."""

    def __init__(self, *args: float) -> None:
        super().__init__(*args)
        self.commands: list[tuple[float, float, float]] = []

    def command(self, width_m: float, force_n: float, speed_m_s: float) -> None:
        self.commands.append((width_m, force_n, speed_m_s))
        super().command(width_m, force_n, speed_m_s)


Rig = tuple[GripperEmulator, RecordingPlant, serial.Serial]


@pytest.fixture
def rig() -> Iterator[Rig]:
    plant = RecordingPlant(0.119, 0.010, 0.120)
    emu = GripperEmulator([EmulatedAxis(9, plant, scale=FAST)])
    emu.start()
    port = serial.Serial(emu.port, 115200, timeout=0.2)
    try:
        yield emu, plant, port
    finally:
        port.close()
        emu.stop()


@contextlib.contextmanager
def _activated(plant: RecordingPlant, **axis: Any) -> Iterator[serial.Serial]:
    """An emulator over ``plant`` (slave 9), a port to it, the axis activated."""
    emu = GripperEmulator([EmulatedAxis(9, plant, scale=FAST, **axis)])
    emu.start()
    port = serial.Serial(emu.port, 115200, timeout=0.2)
    try:
        _command(port, ActionRequest(activate=True, go_to=False))
        _wait(port, ActivationStatus.ACTIVATED)
        yield port
    finally:
        port.close()
        emu.stop()


def _raw(port: serial.Serial, frame: bytes, expect: int) -> bytes:
    port.reset_input_buffer()
    port.write(frame)
    return bytes(port.read(expect))


def _status(port: serial.Serial) -> tuple[int, ...]:
    req = Request(9, READ_INPUT_REGISTERS, M.input_address, M.input_count)
    return decode_response(_raw(port, encode_request(req), 11), req).values


def _command(port: serial.Serial, action: ActionRequest) -> None:
    values = encode_action(action, M)
    req = Request(9, WRITE_MULTIPLE_REGISTERS, M.output_address, len(values), values)
    decode_response(_raw(port, encode_request(req), 8), req)


def _wait(port: serial.Serial, done: Sequence[ObjectStatus] | ActivationStatus) -> None:
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        s = decode_status(_status(port), M)
        if s.activation is done or (
            not isinstance(done, ActivationStatus) and s.object_status in done
        ):
            return
        time.sleep(0.005)
    raise AssertionError(f"emulator never reached {done}")


def test_port_is_a_stable_symlink_to_the_pty(rig: Rig) -> None:
    """``port`` is a symlink in a temp dir resolving to the emulator's pty slave."""
    emu, _, _ = rig
    assert os.path.islink(emu.port)
    assert os.path.realpath(emu.port) == emu.tty_path
    assert emu.tty_path is not None
    assert emu.tty_path.startswith("/dev/pts/")


def test_activation_then_squeeze_past_contact_by_two_deltas(rig: Rig) -> None:
    """After contact the firmware closes 2·δ(F) further, δ from the paper 001 calibration."""
    _, plant, port = rig
    assert decode_status(_status(port), M).activation is ActivationStatus.RESET
    _command(port, ActionRequest(activate=True, go_to=False))
    _wait(port, ActivationStatus.ACTIVATED)
    plant.object_width_m = 0.050
    force_byte = FAST.force_byte(10.0)
    _command(port, ActionRequest(True, True, FAST.position_byte(0.010), 255, force_byte))
    _wait(port, (ObjectStatus.CONTACT_CLOSING,))
    squeeze_m = PAPER_001_FINRAY.closing_past_contact_m(FAST.force_n(force_byte))
    last_width_m, last_force_n, _ = plant.commands[-1]
    assert last_width_m == pytest.approx(0.050 - squeeze_m, abs=1e-6)
    assert squeeze_m == pytest.approx(2 * (10.0 - 0.11) / 2560.0, rel=0.01)
    assert last_force_n == pytest.approx(FAST.force_n(force_byte))
    s = decode_status(_status(port), M)
    assert s.position == FAST.position_byte(0.050)
    assert s.position_echo == FAST.position_byte(0.010)


def test_action_without_activation_sets_fault_07(rig: Rig) -> None:
    """rGTO with rACT clear is refused with gFLT 0x07 and moves nothing."""
    _, plant, port = rig
    _command(port, ActionRequest(activate=False, go_to=True, position=200))
    assert decode_status(_status(port), M).fault == 0x07
    assert plant.commands == []
    _command(port, ActionRequest(activate=False, go_to=False))
    assert decode_status(_status(port), M).fault == 0


def test_action_while_homing_sets_fault_05() -> None:
    """rGTO during activation is delayed with gFLT 0x05; the plant keeps homing."""
    slow = AxisScale(0.010, 0.120, speed_min_m_s=0.001, speed_max_m_s=0.01, force_max_n=15.47)
    plant = RecordingPlant(0.010, 0.010, 0.120)  # 11 s of homing ahead
    with (
        GripperEmulator([EmulatedAxis(9, plant, scale=slow)]) as emu,
        serial.Serial(emu.port, 115200, timeout=0.2) as port,
    ):
        _command(port, ActionRequest(True, False))
        _command(port, ActionRequest(True, True, 200, 255, 10))
        s = decode_status(_status(port), M)
        assert s.activation is ActivationStatus.ACTIVATING
        assert s.fault == 0x05
        assert [c[0] for c in plant.commands] == [0.120]


def test_unknown_function_with_good_crc_gets_exception_01(rig: Rig) -> None:
    """A well-formed frame of an unsupported function is answered with illegal function."""
    _, _, port = rig
    answer = _raw(port, with_crc(bytes((9, 0x2B, 0x0E, 0x01, 0x00))), 5)
    assert answer == with_crc(bytes((9, 0xAB, 0x01)))


def test_bad_crc_and_foreign_slave_get_no_answer(rig: Rig) -> None:
    """Requests with a broken CRC or for another slave id are not answered."""
    emu, _, port = rig
    good = encode_request(Request(9, READ_INPUT_REGISTERS, M.input_address, 3))
    assert _raw(port, good[:-1] + bytes((good[-1] ^ 0xFF,)), 11) == b""
    other = encode_request(Request(5, READ_INPUT_REGISTERS, M.input_address, 3))
    assert _raw(port, other, 11) == b""
    assert emu.frames_dropped >= 1
    assert len(_raw(port, good, 11)) == 11


def test_write_to_the_input_block_is_exception_02(rig: Rig) -> None:
    """Status registers are read-only: writing them is an illegal data address."""
    _, _, port = rig
    req = Request(9, WRITE_MULTIPLE_REGISTERS, M.input_address, 1, (0xFFFF,))
    resp = decode_response(_raw(port, encode_request(req), 5), req)
    assert resp.exception_code == 0x02


def test_unplug_removes_the_path_and_replug_repoints_it(rig: Rig) -> None:
    """Unplug deletes the symlink and the pty; replug makes a new pty behind the same path."""
    emu, _, port = rig
    old = emu.tty_path
    assert old is not None
    emu.unplug()
    assert not os.path.lexists(emu.port)
    assert not os.path.exists(old)
    with pytest.raises(serial.SerialException):
        port.write(b"\x00")
    emu.replug()
    assert os.path.realpath(emu.port) == emu.tty_path
    with serial.Serial(emu.port, 115200, timeout=0.2) as again:
        assert len(_status(again)) == 3


def test_an_independent_master_interoperates(rig: Rig) -> None:
    """minimalmodbus, a separate RTU implementation, activates and reads the emulator."""
    emu, _, port = rig
    port.close()
    inst = minimalmodbus.Instrument(emu.port, 9, mode=minimalmodbus.MODE_RTU)
    inst.serial.baudrate = 115200
    inst.serial.timeout = 0.5
    try:
        inst.write_registers(M.output_address, list(encode_action(ActionRequest(True, False), M)))
        deadline = time.monotonic() + 5.0
        status = decode_status(inst.read_registers(M.input_address, 3, functioncode=4), M)
        while not status.ready and time.monotonic() < deadline:
            time.sleep(0.01)
            status = decode_status(inst.read_registers(M.input_address, 3, functioncode=4), M)
        assert status.ready
        assert inst.read_registers(M.output_address, 3, functioncode=3) == [0x0100, 0, 0]
        with pytest.raises(minimalmodbus.IllegalRequestError):
            inst.read_registers(0x0100, 2, functioncode=4)
    finally:
        inst.serial.close()


class BlockedPlant(RecordingPlant):
    """Jaws that stop at ``blocked_at_m`` without any contact signal (a finger on a stone,
    the other in the air): only the drive notices that nothing moves."""

    blocked_at_m: float | None = None

    def advance(self, dt_s: float) -> None:
        super().advance(dt_s)
        if self.blocked_at_m is not None:
            with self._lock:
                self._width_m = max(self._width_m, self.blocked_at_m)

    def contact(self) -> bool:
        return False


def test_a_stalled_closing_axis_reports_contact_at_its_width() -> None:
    """A close that stops short without a contact signal is a stall: gOBJ says contact
    while closing at the stalled width (not MOVING until the master times out)."""
    plant = BlockedPlant(0.119, 0.010, 0.120)
    with _activated(plant, stall_s=0.2) as port:
        plant.blocked_at_m = 0.060
        _command(port, ActionRequest(True, True, FAST.position_byte(0.010), 255, 128))
        s = decode_status(_status(port), M)
        assert s.object_status is ObjectStatus.MOVING
        _wait(port, (ObjectStatus.CONTACT_CLOSING,))
        s = decode_status(_status(port), M)
        assert s.position == FAST.position_byte(0.060)
        # A new command (open) clears the stall and moves.
        plant.blocked_at_m = None
        _command(port, ActionRequest(True, True, FAST.position_byte(0.110), 255, 128))
        _wait(port, (ObjectStatus.AT_POSITION,))
        assert decode_status(_status(port), M).position == FAST.position_byte(0.110)


class LetGoPlant(RecordingPlant):
    """The simulated world's jaws: a held object counts as contact until the jaws have
    opened ``let_go_m`` past where they held it (the world ends its hold a step later)."""

    held_at_m: float | None = None
    let_go_m = 0.004

    def contact(self) -> bool:
        if self.held_at_m is None:
            return False
        return self.width_m() < self.held_at_m + self.let_go_m


class PushedPlant(BlockedPlant):
    """Jaws opening against something outside them: they stop at ``blocked_at_m`` wide."""

    def advance(self, dt_s: float) -> None:
        KinematicJawPlant.advance(self, dt_s)
        if self.blocked_at_m is not None:
            with self._lock:
                self._width_m = min(self._width_m, self.blocked_at_m)


def test_opening_off_a_held_object_is_moving_then_at_position() -> None:
    """Jaws that open off what they held still touch it for the first steps: gOBJ says
    moving (0), then at position (3), never a stop on contact while opening (1), which
    a master would read as "still holding it" the moment it asked to let go."""
    plant = LetGoPlant(0.119, 0.010, 0.120)
    with _activated(plant) as port:
        plant.object_width_m = 0.040
        _command(port, ActionRequest(True, True, FAST.position_byte(0.010), 255, 128))
        _wait(port, (ObjectStatus.CONTACT_CLOSING,))
        plant.held_at_m, plant.object_width_m = plant.width_m(), None
        _command(port, ActionRequest(True, True, FAST.position_byte(0.100), 10, 128))
        seen = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            seen.append(decode_status(_status(port), M).object_status)
            if seen[-1] is ObjectStatus.AT_POSITION:
                break
        assert seen[-1] is ObjectStatus.AT_POSITION
        assert ObjectStatus.CONTACT_OPENING not in seen
        assert ObjectStatus.MOVING in seen


def test_an_opening_that_stalls_reports_contact_while_opening() -> None:
    """Jaws that stop opening short of the request (pushing on something outside them)
    report contact while opening (1) at the width they stopped at."""
    plant = PushedPlant(0.040, 0.010, 0.120)
    with _activated(plant, stall_s=0.2) as port:
        _command(port, ActionRequest(True, True, FAST.position_byte(0.040), 255, 128))
        _wait(port, (ObjectStatus.AT_POSITION,))
        plant.blocked_at_m = 0.070
        _command(port, ActionRequest(True, True, FAST.position_byte(0.110), 255, 128))
        _wait(port, (ObjectStatus.CONTACT_OPENING,))
        assert decode_status(_status(port), M).position == FAST.position_byte(0.070)


class HoldingPlant(RecordingPlant):
    """Jaws closed on an object at 0.040 m (a grip that outlived the master's restart)."""

    def contact(self) -> bool:
        return True


@pytest.mark.parametrize("powered", [True, False])
def test_a_powered_drive_starts_activated_and_holding(powered: bool) -> None:
    """A slave that kept power over its master's restart starts activated, in contact
    while closing, and commands nothing (it does not home open and drop the object); a
    slave that lost power starts reset, as after a power-up."""
    plant = HoldingPlant(0.040, 0.010, 0.120)
    axis = EmulatedAxis(9, plant, scale=FAST, powered_holding=powered, holding_force_n=12.0)
    emu = GripperEmulator([axis])
    emu.start()
    port = serial.Serial(emu.port, 115200, timeout=0.2)
    try:
        s = decode_status(_status(port), M)
        if powered:
            assert s.activation is ActivationStatus.ACTIVATED
            assert s.object_status is ObjectStatus.CONTACT_CLOSING
            # The master's activation request of an activated slave changes nothing.
            _command(port, ActionRequest(activate=True, go_to=False))
            assert decode_status(_status(port), M).activation is ActivationStatus.ACTIVATED
            assert all(c[0] < 0.05 for c in plant.commands)  # never opened
        else:
            assert s.activation is ActivationStatus.RESET
        assert s.position == FAST.position_byte(0.040)
    finally:
        port.close()
        emu.stop()


def test_a_powered_drive_holding_nothing_starts_activated_where_it_stands() -> None:
    """A slave that kept power over its master's restart with nothing in its jaws (the
    rail's spacing axis) starts activated at position where the plant stands, commands
    nothing on the master's activation (no homing), and then moves on request."""
    plant = RecordingPlant(0.070, 0.010, 0.120)
    emu = GripperEmulator([EmulatedAxis(9, plant, scale=FAST, powered=True)])
    emu.start()
    port = serial.Serial(emu.port, 115200, timeout=0.2)
    try:
        s = decode_status(_status(port), M)
        assert s.activation is ActivationStatus.ACTIVATED
        assert s.object_status is ObjectStatus.AT_POSITION
        assert s.position == FAST.position_byte(0.070)
        _command(port, ActionRequest(activate=True, go_to=False))
        assert decode_status(_status(port), M).activation is ActivationStatus.ACTIVATED
        assert plant.commands == []  # it did not home open
        _command(port, ActionRequest(True, True, FAST.position_byte(0.100), 255, 128))
        _wait(port, (ObjectStatus.AT_POSITION,))
        assert decode_status(_status(port), M).position == FAST.position_byte(0.100)
    finally:
        port.close()
        emu.stop()
