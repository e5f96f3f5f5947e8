"""Property-based fuzzing of the Modbus RTU framing (both the master's and the slave's
side). Bounded in ``make test``; ``--hypothesis-profile=long`` runs 100,000 inputs each."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.errors import DriverProtocolError
from drivers.gripper import framing as fr
from drivers.gripper.framing import Request, Response

FUNCTIONS = (fr.READ_HOLDING_REGISTERS, fr.READ_INPUT_REGISTERS, fr.WRITE_SINGLE_REGISTER,
             fr.WRITE_MULTIPLE_REGISTERS)  # fmt: skip
words = st.integers(0, 0xFFFF)
slaves = st.integers(0, fr.MAX_SLAVE_ID)


@st.composite
def requests(draw: st.DrawFn) -> Request:
    """Any request the master may send."""
    slave, address = draw(slaves), draw(words)
    function = draw(st.sampled_from(FUNCTIONS))
    if function == fr.WRITE_SINGLE_REGISTER:
        return Request(slave, function, address, 1, (draw(words),))
    if function == fr.WRITE_MULTIPLE_REGISTERS:
        values = tuple(draw(st.lists(words, min_size=1, max_size=fr.MAX_WRITE_COUNT)))
        return Request(slave, function, address, len(values), values)
    return Request(slave, function, address, draw(st.integers(1, fr.MAX_READ_COUNT)))


def _answer(req: Request, values: list[int]) -> Response:
    if req.function in (fr.READ_HOLDING_REGISTERS, fr.READ_INPUT_REGISTERS):
        regs = tuple((values * req.count)[: req.count]) if values else (0,) * req.count
        return Response(req.slave_id, req.function, regs, req.address, req.count)
    return Response(req.slave_id, req.function, req.values, req.address, req.count)


@given(requests())
def test_request_roundtrip(req: Request) -> None:
    """The slave reads back what the master wrote, and knows its length from its head."""
    frame = fr.encode_request(req)
    assert fr.request_frame_length(frame[:7]) in (None, len(frame))
    assert fr.request_frame_length(frame) == len(frame)
    assert fr.decode_request(frame) == req


@given(requests(), st.lists(words, max_size=4))
def test_response_roundtrip(req: Request, values: list[int]) -> None:
    """The master reads back the slave's answer, whose length it knows from its head."""
    resp = _answer(req, values)
    frame = fr.encode_response(resp)
    assert fr.response_frame_length(frame, req) == len(frame)
    got = fr.decode_response(frame, req)
    assert (got.slave_id, got.address, got.count) == (resp.slave_id, resp.address, resp.count)
    # a write-multiple answer echoes the count, not the values
    assert got.values == (() if req.function == fr.WRITE_MULTIPLE_REGISTERS else resp.values)


@given(requests(), st.data())
def test_every_single_bit_error_is_caught(req: Request, data: st.DataObject) -> None:
    """CRC-16 catches every single-bit error: a flipped bit never decodes."""
    frame = bytearray(fr.encode_request(req))
    bit = data.draw(st.integers(0, 8 * len(frame) - 1))
    frame[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(DriverProtocolError) as err:
        fr.decode_request(bytes(frame))
    assert err.value.data == bytes(frame)


@given(st.binary(max_size=300), requests())
def test_arbitrary_bytes_decode_or_raise_a_protocol_error(data: bytes, req: Request) -> None:
    """Line noise gives a request, a response, None or ``DriverProtocolError``: nothing else."""
    for call in (
        lambda: fr.request_frame_length(data),
        lambda: fr.decode_request(data),
        lambda: fr.response_frame_length(data, req),
        lambda: fr.decode_response(data, req),
    ):
        with contextlib.suppress(DriverProtocolError):
            call()
