"""Property-based fuzzing of the RSI codec and the responder's datagram path.

Bounded in ``make test``; ``pytest --hypothesis-profile=long`` runs 100,000 inputs each.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
from multiprocessing.sharedctypes import RawArray
from typing import Any

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from rsiconfig import loopback_rsi_config

from common.errors import DriverProtocolError
from drivers.kuka_rsi.protocol import RobEncoder, SenEncoder, parse_rob, parse_sen
from drivers.kuka_rsi.responder import _Responder
from drivers.kuka_rsi.shared import LATENCY_CAPACITY, N_FLOAT, N_INT, SharedBlock

ROB = RobEncoder().encode("4208236", (10.0, -90.0, 90.0, 0.0, 45.0, -1.5), None, None, 3)
TOKENS = [b"<", b">", b"/>", b'"', b"&", b"&#0;", b"<!", b"<?x?>", b"]]>", b"nan", b"1e999",
          b"\x00", b"\xff\xfe", b"\xef\xbb\xbf", b"<!ENTITY a 'b'>", b"<Rob>", b"</Rob>",
          b"<IPOC>1</IPOC>", b"<AIPos A1='1'/>", b"<a><b><c/></b></a>"]  # fmt: skip
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
ipocs = st.from_regex(r"[0-9A-Za-z_.:+\-]{1,32}", fullmatch=True)


@st.composite
def mutated(draw: st.DrawFn, seed: bytes = ROB) -> bytes:
    """A valid datagram with tokens inserted, bytes deleted, replaced or duplicated."""
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, 6))):
        pos = draw(st.integers(0, len(data)))
        op = draw(st.integers(0, 4))
        if op == 0:
            data[pos:pos] = draw(st.sampled_from(TOKENS))
        elif op == 1:
            del data[pos : pos + draw(st.integers(1, 24))]
        elif op == 2 and data:
            data[min(pos, len(data) - 1)] = draw(st.integers(0, 255))
        elif op == 3:
            data[pos:pos] = draw(st.binary(max_size=16))
        else:
            data[pos:pos] = bytes(data[draw(st.integers(0, len(data))) :][:48])
    if draw(st.booleans()):
        return bytes(data).decode("latin-1").encode(draw(st.sampled_from(["utf-16", "utf-8"])))
    return bytes(data)


datagrams = st.one_of(st.binary(max_size=600), mutated())


@given(datagrams)
def test_parse_rob_gives_a_frame_none_or_a_protocol_error(data: bytes) -> None:
    """Nothing but ``DriverProtocolError`` escapes; a frame it returns is finite."""
    try:
        frame = parse_rob(data)
    except DriverProtocolError as exc:
        held = exc.data
        frame = None
    else:
        held = data[:256]
    assert held == data[:256]
    if frame is not None:
        assert all(math.isfinite(v) for v in frame.aipos_deg)
        assert data.isascii()


@given(datagrams)
def test_parse_sen_gives_a_frame_or_a_protocol_error(data: bytes) -> None:
    """The emulator's side of the codec holds to the same rule."""
    with contextlib.suppress(DriverProtocolError):
        parse_sen(data, ("SpindleOn",))


@given(ipocs, st.tuples(*[finite] * 6), st.integers(0, 10**6))
def test_rob_roundtrip(ipoc: str, q_deg: tuple[float, ...], delay: int) -> None:
    """What the emulator writes, the driver reads back (to the digits written)."""
    frame = parse_rob(RobEncoder().encode(ipoc, q_deg, q_deg, None, delay))
    assert frame is not None
    assert frame.ipoc == ipoc
    assert frame.delay_count == delay
    for got, want in zip(frame.aipos_deg, q_deg, strict=True):
        assert math.isclose(got, want, rel_tol=1e-6, abs_tol=1e-4)


@given(ipocs, st.tuples(*[st.floats(-50, 50)] * 6), st.booleans(), st.tuples(st.booleans()))
def test_sen_roundtrip_is_clamped(
    ipoc: str, ak: tuple[float, ...], stop: bool, outs: tuple[bool]
) -> None:
    """An answer always parses back within AXISCORR, with its Stop flag and outputs."""
    lo, hi = (-5.0,) * 6, (5.0,) * 6
    enc = SenEncoder("ImFree", lo, hi, ("SpindleOn",), send_stop=True)
    sen = parse_sen(enc.encode(ipoc, ak, stop, [int(o) for o in outs]), ("SpindleOn",))
    assert sen.ipoc == ipoc
    assert sen.stop is stop
    assert sen.outputs == {"SpindleOn": int(outs[0])}
    assert all(-5.0 <= a <= 5.0 for a in sen.ak_deg)


class _Sock:
    """Stands in for the UDP socket: a rejected datagram must never be answered."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def sendto(self, data: bytes, addr: Any) -> int:
        self.sent.append(bytes(data))
        return len(data)


_OWNER_ENDS: list[Any] = []


def _responder() -> _Responder:
    cfg = loopback_rsi_config("fuzz", 5.0)
    block = SharedBlock(RawArray("q", N_INT), RawArray("d", N_FLOAT),
                        RawArray("q", LATENCY_CAPACITY))  # fmt: skip
    owner_cmd, cmd = mp.Pipe()
    evt, owner_evt = mp.Pipe()
    _OWNER_ENDS.extend((owner_cmd, owner_evt))  # the owner's ends stay open
    return _Responder(cfg, block, cmd, evt)


def _state(r: _Responder) -> tuple[Any, ...]:
    return (r.connected, r.faulted, r.last_ipoc, r.last_ipoc_int, r.last_valid_ns,
            list(r.q_meas), list(r.ak_deg), r.q_cmd.tolist(), r.q0.tolist(),
            [list(w) for w in r.waypoints], r.wp_index, r.stopping, r.closing_left)  # fmt: skip


RESPONDER = _responder()


@given(st.one_of(mutated(), st.binary(max_size=200)))
def test_a_rejected_datagram_changes_no_state(data: bytes) -> None:
    """A datagram the codec rejects is counted and dropped: the responder's state (pose,
    IPOC, corrections, motion) is as before and nothing is sent."""
    try:
        ok = parse_rob(data) is not None
    except DriverProtocolError:
        ok = False
    if ok:
        return
    r = RESPONDER
    before = _state(r)
    dropped_before = int(np.sum(r.counts))
    r.view[: len(data)] = data
    sock = _Sock()
    r.on_datagram(len(data), "127.0.0.1", ("127.0.0.1", 1), sock, 0, 0)  # type: ignore[arg-type]
    assert _state(r) == before
    assert sock.sent == []
    assert int(np.sum(r.counts)) == dropped_before + 1


def test_the_responder_fixture_answers_a_valid_datagram() -> None:
    """The harness above can tell: a valid datagram does change the state and is answered."""
    r = _responder()
    before = _state(r)
    r.view[: len(ROB)] = ROB
    sock = _Sock()
    r.on_datagram(len(ROB), "127.0.0.1", ("127.0.0.1", 1), sock, 1, 0)  # type: ignore[arg-type]
    assert _state(r) != before
    assert len(sock.sent) == 1
