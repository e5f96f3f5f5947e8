"""One register-mapped axis (a Modbus slave) and the Robotiq handshake to drive it.

Activation: write ``rACT=0`` then ``rACT=1`` and poll until ``gSTA = 3``. A move writes
position, speed and force with ``rACT|rGTO`` in one 0x10 transaction, then polls the
input block until the position echo ``gPR`` equals the request (the gripper took it)
and ``gOBJ`` is no longer 0 (it stopped: on an object, or at the position). A stop
clears ``rGTO``; the jaws hold where they are.

``JawGripper`` puts the ``Gripper`` Protocol of ``drivers.base`` on top of an axis; the
Fin Ray gripper and each jaw of the rail dual gripper are ``JawGripper``s.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import structlog

from common.errors import DriverError, DriverTimeout
from drivers.base import GripperStatus, GripResult
from drivers.gripper.config import AxisConfig
from drivers.gripper.modbus_rtu import ModbusRtuClient
from drivers.gripper.registers import (
    ActionRequest,
    GripperRegisters,
    ObjectStatus,
    decode_status,
    encode_action,
    fault_name,
)

_log = structlog.get_logger()
# Faults the firmware raises for a request sent too early; anything else is the device's.
_SEQUENCE_FAULTS = frozenset({0x05, 0x07})


@dataclass(frozen=True)
class AxisMove:
    """How a move ended: the last input block and whether ``stop_now`` cut it short."""

    registers: GripperRegisters
    position_request: int
    stopped: bool


class RegisterAxis:
    """Commands one slave on a shared client; every call is one or more transactions."""

    def __init__(self, client: ModbusRtuClient, config: AxisConfig, device: str) -> None:
        self.client = client
        self.config = config
        self.device = device
        self._last_request = ActionRequest(activate=False, go_to=False)

    def read(self) -> GripperRegisters:
        """Read and decode the input block."""
        m = self.config.registers
        regs = self.client.read_registers(
            self.config.slave_id, m.input_address, m.input_count, m.read_function
        )
        return decode_status(regs, m)

    def write(self, request: ActionRequest) -> None:
        """Write the whole output block."""
        m = self.config.registers
        self.client.write_registers(
            self.config.slave_id, m.output_address, encode_action(request, m)
        )
        self._last_request = request

    def activate(self, timeout_s: float) -> GripperRegisters:
        """Reset and activate (home) the axis; ``DriverTimeout`` if not done in time.

        An axis that already reports ``gSTA = 3`` is left alone: re-homing would open the
        jaws and drop what they hold (a controller restarting after a crash reconnects).
        """
        deadline = time.monotonic() + timeout_s
        state = self.read()
        if state.ready:
            return state
        self.write(ActionRequest(activate=False, go_to=False))
        self.write(ActionRequest(activate=True, go_to=False))
        while True:
            state = self.read()
            if state.ready:
                _log.info("gripper_axis_activated", device=self.device)
                return state
            self._raise_on_fault(state, allow_sequence=True)
            if time.monotonic() >= deadline:
                raise DriverTimeout(
                    f"activation not complete after {timeout_s} s (gSTA={state.activation.name})",
                    self.device,
                    timeout_s,
                )
            time.sleep(self.config.poll_period_s)

    def move(
        self,
        position: int,
        speed: int,
        force: int,
        timeout_s: float,
        stop: threading.Event,
    ) -> AxisMove:
        """Go to a position byte; return when stopped on an object, at position, or stopped."""
        deadline = time.monotonic() + timeout_s
        state = self.read()
        if not state.ready:
            raise DriverError(
                f"axis not activated (gSTA={state.activation.name}); call connect()", self.device
            )
        self.write(ActionRequest(True, True, position, speed, force))
        while True:
            if stop.is_set():
                self.halt()
                return AxisMove(self.read(), position, stopped=True)
            state = self.read()
            self._raise_on_fault(state, allow_sequence=False)
            taken = state.position_echo == position and state.go_to
            if taken and state.object_status is not ObjectStatus.MOVING:
                return AxisMove(state, position, stopped=False)
            if time.monotonic() >= deadline:
                self.halt()
                raise DriverTimeout(
                    f"move to position {position} not done after {timeout_s} s "
                    f"(at {state.position}, gOBJ={state.object_status.name})",
                    self.device,
                    timeout_s,
                )
            time.sleep(self.config.poll_period_s)

    def halt(self) -> None:
        """Clear rGTO so the jaws stop where they are (activation kept)."""
        last = self._last_request
        self.write(ActionRequest(True, False, last.position, last.speed, last.force))

    def _raise_on_fault(self, state: GripperRegisters, *, allow_sequence: bool) -> None:
        if state.fault == 0 or (allow_sequence and state.fault in _SEQUENCE_FAULTS):
            return
        raise DriverError(
            f"gripper fault 0x{state.fault:02X}: {fault_name(state.fault)}", self.device
        )


class JawGripper:
    """The ``Gripper`` Protocol over one ``RegisterAxis`` whose client someone else opens.

    Widths outside the stroke are clamped to it and speeds to the speed range; a force
    outside ``0..force_max_n`` is a broken contract (``DriverError``). ``GripResult.force_n``
    is the holding force the firmware was given (after byte quantisation) when an
    object was detected, else 0 — the firmware has no force sensor to read back.
    """

    def __init__(self, name: str, axis: RegisterAxis) -> None:
        self.name = name
        self.axis = axis
        self._stop = threading.Event()
        self._moving = threading.Lock()

    @property
    def config(self) -> AxisConfig:
        """The axis config (slave id, registers, scales)."""
        return self.axis.config

    def connect(self, timeout_s: float) -> None:
        """Activate the axis (the line must be open)."""
        self.axis.activate(timeout_s)

    def close(self) -> None:
        """Nothing to release here: the line belongs to its owner; safe to call twice."""

    def status(self) -> GripperStatus:
        """Read activation, contact, width and current."""
        s = self.axis.read()
        scale = self.config.scale
        return GripperStatus(
            activated=s.ready,
            object_detected=s.object_status.contact,
            width_m=scale.width_m(s.position),
            current_a=scale.current_a(s.current),
            fault=fault_name(s.fault),
        )

    def open(self, width_m: float, timeout_s: float) -> GripResult:
        """Open to ``width_m`` at the configured opening speed and force; block until there."""
        c = self.config
        return self._move(width_m, c.open_force_n, c.open_speed_m_s, timeout_s, "gripper_opened")

    def grip(
        self, width_m: float, force_n: float, speed_m_s: float, timeout_s: float
    ) -> GripResult:
        """Close toward ``width_m`` with at most ``force_n``; block until contact or reached."""
        return self._move(width_m, force_n, speed_m_s, timeout_s, "gripper_gripped")

    def stop_now(self) -> None:
        """Stop the jaws; thread-safe, non-blocking (a running move halts them itself)."""
        self._stop.set()
        if not self._moving.locked():
            threading.Thread(
                target=self._halt_quietly, name=f"{self.name}-stop", daemon=True
            ).start()

    def _halt_quietly(self) -> None:
        # A move that started meanwhile is a newer command than this stop: leave it be.
        if not self._moving.acquire(blocking=False):
            return
        try:
            self.axis.halt()
        except DriverError as exc:
            _log.warning("gripper_stop_failed", device=self.name, error=str(exc))
        finally:
            self._moving.release()

    def _move(
        self, width_m: float, force_n: float, speed_m_s: float, timeout_s: float, event: str
    ) -> GripResult:
        scale = self.config.scale
        if not 0.0 <= force_n <= scale.force_max_n:
            raise DriverError(
                f"force {force_n} N outside 0..{scale.force_max_n} N (force_max_n)", self.name
            )
        if speed_m_s <= 0.0:
            raise DriverError(f"speed {speed_m_s} m/s must be positive", self.name)
        position = scale.position_byte(width_m)
        force = scale.force_byte(force_n)
        with self._moving:
            self._stop.clear()
            t0 = time.monotonic()
            move = self.axis.move(
                position, scale.speed_byte(speed_m_s), force, timeout_s, self._stop
            )
        s = move.registers
        detected = s.object_status.contact and not move.stopped
        result = GripResult(
            object_detected=detected,
            width_m=scale.width_m(s.position),
            force_n=scale.force_n(force) if detected else 0.0,
        )
        _log.info(
            event,
            device=self.name,
            object_detected=result.object_detected,
            width_m=result.width_m,
            force_n=result.force_n,
            stopped=move.stopped,
            duration_s=time.monotonic() - t0,
        )
        return result
