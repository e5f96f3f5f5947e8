"""Tests of the ARCS frame codec and JSON-RPC messages (drivers.aubo.protocol)."""

from __future__ import annotations

import json
import random
import struct

import pytest

from common.errors import DriverProtocolError
from drivers.aubo import protocol as p


def test_frame_layout_matches_the_sdk_capture() -> None:
    """A payload is framed as b'SOF', 0x01, big-endian payload length, payload."""
    payload = b'{"id":"a","jsonrpc":"2.0","method":"getRobotNames"}'
    frame = p.encode_frame(payload)
    assert frame[:4] == b"SOF\x01"
    assert struct.unpack(">I", frame[4:8])[0] == len(payload)
    assert frame[8:] == payload


def test_sdk_login_frame_parses() -> None:
    """The login frame recorded from pyaubo-sdk 0.24.1 parses into user, hash, version."""
    raw = (
        b"SOF\x01\x00\x00\x00c__login__\naubo\n"
        b"3353545435353664345433434443435463466335333566235443434253142434333426365553"
        b"\n0.24.0\n"
    )
    (payload,) = p.decode_frames(raw)
    msg = p.parse_message(payload)
    assert msg == p.LoginRequest("aubo", p.LOGIN_HASH_123456, "0.24.0")
    assert p.build_login("aubo", p.LOGIN_HASH_123456) == payload


def test_decoder_reassembles_frames_split_anywhere() -> None:
    """Frames fed one byte at a time come out whole and in order."""
    payloads = [
        p.build_request(f"id{i}", "rob1.RobotState.getJointPositions", None) for i in range(5)
    ]
    stream = b"".join(p.encode_frame(x) for x in payloads)
    decoder = p.FrameDecoder()
    out: list[bytes] = []
    for i in range(len(stream)):
        out += decoder.feed(stream[i : i + 1])
    assert out == payloads
    assert decoder.pending_bytes == 0


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        (b"XYZ\x01\x00\x00\x00\x02{}", "magic"),
        (b"SOF\x02\x00\x00\x00\x02{}", "type"),
        (b"SOF\x01\x00\x00\x00\x00", "length"),
        (b"SOF\x01\xff\xff\xff\xff", "length"),
        (b"GET / HTTP/1.1\r\n", "magic"),
    ],
)
def test_decoder_rejects_broken_headers_with_the_bytes(raw: bytes, reason: str) -> None:
    """Bad magic, type byte or length raise DriverProtocolError carrying the bytes."""
    with pytest.raises(DriverProtocolError, match=reason) as info:
        p.FrameDecoder().feed(raw)
    assert info.value.data == raw


def test_truncated_frame_is_an_error_for_decode_frames() -> None:
    """decode_frames refuses a buffer that ends inside a frame."""
    frame = p.encode_frame(b'{"jsonrpc":"2.0"}')
    with pytest.raises(DriverProtocolError, match="truncated"):
        p.decode_frames(frame[:-1])


def test_request_and_answers_round_trip() -> None:
    """Requests, results and errors built here parse back to the same values."""
    req = p.parse_message(p.build_request("x1", "rob1.MotionControl.stopJoint", {"acc": 3.0}))
    assert req == p.RpcRequest("x1", "rob1.MotionControl.stopJoint", {"acc": 3.0})
    ok = p.parse_response(p.build_result("x1", [0.1] * 6))
    assert ok.ok
    assert ok.result == [0.1] * 6
    err = p.parse_response(p.build_error("x1", p.RPC_METHOD_NOT_FOUND, "nope"))
    assert (err.ok, err.error_code, err.error_message) == (False, -32601, "nope")


@pytest.mark.parametrize(
    "payload",
    [
        b"not json",
        b"[1,2]",
        b'{"jsonrpc":"1.0","method":"a","id":"1"}',
        b'{"jsonrpc":"2.0","id":"1"}',
        b'{"jsonrpc":"2.0","method":"a","id":"1","params":[1]}',
        b'{"jsonrpc":"2.0","method":"a","id":true}',
        b"__login__\naubo\n",
        b"\xff\xfe",
    ],
)
def test_malformed_requests_raise(payload: bytes) -> None:
    """Payloads that are not a login frame or a JSON-RPC 2.0 request raise."""
    with pytest.raises(DriverProtocolError) as info:
        p.parse_message(payload)
    assert info.value.data == payload


@pytest.mark.parametrize(
    "payload",
    [
        b'{"jsonrpc":"2.0","id":"1"}',
        b'{"jsonrpc":"2.0","id":"1","error":{"code":5,"message":"x"}}',
        b'{"jsonrpc":"2.0","id":"1","error":"bad"}',
    ],
)
def test_malformed_answers_raise(payload: bytes) -> None:
    """Answers the SDK would reject (no result/error, code >= 0) raise here too."""
    with pytest.raises(DriverProtocolError):
        p.parse_response(payload)


def _mutate(rng: random.Random, frame: bytes) -> bytes:
    data = bytearray(frame)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(4)
        if op == 0 and data:
            data[rng.randrange(len(data))] = rng.randrange(256)
        elif op == 1 and data:
            del data[rng.randrange(len(data)) :]
        elif op == 2:
            pos = rng.randrange(len(data) + 1)
            data[pos:pos] = rng.randbytes(rng.randint(1, 8))
        else:
            data[4:8] = struct.pack(">I", rng.choice([0, 1, len(data), 2**31, 2**32 - 1]))
    return bytes(data)


def test_fuzz_codec_with_random_and_mutated_frames() -> None:
    """12,000 random and mutated frames either decode and parse or raise DriverProtocolError."""
    rng = random.Random(20261212)
    methods = [
        "rob1.MotionControl.moveJoint",
        "getRobotNames",
        "rob1.IoControl.setStandardDigitalOutput",
    ]
    decoded = rejected = 0
    rejected_data: list[bytes] = []
    for i in range(12_000):
        params = {"q": [rng.uniform(-3, 3) for _ in range(6)], "a": 1.0} if i % 2 else None
        good = p.encode_frame(p.build_request(f"id-{i}", rng.choice(methods), params))
        kind = i % 3
        if kind == 0:
            raw = _mutate(rng, good)
        elif kind == 1:
            raw = rng.randbytes(rng.randint(0, 64))
        else:
            raw = good + _mutate(rng, good)
        decoder = p.FrameDecoder(max_payload_bytes=4096)
        try:
            for payload in decoder.feed(raw):
                assert 0 < len(payload) <= 4096
                msg = p.parse_message(payload)
                assert isinstance(msg, p.LoginRequest | p.RpcRequest)
                decoded += 1
        except DriverProtocolError as exc:
            rejected_data.append(exc.data)
            rejected += 1
    assert decoded > 1000
    assert rejected > 1000
    assert all(isinstance(d, bytes) and d for d in rejected_data)


def test_fuzz_well_formed_frames_round_trip() -> None:
    """Random well-formed requests survive encode, split feeding and parse unchanged."""
    rng = random.Random(7)
    decoder = p.FrameDecoder()
    sent: list[dict[str, object]] = []
    stream = bytearray()
    for i in range(2000):
        msg = {
            "id": f"r{i}",
            "jsonrpc": "2.0",
            "method": f"m{rng.randrange(100)}",
            "params": {"v": rng.random(), "s": "é" * rng.randrange(5)},
        }
        sent.append(msg)
        stream += p.encode_frame(json.dumps(msg).encode())
    got: list[p.LoginRequest | p.RpcRequest] = []
    pos = 0
    while pos < len(stream):
        step = rng.randint(1, 300)
        got += [p.parse_message(x) for x in decoder.feed(bytes(stream[pos : pos + step]))]
        pos += step
    assert [(g.id, g.method, g.params) for g in got if isinstance(g, p.RpcRequest)] == [
        (m["id"], m["method"], m["params"]) for m in sent
    ]
