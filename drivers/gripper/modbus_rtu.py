"""Modbus RTU master over a serial line (pyserial), with the framing of ``framing``.

Why not minimalmodbus: the emulator needs the slave side of the same framing, which
minimalmodbus does not have, and one codec for both sides is what the fuzz test
exercises; minimalmodbus also reads a fixed response length, so an exception response
(5 bytes) costs a full timeout, and it reports exception codes only inside message
text. Here the response length is read from the header, so a reply ends the read as
soon as it is complete, and the code is data on the exception.

Errors (all from ``common.errors``):

- no complete answer within ``timeout_s`` (after ``retries`` more tries): ``DriverTimeout``;
- bad CRC, wrong slave/function, bad lengths or echoes: ``DriverProtocolError`` with the bytes;
- an exception response: ``ModbusExceptionResponse`` (a ``DriverProtocolError``) with the code;
- the port cannot be opened or fails mid-transaction (unplugged): ``DeviceUnavailable``.

After a lost port the client reopens on the next call; failed reopen attempts back off
exponentially from ``reconnect_backoff_min_s`` to ``reconnect_backoff_max_s``, and a call
inside the back-off window raises ``DeviceUnavailable`` at once. Transactions hold a
lock, so several threads (a motion poll and ``stop_now``) may share one client.
"""

from __future__ import annotations

import contextlib
import functools
import termios
import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import TypeVar

import serial
import structlog

from common.errors import (
    DeviceUnavailable,
    DriverProtocolError,
    DriverTimeout,
    ModbusExceptionResponse,
)
from drivers.gripper.config import SerialLineConfig
from drivers.gripper.framing import (
    READ_INPUT_REGISTERS,
    WRITE_MULTIPLE_REGISTERS,
    WRITE_SINGLE_REGISTER,
    ExceptionCode,
    Request,
    Response,
    decode_response,
    encode_request,
    response_frame_length,
)

_log = structlog.get_logger()
_T = TypeVar("_T")
_READ_SLICE_S = 0.02  # one blocking read; the transaction deadline is checked between reads
# What a vanished port raises from pyserial: SerialException (an OSError), termios.error
# from a flush on a hung-up tty, TypeError when the fd was closed under a read.
_OPEN_ERRORS = (serial.SerialException, OSError, termios.error)
_PORT_ERRORS = (*_OPEN_ERRORS, TypeError)


def _exception_text(code: int) -> str:
    try:
        return ExceptionCode(code).name.lower()
    except ValueError:
        return "unknown exception"


class ModbusRtuClient:
    """A Modbus RTU master on one serial line; ``open()`` touches the port, ``__init__`` not."""

    def __init__(
        self,
        line: SerialLineConfig,
        device: str = "",
        serial_factory: Callable[..., serial.Serial] = serial.Serial,
    ) -> None:
        self.line = line
        self.device = device or line.port
        self._factory = serial_factory
        self._lock = threading.RLock()
        self._serial: serial.Serial | None = None
        self._wanted = False
        self._backoff_s = line.reconnect_backoff_min_s
        self._next_attempt_s = 0.0
        self._last_rx_s = 0.0

    # lifecycle -------------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """True while the port is open (False after a loss until the next reopen)."""
        return self._serial is not None

    def open(self) -> None:
        """Open the port; ``DeviceUnavailable`` when it cannot be opened."""
        with self._lock:
            if self._serial is None:
                try:
                    self._serial = self._open_port()
                except _PORT_ERRORS as exc:
                    raise DeviceUnavailable(
                        f"cannot open {self.line.port}: {exc}", self.device
                    ) from exc
                _log.info("modbus_port_opened", port=self.line.port, baudrate=self.line.baudrate)
            self._wanted = True
            self._backoff_s = self.line.reconnect_backoff_min_s

    def close(self) -> None:
        """Close the port; safe to call twice."""
        with self._lock:
            self._wanted = False
            self._drop_port()

    def __enter__(self) -> ModbusRtuClient:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # register calls --------------------------------------------------------------------

    def read_registers(
        self, slave_id: int, address: int, count: int, function: int = READ_INPUT_REGISTERS
    ) -> tuple[int, ...]:
        """Read ``count`` registers from ``address`` (function 0x03 or 0x04)."""
        return self.transact(Request(slave_id, function, address, count)).values

    def write_registers(self, slave_id: int, address: int, values: Sequence[int]) -> None:
        """Write ``values`` to consecutive registers from ``address`` (function 0x10)."""
        vals = tuple(values)
        self.transact(Request(slave_id, WRITE_MULTIPLE_REGISTERS, address, len(vals), vals))

    def write_register(self, slave_id: int, address: int, value: int) -> None:
        """Write one register (function 0x06)."""
        self.transact(Request(slave_id, WRITE_SINGLE_REGISTER, address, 1, (value,)))

    def transact(self, request: Request) -> Response:
        """Send ``request``, return the slave's normal response or raise (see module doc)."""
        frame = encode_request(request)
        with self._lock:
            tries = 1 + self.line.retries
            for attempt in range(tries):
                port = self._ensure_open()
                try:
                    return self._transact_once(port, request, frame)
                except DriverTimeout:
                    if attempt + 1 == tries:
                        raise
                    _log.warning(
                        "modbus_transaction_retried",
                        port=self.line.port,
                        slave_id=request.slave_id,
                        function=request.function,
                        attempt=attempt + 1,
                    )
        raise AssertionError("unreachable")  # pragma: no cover

    # internals -------------------------------------------------------------------------

    def _open_port(self) -> serial.Serial:
        return self._factory(
            port=self.line.port,
            baudrate=self.line.baudrate,
            bytesize=serial.EIGHTBITS,
            parity=self.line.parity,
            stopbits=self.line.stopbits,
            timeout=min(_READ_SLICE_S, self.line.timeout_s),
            write_timeout=self.line.timeout_s,
            exclusive=True,
        )

    def _drop_port(self) -> None:
        port, self._serial = self._serial, None
        if port is not None:
            with contextlib.suppress(*_PORT_ERRORS):
                port.close()

    def _ensure_open(self) -> serial.Serial:
        if self._serial is not None:
            return self._serial
        if not self._wanted:
            raise DeviceUnavailable(f"{self.line.port} is not open; call open()", self.device)
        now = time.monotonic()
        if now < self._next_attempt_s:
            wait_s = self._next_attempt_s - now
            raise DeviceUnavailable(
                f"{self.line.port} is gone; next reopen attempt in {wait_s:.3f} s", self.device
            )
        try:
            self._serial = self._open_port()
        except _OPEN_ERRORS as exc:
            self._next_attempt_s = now + self._backoff_s
            _log.warning("modbus_reopen_failed", port=self.line.port, backoff_s=self._backoff_s)
            self._backoff_s = min(2.0 * self._backoff_s, self.line.reconnect_backoff_max_s)
            raise DeviceUnavailable(f"cannot reopen {self.line.port}: {exc}", self.device) from exc
        self._backoff_s = self.line.reconnect_backoff_min_s
        _log.info("modbus_port_reopened", port=self.line.port)
        return self._serial

    def _io(self, call: Callable[[], _T]) -> _T:
        """Run one port operation; a failing port becomes ``DeviceUnavailable``."""
        try:
            return call()
        except _PORT_ERRORS as exc:
            self._drop_port()
            self._next_attempt_s = time.monotonic()
            _log.warning("modbus_port_lost", port=self.line.port, error=str(exc))
            raise DeviceUnavailable(f"{self.line.port} failed: {exc}", self.device) from exc

    def _transact_once(self, port: serial.Serial, request: Request, frame: bytes) -> Response:
        # RTU frames are delimited by t3.5 of silence: keep it after the last answer.
        quiet_s = self._last_rx_s + self.line.silence_s - time.monotonic()
        if quiet_s > 0.0:
            time.sleep(quiet_s)
        self._io(port.reset_input_buffer)
        self._io(functools.partial(port.write, frame))
        self._io(port.flush)
        try:
            return self._read_response(port, request)
        finally:
            self._last_rx_s = time.monotonic()

    def _read_response(self, port: serial.Serial, request: Request) -> Response:
        deadline = time.monotonic() + self.line.timeout_s
        buf = bytearray()
        while True:
            try:
                need = response_frame_length(bytes(buf), request)
            except DriverProtocolError as exc:
                self._resync(port)
                _log.warning(
                    "modbus_protocol_error",
                    port=self.line.port,
                    error=str(exc),
                    data=exc.data.hex(),
                )
                raise DriverProtocolError(str(exc), self.device, exc.data) from exc
            if need is not None and len(buf) >= need:
                break
            if time.monotonic() >= deadline:
                raise DriverTimeout(
                    f"slave {request.slave_id} gave {len(buf)} of "
                    f"{need if need is not None else '?'} bytes to function "
                    f"0x{request.function:02X} in {self.line.timeout_s} s",
                    self.device,
                    self.line.timeout_s,
                )
            want = (need - len(buf)) if need is not None else 1
            buf += self._io(functools.partial(port.read, want))
        data = bytes(buf[:need])
        try:
            response = decode_response(data, request)
        except DriverProtocolError as exc:
            self._resync(port)
            _log.warning(
                "modbus_protocol_error", port=self.line.port, error=str(exc), data=data.hex()
            )
            raise DriverProtocolError(str(exc), self.device, data) from exc
        if response.exception_code is not None:
            code = response.exception_code
            raise ModbusExceptionResponse(
                f"slave {request.slave_id} answered function 0x{request.function:02X} with "
                f"exception 0x{code:02X} ({_exception_text(code)})",
                self.device,
                data,
                code,
                request.function,
            )
        return response

    def _resync(self, port: serial.Serial) -> None:
        """Drop the rest of a broken frame: read until the line is silent, then flush."""
        quiet_until = time.monotonic() + max(self.line.silence_s, _READ_SLICE_S)
        limit = time.monotonic() + self.line.timeout_s
        while time.monotonic() < min(quiet_until, limit):
            if self._io(lambda: port.read(256)):
                quiet_until = time.monotonic() + max(self.line.silence_s, _READ_SLICE_S)
        self._io(port.reset_input_buffer)
