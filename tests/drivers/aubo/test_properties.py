"""Property-based fuzzing of the AUBO JSON-RPC framing and messages. Bounded in ``make
test``; ``--hypothesis-profile=long`` runs 100,000 inputs each."""

from __future__ import annotations

import contextlib
import json

from hypothesis import given
from hypothesis import strategies as st

from common.errors import DriverProtocolError
from drivers.aubo.protocol import (
    FrameDecoder,
    build_request,
    build_result,
    encode_frame,
    parse_message,
    parse_response,
)

payloads = st.binary(min_size=1, max_size=300)
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**53), 2**53) | st.text(max_size=20)
    | st.floats(allow_nan=False, allow_infinity=False),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=4),
    max_leaves=12,
)  # fmt: skip


@given(st.lists(payloads, min_size=1, max_size=5), st.data())
def test_frames_survive_any_split_of_the_stream(parts: list[bytes], data: st.DataObject) -> None:
    """However TCP splits the stream, the decoder yields the same payloads in order."""
    stream = b"".join(encode_frame(p) for p in parts)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    dec = FrameDecoder()
    got: list[bytes] = []
    last = 0
    for cut in [*cuts, len(stream)]:
        got += dec.feed(stream[last:cut])
        last = cut
    assert got == parts
    assert dec.pending_bytes == 0


@given(st.binary(max_size=300))
def test_line_noise_is_a_protocol_error_or_waits(data: bytes) -> None:
    """A stream that is not frames raises ``DriverProtocolError`` or waits for more."""
    dec = FrameDecoder(max_payload_bytes=1 << 16)
    with contextlib.suppress(DriverProtocolError):
        assert all(dec.feed(data))


@given(st.one_of(st.binary(max_size=300), json_values.map(lambda v: json.dumps(v).encode()),
                 st.integers(1, 5000).map(lambda n: b"[" * n + b"]" * n),
                 st.integers(1, 5000).map(lambda n: b'{"a":' * n + b"1" + b"}" * n)))  # fmt: skip
def test_any_payload_parses_or_raises_a_protocol_error(payload: bytes) -> None:
    """Server and client payloads: a message or ``DriverProtocolError``, nothing else
    (deep nesting included)."""
    for parse in (parse_message, parse_response):
        try:
            parse(payload)
        except DriverProtocolError as exc:
            held = exc.data
        else:
            held = payload
        assert held == payload


@given(st.one_of(st.text(min_size=1, max_size=20), st.integers(0, 2**31)),
       st.text(min_size=1, max_size=30), st.dictionaries(st.text(max_size=8), json_values,
                                                         max_size=4), json_values)  # fmt: skip
def test_requests_and_results_roundtrip(
    rid: str | int, method: str, params: dict[str, object], result: object
) -> None:
    """What one side builds, the other parses back unchanged."""
    req = parse_message(build_request(rid, method, params))
    assert (req.id, req.method, req.params) == (rid, method, params)  # type: ignore[union-attr]
    assert parse_response(build_result(rid, result)).result == result
