"""Modbus RTU gripper emulator: slaves on a pseudo-terminal, driving ``JawPlant``s.

The emulator opens a pty pair (``os.openpty``) and keeps a stable symlink to its slave
tty in a temporary directory (``port``); the real driver opens that path as its serial
port. Each ``EmulatedAxis`` is one slave id with the register map, byte scales and
Fin Ray calibration of ``drivers.gripper`` — the same code the driver uses — and the
"firmware" of a Robotiq-style stepper gripper:

- ``rACT`` 0→1 homes the axis: it opens fully, then reports ``gSTA = 3``;
- ``rGTO`` with a new request drives the plant to the requested width (quantised to
  motor microsteps) at the requested speed; ``gOBJ`` = 0 while moving, 3 at the
  position, 2 when the plant reports contact closing, 2/1 when the jaws stall closing/
  opening (no progress for ``stall_s``). Jaws opening off what they held still touch it
  for the first steps: that is moving, not a stop on contact while opening;
- on contact while closing, a Fin Ray axis closes ``2δ(F)`` further (both sides), with
  ``δ`` from the fingertip calibration of paper 001 and ``F`` the force byte's newtons;
- if the contact goes away (a slip), it closes on toward the request;
- ``rGTO`` 0 holds the plant where it is; ``rGTO`` with ``rACT`` clear sets gFLT 0x07,
  ``rGTO`` while homing sets 0x05 (the request is not taken).
- a slave whose drive kept power over its master's restart (``powered``,
  ``powered_holding``: a simulation resumed from its state file) starts activated where
  the plant stands, in contact and squeezing where it holds an object.

Faults for tests: ``set_link_fault`` (stop answering, corrupt every CRC, answer every
request with an exception code), ``set_device_fault`` (a gFLT code), ``unplug`` (close
the pty and remove the symlink: the path vanishes) and ``replug`` (a new pty, the symlink
re-pointed at it). Requests with a bad CRC are dropped without an answer, as the Modbus
spec asks of a slave; a frame of an unknown function with a good CRC gets exception 01.
All fd work happens in the emulator's own thread.
"""

from __future__ import annotations

import enum
import os
import queue
import selectors
import shutil
import tempfile
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import structlog

from common.errors import DriverProtocolError
from drivers.gripper.config import SerialLineConfig
from drivers.gripper.framing import (
    MAX_FRAME_BYTES,
    MAX_READ_COUNT,
    READ_FUNCTIONS,
    WRITE_MULTIPLE_REGISTERS,
    WRITE_SINGLE_REGISTER,
    ExceptionCode,
    Request,
    Response,
    crc_ok,
    decode_request,
    encode_response,
    request_frame_length,
)
from drivers.gripper.registers import (
    ROBOTIQ_REGISTER_MAP,
    ActivationStatus,
    GripperRegisters,
    ObjectStatus,
    RegisterMap,
    decode_action,
    encode_action,
    encode_status,
)
from drivers.gripper.units import (
    FINRAY_SCALE,
    PAPER_001_FINRAY,
    AxisScale,
    FinRayCalibration,
    StepperDrive,
)
from drivers.sim.plants import JawPlant

_log = structlog.get_logger()
_FAULT_NOT_ACTIVATED = 0x07
_FAULT_ACTIVATING = 0x05


class LinkFault(enum.Enum):
    """Serial-link misbehaviour the emulator can put on."""

    NONE = "none"
    SILENT = "silent"  # read requests, never answer
    CORRUPT_CRC = "corrupt_crc"  # answer with the CRC's bits flipped
    EXCEPTION = "exception"  # answer every request with an exception code


@dataclass(frozen=True)
class EmulatedAxis:
    """One emulated slave: its id, the plant it drives, its scales and calibration.

    ``calibration`` None: rigid jaws that stop at contact (no squeeze past it).
    """

    slave_id: int
    plant: JawPlant
    scale: AxisScale = FINRAY_SCALE
    registers: RegisterMap = ROBOTIQ_REGISTER_MAP
    calibration: FinRayCalibration | None = PAPER_001_FINRAY
    drive: StepperDrive = field(default_factory=StepperDrive)
    position_tolerance_m: float = 1e-4
    # An axis that gains less than ``stall_progress_m`` in ``stall_s`` has stalled (the
    # drive's current limit): it reports contact, whatever the fingers rest on, as the
    # real controller does; it does not wait for both pads to touch one object. Opening,
    # only a stall is a stop on contact.
    stall_s: float = 0.4
    stall_progress_m: float = 2e-4
    # The drive kept power and its grip while its master restarted (a simulation resumed
    # from its state file): where the plant holds an object at start-up, the slave starts
    # activated and in contact, squeezing with ``holding_force_n``, as a real one would be.
    powered_holding: bool = False
    holding_force_n: float = 0.0
    # The drive kept power while its master restarted, holding nothing (or ``powered_
    # holding`` finds no contact): the slave starts activated and at position where the
    # plant stands (the rail's spacing axis keeps its L), and commands nothing, so the
    # master's reconnect does not home it.
    powered: bool = False


class _Firmware:
    """Register state and motion logic of one slave (emulator thread only)."""

    def __init__(self, axis: EmulatedAxis) -> None:
        self.axis = axis
        m = axis.registers
        self.outputs = list(encode_action(decode_action([0] * m.output_count, m), m))
        self.activated = False
        self.activating = False
        self.go_to = False
        self.fault = 0
        self.device_fault = 0
        self.position_echo = 0
        self.target_m = axis.plant.width_m()
        self.force_n = 0.0
        self.speed_m_s = axis.scale.speed_max_m_s
        self.closing = False
        self.squeezed = False
        self.object_status = ObjectStatus.MOVING
        self._command: tuple[int, int, int] | None = None
        self._stall_width_m = self.target_m
        self._stall_since_s: float | None = None  # plant clock at the last progress
        self.stalled = False
        if axis.powered_holding and axis.plant.contact():
            self.activated = self.go_to = self.closing = self.squeezed = True
            self.force_n = axis.holding_force_n
            self.object_status = ObjectStatus.CONTACT_CLOSING
        elif axis.powered:
            self.activated = True
            self.object_status = ObjectStatus.AT_POSITION

    # register access -------------------------------------------------------------

    def read(self, address: int, count: int) -> tuple[int, ...] | ExceptionCode:
        m = self.axis.registers
        if not 1 <= count <= MAX_READ_COUNT:
            return ExceptionCode.ILLEGAL_DATA_VALUE
        for start, block in ((m.output_address, self.outputs), (m.input_address, self.inputs())):
            if start <= address and address + count <= start + len(block):
                return tuple(block[address - start : address - start + count])
        return ExceptionCode.ILLEGAL_DATA_ADDRESS

    def write(self, address: int, values: Sequence[int]) -> ExceptionCode | None:
        m = self.axis.registers
        if not values:
            return ExceptionCode.ILLEGAL_DATA_VALUE
        offset = address - m.output_address
        if offset < 0 or offset + len(values) > m.output_count:
            return ExceptionCode.ILLEGAL_DATA_ADDRESS
        self.outputs[offset : offset + len(values)] = values
        self._apply_outputs()
        return None

    def inputs(self) -> list[int]:
        a = self.axis
        plant = a.plant
        activation = (
            ActivationStatus.ACTIVATED
            if self.activated
            else ActivationStatus.ACTIVATING
            if self.activating
            else ActivationStatus.RESET
        )
        state = GripperRegisters(
            activated=self.activated or self.activating,
            go_to=self.go_to,
            activation=activation,
            object_status=self.object_status,
            fault=self.device_fault or self.fault,
            position_echo=self.position_echo,
            position=a.scale.position_byte(plant.width_m()),
            current=a.scale.current_byte(plant.current_a()),
        )
        return list(encode_status(state, a.registers))

    # motion ----------------------------------------------------------------------

    def _apply_outputs(self) -> None:
        a = self.axis
        req = decode_action(self.outputs, a.registers)
        plant = a.plant
        if not req.activate:
            if self.activated or self.activating or self.go_to:
                plant.command(plant.width_m(), 0.0, a.scale.speed_max_m_s)
            self.activated = self.activating = self.go_to = False
            self.fault = _FAULT_NOT_ACTIVATED if req.go_to else 0
            self._command = None
            self.object_status = ObjectStatus.MOVING
            return
        if not self.activated and not self.activating:
            self.activating = True
            plant.command(a.scale.width_max_m, a.scale.force_max_n, a.scale.speed_max_m_s)
        if not req.go_to:
            if self.go_to:
                plant.command(plant.width_m(), self.force_n, self.speed_m_s)
            self.go_to = False
            self._command = None
            return
        if not self.activated:
            self.fault = _FAULT_ACTIVATING if self.activating else _FAULT_NOT_ACTIVATED
            return
        self.fault = 0
        command = (req.position, req.speed, req.force)
        if self.go_to and command == self._command:
            return
        steps = a.drive.steps(a.scale.width_m(req.position), a.scale.width_min_m)
        self.target_m = a.drive.width_m(steps, a.scale.width_min_m)
        self.speed_m_s = a.scale.speed_m_s(req.speed)
        self.force_n = a.scale.force_n(req.force)
        self.closing = self.target_m < plant.width_m()
        self.squeezed = False
        self.go_to = True
        self.position_echo = req.position
        self._command = command
        self.object_status = ObjectStatus.MOVING
        self._stall_width_m = plant.width_m()
        self._stall_since_s = None
        self.stalled = False
        plant.command(self.target_m, self.force_n, self.speed_m_s)

    def _watch_stall(self, width: float) -> None:
        """Closing or opening without progress for ``stall_s`` of the plant's clock (the
        simulation's, so a physics thread held up by a render does not read as a stall):
        stalled, until the next command."""
        a = self.axis
        if not self.go_to or self.squeezed or self.stalled:
            return
        if abs(width - self.target_m) <= a.position_tolerance_m:
            return
        now = a.plant.clock_s()
        progress = self._stall_width_m - width if self.closing else width - self._stall_width_m
        if self._stall_since_s is None or progress > a.stall_progress_m:
            self._stall_width_m, self._stall_since_s = width, now
            return
        self.stalled = now - self._stall_since_s >= a.stall_s

    def update(self) -> None:
        """Refresh activation and gOBJ from the plant (after it advanced)."""
        a = self.axis
        plant = a.plant
        width = plant.width_m()
        if self.activating and width >= a.scale.width_max_m - a.position_tolerance_m:
            self.activating = False
            self.activated = True
            self.object_status = ObjectStatus.AT_POSITION
            _log.debug("emulator_axis_homed", slave_id=a.slave_id, width_m=width)
        if not (self.activated and self.go_to):
            return
        self._watch_stall(width)
        if plant.contact() and self.closing:
            if not self.squeezed and a.calibration is not None:
                squeeze_m = a.calibration.closing_past_contact_m(self.force_n)
                plant.command(width - squeeze_m, self.force_n, self.speed_m_s)
            self.squeezed = True
            self.object_status = ObjectStatus.CONTACT_CLOSING
        elif self.squeezed:  # the object went away: close on toward the request
            self.squeezed = False
            plant.command(self.target_m, self.force_n, self.speed_m_s)
            self.object_status = ObjectStatus.MOVING
        elif abs(width - self.target_m) <= a.position_tolerance_m:
            self.object_status = ObjectStatus.AT_POSITION
        elif self.stalled:
            self.object_status = (
                ObjectStatus.CONTACT_CLOSING if self.closing else ObjectStatus.CONTACT_OPENING
            )
        else:
            self.object_status = ObjectStatus.MOVING


class GripperEmulator:
    """Modbus RTU slaves on a pty; ``port`` is the stable path for the driver's config."""

    def __init__(
        self,
        axes: Sequence[EmulatedAxis],
        link_dir: str | Path | None = None,
        tick_s: float = 0.002,
        frame_gap_s: float = 0.005,
    ) -> None:
        ids = [a.slave_id for a in axes]
        if not axes or len(set(ids)) != len(ids) or not all(1 <= i <= 247 for i in ids):
            raise ValueError("axes need distinct slave ids within 1..247")
        self._firmware = {a.slave_id: _Firmware(a) for a in axes}
        self._own_dir = link_dir is None
        self._dir = (
            Path(tempfile.mkdtemp(prefix="gripper-emu-")) if link_dir is None else Path(link_dir)
        )
        self.port = str(self._dir / "ttyGRIPPER")
        self._tick_s = tick_s
        self._gap_s = frame_gap_s
        self._master: int | None = None
        self._slave: int | None = None
        self.tty_path: str | None = None
        self._buffer = bytearray()
        self._last_rx_s = 0.0
        self._link_fault = LinkFault.NONE
        self._exception_code = int(ExceptionCode.SLAVE_DEVICE_FAILURE)
        self._jobs: queue.Queue[tuple[str, threading.Event]] = queue.Queue()
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = -1, -1
        self.requests_handled = 0
        self.frames_dropped = 0

    # lifecycle -------------------------------------------------------------------

    def start(self) -> None:
        """Open the pty, point ``port`` at it and start answering."""
        if self._thread is not None:
            return
        self._wake_r, self._wake_w = os.pipe()
        self._plug()
        self._running.set()
        self._thread = threading.Thread(target=self._run, name="gripper-emulator", daemon=True)
        self._thread.start()
        _log.info("gripper_emulator_started", port=self.port, tty=self.tty_path)

    def stop(self) -> None:
        """Stop answering, close the pty and remove the symlink; safe to call twice."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._running.clear()
        os.write(self._wake_w, b"x")
        thread.join(timeout=2.0)
        self._unplug()
        os.close(self._wake_r)
        os.close(self._wake_w)
        if self._own_dir:
            shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> GripperEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # fault injection -------------------------------------------------------------

    def set_link_fault(self, fault: LinkFault, exception_code: int = 0x04) -> None:
        """Misbehave on the link from the next request on (``LinkFault.NONE`` to heal)."""
        self._exception_code = exception_code
        self._link_fault = fault

    def set_device_fault(self, slave_id: int, code: int) -> None:
        """Report gFLT ``code`` (0 clears) on one slave."""
        self._firmware[slave_id].device_fault = code & 0x0F

    def unplug(self) -> None:
        """Close the pty and remove the symlink, as if the USB adapter were pulled."""
        self._in_thread("unplug")

    def replug(self) -> None:
        """Open a new pty and re-point the symlink at it."""
        self._in_thread("replug")

    def line_config(self, timeout_s: float = 0.2, retries: int = 0) -> SerialLineConfig:
        """A driver line config that opens this emulator's stable ``port``."""
        return SerialLineConfig(port=self.port, timeout_s=timeout_s, retries=retries)

    def axis_plant(self, slave_id: int) -> JawPlant:
        """The plant behind one slave."""
        return self._firmware[slave_id].axis.plant

    def _in_thread(self, job: str) -> None:
        done = threading.Event()
        self._jobs.put((job, done))
        os.write(self._wake_w, b"j")
        if not done.wait(timeout=2.0):
            raise TimeoutError(f"emulator did not {job} within 2 s")

    # pty -------------------------------------------------------------------------

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.tty_path = os.ttyname(slave)
        tmp = self._dir / f".link-{os.getpid()}-{master}"
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(self.tty_path)
        os.replace(tmp, self.port)
        self._buffer.clear()

    def _unplug(self) -> None:
        Path(self.port).unlink(missing_ok=True)
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        self.tty_path = None

    # loop ------------------------------------------------------------------------

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._wake_r, selectors.EVENT_READ)
        registered: int | None = None
        last_s = time.monotonic()
        while self._running.is_set():
            if registered != self._master:
                if registered is not None:
                    sel.unregister(registered)
                registered = self._master
                if registered is not None:
                    sel.register(registered, selectors.EVENT_READ)
            for key, _ in sel.select(timeout=self._tick_s):
                if key.fd == self._wake_r:
                    os.read(self._wake_r, 64)
                elif self._master is not None:
                    self._receive()
            self._run_jobs()
            now = time.monotonic()
            self._advance(now - last_s)
            last_s = now
            for frame in self._process(now):
                self._send(frame)
        if registered is not None:
            sel.unregister(registered)
        sel.close()

    def _run_jobs(self) -> None:
        while True:
            try:
                job, done = self._jobs.get_nowait()
            except queue.Empty:
                return
            if job == "unplug":
                self._unplug()
            elif self._master is None:
                self._plug()
            _log.info(f"gripper_emulator_{job}ged", port=self.port, tty=self.tty_path)
            done.set()

    def _receive(self) -> None:
        assert self._master is not None
        try:
            data = os.read(self._master, 4096)
        except OSError:  # BlockingIOError, or no reader on the other side yet
            return
        if data:
            for frame in self.feed(data, time.monotonic()):
                self._send(frame)

    def _advance(self, dt_s: float) -> None:
        for fw in self._firmware.values():
            fw.axis.plant.advance(dt_s)
            fw.update()

    def feed(self, data: bytes, now_s: float) -> list[bytes]:
        """Take ``data`` as received at ``now_s``; return the response frames to send.

        The slave-side stream parser: the emulator thread calls it with what the pty
        gave, the fuzz test with random bytes (on an emulator that is not started).
        """
        out: list[bytes] = []
        if data and self._buffer and now_s - self._last_rx_s >= self._gap_s:
            out.extend(self._process(now_s))  # the silence before ``data`` ended that frame
        if data:
            self._buffer += data
            self._last_rx_s = now_s
        out.extend(self._process(now_s))
        return out

    def _process(self, now_s: float) -> list[bytes]:
        """Cut complete requests out of the buffer; drop garbage after a silent gap."""
        out: list[bytes] = []
        silent = now_s - self._last_rx_s >= self._gap_s
        while self._buffer:
            try:
                need = request_frame_length(bytes(self._buffer))
            except DriverProtocolError:
                if silent:  # unknown function: the gap ends the frame
                    out.extend(self._unknown_function(bytes(self._buffer)))
                    self._buffer.clear()
                elif len(self._buffer) > MAX_FRAME_BYTES:
                    self._drop(len(self._buffer))
                break
            if need is None or len(self._buffer) < need:
                if silent or len(self._buffer) > MAX_FRAME_BYTES:
                    self._drop(len(self._buffer))
                break
            frame = bytes(self._buffer[:need])
            del self._buffer[:need]
            try:
                request = decode_request(frame)
            except DriverProtocolError:
                self._drop(len(frame) + len(self._buffer))
                break
            out.extend(self._handle(request))
        return out

    def _drop(self, n: int) -> None:
        self.frames_dropped += 1
        _log.debug("emulator_frame_dropped", bytes=n)
        self._buffer.clear()

    def _unknown_function(self, frame: bytes) -> list[bytes]:
        if len(frame) >= 4 and crc_ok(frame) and frame[0] in self._firmware:
            code = ExceptionCode.ILLEGAL_FUNCTION
            return [encode_response(Response(frame[0], frame[1] & 0x7F, exception_code=code))]
        self.frames_dropped += 1
        return []

    def _handle(self, request: Request) -> list[bytes]:
        if request.slave_id == 0:  # broadcast: writes to all, no answer
            if request.function in (WRITE_SINGLE_REGISTER, WRITE_MULTIPLE_REGISTERS):
                for each in self._firmware.values():
                    each.write(request.address, request.values)
            return []
        fw = self._firmware.get(request.slave_id)
        if fw is None:  # another device's frame on the bus
            return []
        self.requests_handled += 1
        fault = self._link_fault
        if fault is LinkFault.SILENT:
            return []
        if fault is LinkFault.EXCEPTION:
            response = Response(
                request.slave_id, request.function, exception_code=self._exception_code
            )
        else:
            response = self._answer(fw, request)
        frame = encode_response(response)
        if fault is LinkFault.CORRUPT_CRC:
            frame = frame[:-2] + bytes(b ^ 0xFF for b in frame[-2:])
        return [frame]

    @staticmethod
    def _answer(fw: _Firmware, request: Request) -> Response:
        sid, fn = request.slave_id, request.function
        if fn in READ_FUNCTIONS:
            values = fw.read(request.address, request.count)
            if isinstance(values, ExceptionCode):
                return Response(sid, fn, exception_code=values)
            return Response(sid, fn, values, request.address, request.count)
        error = fw.write(request.address, request.values)
        if error is not None:
            return Response(sid, fn, exception_code=error)
        if fn == WRITE_SINGLE_REGISTER:
            return Response(sid, fn, request.values, request.address, 1)
        return Response(sid, fn, (), request.address, request.count)

    def _send(self, frame: bytes) -> None:
        if self._master is None:
            return
        try:
            os.write(self._master, frame)
        except OSError as exc:
            _log.warning("emulator_write_failed", error=str(exc))
