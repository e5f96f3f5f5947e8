"""Fuzz: random and mutated serial frames into the master- and slave-side Modbus parsers."""

from __future__ import annotations

import random
from collections.abc import Callable

from common.errors import DriverError, DriverProtocolError
from drivers.gripper.config import SerialLineConfig
from drivers.gripper.framing import (
    READ_HOLDING_REGISTERS,
    READ_INPUT_REGISTERS,
    WRITE_MULTIPLE_REGISTERS,
    WRITE_SINGLE_REGISTER,
    Request,
    Response,
    decode_request,
    decode_response,
    encode_request,
    encode_response,
    request_frame_length,
    response_frame_length,
    with_crc,
)
from drivers.gripper.modbus_rtu import ModbusRtuClient
from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
from drivers.sim.plants import KinematicJawPlant

N_FRAMES = 12_000
FUNCTIONS = (
    READ_HOLDING_REGISTERS,
    READ_INPUT_REGISTERS,
    WRITE_SINGLE_REGISTER,
    WRITE_MULTIPLE_REGISTERS,
)


def _request(rng: random.Random) -> Request:
    fn = rng.choice(FUNCTIONS)
    sid = rng.choice((9, 9, 9, 1, 0, rng.randrange(248)))
    addr = rng.choice((0x03E8, 0x07D0, 0x03E9, rng.randrange(0x10000)))
    if fn in (READ_HOLDING_REGISTERS, READ_INPUT_REGISTERS):
        return Request(sid, fn, addr, rng.choice((1, 3, rng.randrange(1, 126))))
    if fn == WRITE_SINGLE_REGISTER:
        return Request(sid, fn, addr, 1, (rng.randrange(0x10000),))
    n = rng.choice((3, rng.randrange(1, 124)))
    return Request(sid, fn, addr, n, tuple(rng.randrange(0x10000) for _ in range(n)))


def _response(rng: random.Random, req: Request) -> bytes:
    if rng.random() < 0.15:
        return encode_response(
            Response(req.slave_id, req.function, exception_code=rng.randrange(256))
        )
    if req.function in (READ_HOLDING_REGISTERS, READ_INPUT_REGISTERS):
        vals = tuple(rng.randrange(0x10000) for _ in range(req.count))
        return encode_response(Response(req.slave_id, req.function, vals, req.address, req.count))
    if req.function == WRITE_SINGLE_REGISTER:
        return encode_response(Response(req.slave_id, req.function, req.values, req.address, 1))
    return encode_response(Response(req.slave_id, req.function, (), req.address, req.count))


def _mutate(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    for _ in range(rng.randrange(1, 4)):
        op = rng.randrange(7)
        if op == 0 and b:
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            b.insert(rng.randrange(len(b) + 1), rng.randrange(256))
        elif op == 2 and b:
            del b[rng.randrange(len(b))]
        elif op == 3:
            b = b[: rng.randrange(len(b) + 1)]
        elif op == 4:
            b += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 8)))
        elif op == 5 and len(b) > 3:
            b = bytearray(with_crc(bytes(b[:-2])))  # valid CRC over mutated content
        elif op == 6 and len(b) > 2:
            b[2] = rng.randrange(256)  # byte count / address high byte
    return bytes(b)


def _frames(rng: random.Random, make: Callable[[], bytes]) -> list[bytes]:
    out = []
    for i in range(N_FRAMES):
        if i % 4 == 0:
            out.append(bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40))))
        elif i % 4 == 1:
            out.append(make())  # valid
        else:
            out.append(_mutate(rng, make()))
    return out


def _master_parse(data: bytes, req: Request) -> Response | None:
    """The client's read loop without the port: length from the header, then decode."""
    buf = b""
    for byte in data:
        need = response_frame_length(buf, req)
        if need is not None and len(buf) >= need:
            break
        buf += bytes((byte,))
    need = response_frame_length(buf, req)
    if need is None or len(buf) < need:
        return None  # the client would time out here
    return decode_response(buf[:need], req)


def test_master_side_response_parsing_survives_fuzz() -> None:
    """12,000 random/mutated responses parse or raise DriverProtocolError, nothing else."""
    rng = random.Random(1)
    pairs = []
    for _ in range(N_FRAMES):
        req = _request(rng)
        kind = rng.randrange(4)
        if kind == 0:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        elif kind == 1:
            data = _response(rng, req)
        else:
            data = _mutate(rng, _response(rng, req))
        pairs.append((req, data, kind))
    parsed = rejected = valid_ok = 0
    for req, data, kind in pairs:
        try:
            resp = _master_parse(data, req)
        except DriverProtocolError as exc:
            carried = exc.data
            rejected += 1
            assert isinstance(carried, bytes)
            assert kind != 1, f"valid response rejected: {data.hex()}"
            continue
        if resp is not None:
            parsed += 1
            assert resp.slave_id == req.slave_id
            if kind == 1:
                valid_ok += 1
                assert (
                    resp.is_exception
                    or req.function != READ_INPUT_REGISTERS
                    or (len(resp.values) == req.count)
                )
    assert parsed + rejected > N_FRAMES // 2
    assert valid_ok > N_FRAMES // 5
    assert rejected > N_FRAMES // 5


def test_slave_side_request_parsing_survives_fuzz() -> None:
    """12,000 random/mutated requests into the parsers and the emulator's stream never escape."""
    rng = random.Random(2)
    frames = _frames(rng, lambda: encode_request(_request(rng)))
    decoded = 0
    for frame in frames:
        try:
            need = request_frame_length(frame)
            if need is not None and len(frame) >= need:
                decode_request(frame[:need])
                decoded += 1
        except DriverProtocolError:
            pass
    assert decoded > N_FRAMES // 5
    plant = KinematicJawPlant(0.05, 0.01, 0.12)
    emu = GripperEmulator(
        [EmulatedAxis(9, plant), EmulatedAxis(1, KinematicJawPlant(0.5, 0.2, 1.0))]
    )
    now_s = 0.0
    answers = 0
    for frame in frames:
        # Sometimes split a frame, sometimes leave a silent gap that ends it.
        cut = rng.randrange(len(frame) + 1)
        for part, gap_s in ((frame[:cut], rng.choice((0.0001, 0.0001, 0.01))), (frame[cut:], 0.0)):
            for reply in emu.feed(part, now_s):
                answers += 1
                assert reply[0] in (9, 1)
            now_s += gap_s
        now_s += rng.choice((0.0001, 0.01, 0.01))  # usually the master waits for an answer
        if rng.random() < 0.3:
            for reply in emu.feed(b"", now_s):  # an idle tick of the emulator thread
                answers += 1
                assert reply[0] in (9, 1)
        plant.advance(0.001)
    assert answers > N_FRAMES // 10
    assert emu.requests_handled > N_FRAMES // 10
    assert emu.frames_dropped > 0


class _ReplayPort:
    """A serial port stand-in that answers each write with the next canned byte string."""

    def __init__(self, answers: list[bytes]) -> None:
        self._answers = answers
        self._pending = b""

    def reset_input_buffer(self) -> None:
        self._pending = b""

    def write(self, data: bytes) -> int:
        self._pending = self._answers.pop() if self._answers else b""
        return len(data)

    def flush(self) -> None:
        pass

    def read(self, n: int) -> bytes:
        out, self._pending = self._pending[:n], self._pending[n:]
        return out

    def close(self) -> None:
        pass


def test_client_raises_only_driver_errors_on_mutated_answers() -> None:
    """The real client fed 400 mutated answers returns or raises DriverError subclasses only."""
    rng = random.Random(3)
    req = Request(9, READ_INPUT_REGISTERS, 0x07D0, 3)
    answers = [_mutate(rng, _response(rng, req)) for _ in range(400)]
    port = _ReplayPort(list(answers))
    line = SerialLineConfig(port="/dev/fuzz", timeout_s=0.002, retries=0)
    client = ModbusRtuClient(line, serial_factory=lambda **_: port)
    client.open()
    outcomes: dict[str, int] = {}
    for _ in answers:
        try:
            client.transact(req)
            name = "ok"
        except DriverError as exc:
            name = type(exc).__name__
        outcomes[name] = outcomes.get(name, 0) + 1
    assert sum(outcomes.values()) == 400
    assert outcomes.get("DriverProtocolError", 0) > 0
    assert outcomes.get("DriverTimeout", 0) > 0
