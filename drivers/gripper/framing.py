"""Modbus RTU framing shared by the master (driver) and the slave (emulator).

A frame is ``slave id | function code | data | CRC-16/Modbus`` with the CRC sent low
byte first. The subset here is what register-mapped grippers use:

========  ==========================  =====================================================
code      request data                normal response data
========  ==========================  =====================================================
``0x03``  address, count (2+2 bytes)  byte count, ``count`` registers (read holding)
``0x04``  address, count              byte count, ``count`` registers (read input)
``0x06``  address, value              echo of the request (write single register)
``0x10``  address, count, byte count, address, count (write multiple registers)
          ``count`` registers
========  ==========================  =====================================================

An exception response carries ``function | 0x80`` and one exception code byte.

Every parser here takes arbitrary bytes and either returns a value or raises
``DriverProtocolError`` carrying the offending bytes; nothing else escapes (the fuzz
test holds it to that). Lengths are computed from headers so that a reader can stop as
soon as a frame is complete instead of waiting for a timeout.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

from common.errors import DriverProtocolError

READ_HOLDING_REGISTERS = 0x03
READ_INPUT_REGISTERS = 0x04
WRITE_SINGLE_REGISTER = 0x06
WRITE_MULTIPLE_REGISTERS = 0x10
SUPPORTED_FUNCTIONS = frozenset(
    {READ_HOLDING_REGISTERS, READ_INPUT_REGISTERS, WRITE_SINGLE_REGISTER, WRITE_MULTIPLE_REGISTERS}
)
READ_FUNCTIONS = frozenset({READ_HOLDING_REGISTERS, READ_INPUT_REGISTERS})
EXCEPTION_FLAG = 0x80
MAX_READ_COUNT = 125  # Modbus application protocol v1.1b3, 6.3/6.4
MAX_WRITE_COUNT = 123  # 6.12
MAX_SLAVE_ID = 247
MAX_FRAME_BYTES = 256


class ExceptionCode(enum.IntEnum):
    """Modbus exception codes a slave may answer with."""

    ILLEGAL_FUNCTION = 0x01
    ILLEGAL_DATA_ADDRESS = 0x02
    ILLEGAL_DATA_VALUE = 0x03
    SLAVE_DEVICE_FAILURE = 0x04
    ACKNOWLEDGE = 0x05
    SLAVE_DEVICE_BUSY = 0x06
    MEMORY_PARITY_ERROR = 0x08
    GATEWAY_PATH_UNAVAILABLE = 0x0A
    GATEWAY_TARGET_FAILED = 0x0B


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16_modbus(data: bytes) -> int:
    """CRC-16/Modbus (poly 0x8005 reflected, init 0xFFFF) of ``data``."""
    crc = 0xFFFF
    for byte in data:
        crc = (crc >> 8) ^ _CRC_TABLE[(crc ^ byte) & 0xFF]
    return crc


def with_crc(body: bytes) -> bytes:
    """``body`` followed by its CRC, low byte first."""
    return body + struct.pack("<H", crc16_modbus(body))


def crc_ok(frame: bytes) -> bool:
    """True when the last two bytes of ``frame`` are the CRC of the rest."""
    return len(frame) >= 4 and crc16_modbus(frame[:-2]) == struct.unpack("<H", frame[-2:])[0]


@dataclass(frozen=True)
class Request:
    """One master request. ``values`` holds the registers to write (empty for reads)."""

    slave_id: int
    function: int
    address: int
    count: int = 1
    values: tuple[int, ...] = ()


@dataclass(frozen=True)
class Response:
    """One slave response. ``values``: registers read; ``exception_code``: set on exception."""

    slave_id: int
    function: int
    values: tuple[int, ...] = ()
    address: int = 0
    count: int = 0
    exception_code: int | None = None

    @property
    def is_exception(self) -> bool:
        """True for an exception response."""
        return self.exception_code is not None


def _fail(message: str, data: bytes) -> DriverProtocolError:
    return DriverProtocolError(message, data=bytes(data))


def _check_register(value: int, what: str) -> None:
    if not 0 <= value <= 0xFFFF:
        raise ValueError(f"{what} {value} is not a 16-bit register value")


def encode_request(request: Request) -> bytes:
    """Bytes of ``request`` on the wire (CRC appended); ValueError on an impossible request."""
    if not 0 <= request.slave_id <= MAX_SLAVE_ID:
        raise ValueError(f"slave id {request.slave_id} outside 0..{MAX_SLAVE_ID}")
    _check_register(request.address, "address")
    head = bytes((request.slave_id, request.function))
    if request.function in READ_FUNCTIONS:
        if not 1 <= request.count <= MAX_READ_COUNT:
            raise ValueError(f"read count {request.count} outside 1..{MAX_READ_COUNT}")
        return with_crc(head + struct.pack(">HH", request.address, request.count))
    if request.function == WRITE_SINGLE_REGISTER:
        if len(request.values) != 1:
            raise ValueError("write single register takes exactly one value")
        _check_register(request.values[0], "value")
        return with_crc(head + struct.pack(">HH", request.address, request.values[0]))
    if request.function == WRITE_MULTIPLE_REGISTERS:
        n = len(request.values)
        if not 1 <= n <= MAX_WRITE_COUNT or n != request.count:
            raise ValueError(f"write count {n} (count {request.count}) outside 1..123")
        for v in request.values:
            _check_register(v, "value")
        body = struct.pack(">HHB", request.address, n, 2 * n) + struct.pack(
            f">{n}H", *request.values
        )
        return with_crc(head + body)
    raise ValueError(f"function code 0x{request.function:02X} is not supported")


def request_frame_length(buffer: bytes) -> int | None:
    """Total length of the request starting ``buffer``; None while the header is short.

    Raises ``DriverProtocolError`` for a function code whose length cannot be known
    (the slave then waits for the inter-frame silence to find the end).
    """
    if len(buffer) < 2:
        return None
    function = buffer[1]
    if function in READ_FUNCTIONS or function == WRITE_SINGLE_REGISTER:
        return 8
    if function == WRITE_MULTIPLE_REGISTERS:
        if len(buffer) < 7:
            return None
        return 9 + buffer[6]
    raise _fail(f"unsupported function code 0x{function:02X}", buffer[:2])


def decode_request(frame: bytes) -> Request:
    """Parse one complete request frame; ``DriverProtocolError`` when it is malformed."""
    if len(frame) < 8 or len(frame) > MAX_FRAME_BYTES:
        raise _fail(f"request of {len(frame)} bytes", frame)
    if not crc_ok(frame):
        raise _fail("request CRC mismatch", frame)
    slave_id, function = frame[0], frame[1]
    if function in READ_FUNCTIONS or function == WRITE_SINGLE_REGISTER:
        if len(frame) != 8:
            raise _fail(f"function 0x{function:02X} request of {len(frame)} bytes", frame)
        address, word = struct.unpack(">HH", frame[2:6])
        if function == WRITE_SINGLE_REGISTER:
            return Request(slave_id, function, address, 1, (word,))
        return Request(slave_id, function, address, word)
    if function == WRITE_MULTIPLE_REGISTERS:
        address, count, byte_count = struct.unpack(">HHB", frame[2:7])
        if byte_count != 2 * count or len(frame) != 9 + byte_count:
            raise _fail(f"write of {count} registers with byte count {byte_count}", frame)
        values = struct.unpack(f">{count}H", frame[7 : 7 + byte_count])
        return Request(slave_id, function, address, count, tuple(values))
    raise _fail(f"unsupported function code 0x{function:02X}", frame)


def encode_response(response: Response) -> bytes:
    """Bytes of ``response`` on the wire (CRC appended)."""
    head = bytes((response.slave_id,))
    if response.exception_code is not None:
        return with_crc(head + bytes((response.function | EXCEPTION_FLAG, response.exception_code)))
    if response.function in READ_FUNCTIONS:
        n = len(response.values)
        return with_crc(
            head + bytes((response.function, 2 * n)) + struct.pack(f">{n}H", *response.values)
        )
    if response.function == WRITE_SINGLE_REGISTER:
        word = response.values[0]
        return with_crc(
            head + bytes((response.function,)) + struct.pack(">HH", response.address, word)
        )
    if response.function == WRITE_MULTIPLE_REGISTERS:
        body = struct.pack(">HH", response.address, response.count)
        return with_crc(head + bytes((response.function,)) + body)
    raise ValueError(f"function code 0x{response.function:02X} is not supported")


def response_frame_length(buffer: bytes, request: Request) -> int | None:
    """Total length of the response to ``request`` starting ``buffer``; None while short.

    Raises ``DriverProtocolError`` when the header already shows it is not a response
    to ``request`` (wrong slave or function code).
    """
    if len(buffer) < 2:
        return None
    if buffer[0] != request.slave_id:
        raise _fail(f"response from slave {buffer[0]}, expected {request.slave_id}", buffer)
    function = buffer[1]
    if function == request.function | EXCEPTION_FLAG:
        return 5
    if function != request.function:
        raise _fail(f"response function 0x{function:02X} to 0x{request.function:02X}", buffer)
    if function in READ_FUNCTIONS:
        if len(buffer) < 3:
            return None
        return 5 + buffer[2]
    return 8


def decode_response(frame: bytes, request: Request) -> Response:
    """Parse the complete response ``frame`` to ``request``; ``DriverProtocolError`` if bad.

    An exception response is returned as a value (``exception_code`` set); the caller
    decides how to raise it.
    """
    if len(frame) < 5 or len(frame) > MAX_FRAME_BYTES:
        raise _fail(f"response of {len(frame)} bytes", frame)
    if not crc_ok(frame):
        raise _fail("response CRC mismatch", frame)
    expected = response_frame_length(frame, request)
    if expected != len(frame):
        raise _fail(f"response of {len(frame)} bytes, expected {expected}", frame)
    slave_id, function = frame[0], frame[1]
    if function & EXCEPTION_FLAG:
        return Response(slave_id, request.function, exception_code=frame[2])
    if function in READ_FUNCTIONS:
        byte_count = frame[2]
        if byte_count != 2 * request.count:
            raise _fail(f"read of {request.count} registers returned {byte_count} bytes", frame)
        values = struct.unpack(f">{request.count}H", frame[3 : 3 + byte_count])
        return Response(slave_id, function, tuple(values), request.address, request.count)
    address, word = struct.unpack(">HH", frame[2:6])
    if address != request.address:
        raise _fail(f"write echo address 0x{address:04X} != 0x{request.address:04X}", frame)
    if function == WRITE_SINGLE_REGISTER:
        if (word,) != request.values:
            raise _fail(f"write echo value {word} != {request.values}", frame)
        return Response(slave_id, function, (word,), address, 1)
    if word != request.count:
        raise _fail(f"write echo count {word} != {request.count}", frame)
    return Response(slave_id, function, (), address, word)
