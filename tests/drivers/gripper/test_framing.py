"""Modbus RTU framing: CRC vectors, request/response round trips and rejections."""

from __future__ import annotations

import pytest

from common.errors import DriverProtocolError
from drivers.gripper.framing import (
    READ_HOLDING_REGISTERS,
    READ_INPUT_REGISTERS,
    WRITE_MULTIPLE_REGISTERS,
    WRITE_SINGLE_REGISTER,
    Request,
    Response,
    crc16_modbus,
    crc_ok,
    decode_request,
    decode_response,
    encode_request,
    encode_response,
    request_frame_length,
    response_frame_length,
    with_crc,
)


def test_crc_matches_published_vectors() -> None:
    """The CRC of the Modbus spec example and of two Robotiq manual frames is reproduced."""
    assert with_crc(bytes.fromhex("01030000000A")).hex() == "01030000000ac5cd"
    # Robotiq 2F-85 manual: read gripper status; clear activation (write 3 registers).
    assert encode_request(Request(9, READ_HOLDING_REGISTERS, 0x07D0, 1)).hex() == (
        "090307d0000185cf"
    )
    clear = Request(9, WRITE_MULTIPLE_REGISTERS, 0x03E8, 3, (0, 0, 0))
    assert encode_request(clear).hex() == "091003e800030600000000000073" + "30"
    assert crc16_modbus(b"123456789") == 0x4B37  # CRC-16/MODBUS check value


def test_request_round_trips_for_each_function() -> None:
    """Every supported request decodes to what was encoded; its length is known from the header."""
    requests = [
        Request(9, READ_HOLDING_REGISTERS, 0x03E8, 3),
        Request(1, READ_INPUT_REGISTERS, 0x07D0, 125),
        Request(247, WRITE_SINGLE_REGISTER, 0x03E8, 1, (0x0900,)),
        Request(2, WRITE_MULTIPLE_REGISTERS, 0x03E8, 3, (0x0900, 0x00FF, 0xFF80)),
    ]
    for req in requests:
        frame = encode_request(req)
        assert request_frame_length(frame[:7]) in (None, len(frame))
        assert request_frame_length(frame) == len(frame)
        assert decode_request(frame) == req


def test_response_round_trips_and_exception_is_a_value() -> None:
    """Responses decode against their request; an exception response carries its code."""
    read = Request(9, READ_INPUT_REGISTERS, 0x07D0, 3)
    frame = encode_response(Response(9, READ_INPUT_REGISTERS, (0xF900, 0x00FF, 0x8012), 0x07D0, 3))
    assert response_frame_length(frame[:3], read) == len(frame) == 11
    assert decode_response(frame, read).values == (0xF900, 0x00FF, 0x8012)
    write = Request(9, WRITE_MULTIPLE_REGISTERS, 0x03E8, 3, (1, 2, 3))
    echo = encode_response(Response(9, WRITE_MULTIPLE_REGISTERS, (), 0x03E8, 3))
    assert decode_response(echo, write).count == 3
    exc = encode_response(Response(9, READ_INPUT_REGISTERS, exception_code=0x02))
    assert exc[1] == 0x84
    assert response_frame_length(exc[:2], read) == 5
    assert decode_response(exc, read).exception_code == 0x02


@pytest.mark.parametrize(
    ("frame_hex", "why"),
    [
        ("090407d0000370", "short"),
        ("0a0406f90000ff8012", "other slave"),
        ("0903", "other function"),
    ],
)
def test_response_header_mismatch_is_protocol_error(frame_hex: str, why: str) -> None:
    """A response from another slave or to another function is rejected from its header."""
    read = Request(9, READ_INPUT_REGISTERS, 0x07D0, 3)
    data = bytes.fromhex(frame_hex)
    if why == "short":
        with pytest.raises(DriverProtocolError):
            decode_response(data, read)
    else:
        with pytest.raises(DriverProtocolError) as info:
            response_frame_length(data, read)
        assert info.value.data == data


def test_bad_crc_and_bad_counts_are_rejected_with_the_bytes() -> None:
    """A flipped CRC, a short byte count or a wrong write echo raise with the frame attached."""
    read = Request(9, READ_INPUT_REGISTERS, 0x07D0, 3)
    good = encode_response(Response(9, READ_INPUT_REGISTERS, (1, 2, 3), 0x07D0, 3))
    bad = good[:-1] + bytes((good[-1] ^ 0x01,))
    assert crc_ok(good)
    assert not crc_ok(bad)
    with pytest.raises(DriverProtocolError, match="CRC") as info:
        decode_response(bad, read)
    assert info.value.data == bad
    two = with_crc(bytes((9, READ_INPUT_REGISTERS, 4, 0, 1, 0, 2)))
    with pytest.raises(DriverProtocolError, match="returned 4 bytes"):
        decode_response(two, read)
    write = Request(9, WRITE_SINGLE_REGISTER, 0x03E8, 1, (5,))
    wrong_echo = encode_response(Response(9, WRITE_SINGLE_REGISTER, (6,), 0x03E8, 1))
    with pytest.raises(DriverProtocolError, match="echo"):
        decode_response(wrong_echo, write)
    with pytest.raises(DriverProtocolError, match="CRC"):
        decode_request(encode_request(write)[:-1] + b"\x00")
    with pytest.raises(DriverProtocolError, match="unsupported"):
        request_frame_length(bytes((9, 0x2B)))


def test_impossible_requests_are_refused_before_sending() -> None:
    """Encoding a request the protocol cannot carry raises ValueError, not a bad frame."""
    with pytest.raises(ValueError, match="read count"):
        encode_request(Request(9, READ_INPUT_REGISTERS, 0, 126))
    with pytest.raises(ValueError, match="slave id"):
        encode_request(Request(248, READ_INPUT_REGISTERS, 0, 1))
    with pytest.raises(ValueError, match="16-bit"):
        encode_request(Request(9, WRITE_SINGLE_REGISTER, 0, 1, (0x10000,)))
