"""The RSI robot emulator against a hand-rolled sensor socket: cycle, AK, Delay, stops."""

from __future__ import annotations

import itertools
import math
import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest

from drivers.kuka_rsi.protocol import RobFrame, SenEncoder, parse_rob
from drivers.sim.plants import KinematicJointPlant
from drivers.sim.rsi_emulator import RsiEmulator, RsiEmulatorConfig, axiscorr_ok

Q0 = (0.2, -1.2, 1.4, 0.0, 0.6, 0.1)
LO, HI = (-10.0,) * 6, (10.0,) * 6


@pytest.fixture
def sensor() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    yield s
    s.close()


def _emulator(sensor: socket.socket, **kw: object) -> tuple[RsiEmulator, KinematicJointPlant]:
    plant = KinematicJointPlant(Q0)
    cfg = RsiEmulatorConfig("127.0.0.1", sensor.getsockname()[1], LO, HI, **kw)  # type: ignore[arg-type]
    return RsiEmulator(cfg, plant), plant


def _answer_until_stopped(emu: RsiEmulator, sensor: socket.socket, answer: bytes) -> None:
    """Answer every cycle with ``answer`` (IPOC patched in) until RSI stops."""
    sensor.settimeout(0.2)
    for _ in range(500):
        try:
            data, addr = sensor.recvfrom(65536)
        except TimeoutError:
            if not emu.running:
                return
            continue
        frame = parse_rob(data)
        assert frame is not None
        sensor.sendto(
            answer.replace(b"<IPOC>0</IPOC>", f"<IPOC>{frame.ipoc}</IPOC>".encode()), addr
        )
    raise AssertionError("RSI did not stop")


def _recv(sensor: socket.socket) -> tuple[RobFrame, tuple[str, int]]:
    data, addr = sensor.recvfrom(65536)
    frame = parse_rob(data)
    assert frame is not None
    return frame, addr


def test_corrections_move_the_plant_from_the_start_pose(sensor: socket.socket) -> None:
    """Answering AK moves the plant to start + AK; IPOC advances by the cycle in ms."""
    emu, plant = _emulator(sensor)
    enc = SenEncoder("ImFree", LO, HI)
    emu.start()
    try:
        frames = []
        for i in range(20):
            frame, addr = _recv(sensor)
            frames.append(frame)
            ak = min(0.5 * i, 5.0)  # the last ten repeat: one of them is surely in time
            sensor.sendto(enc.encode(frame.ipoc, (ak,) + (0.0,) * 5, False), addr)
        _recv(sensor)
        ipocs = [int(f.ipoc) for f in frames]
        assert all(b - a >= 4 and (b - a) % 4 == 0 for a, b in itertools.pairwise(ipocs))
        assert np.allclose(np.radians(frames[0].aipos_deg), Q0, atol=1e-6)
        q = plant.joint_positions_rad()
        assert math.isclose(q[0], Q0[0] + math.radians(5.0), abs_tol=1e-9)
        assert np.allclose(q[1:], Q0[1:])
    finally:
        emu.stop()
    stats = emu.stats()
    assert stats.axiscorr_violations == 0
    assert axiscorr_ok(emu.corrections_deg(), LO, HI)
    assert stats.jitter_max_us >= stats.jitter_p99_us >= stats.jitter_p50_us >= 0.0
    assert stats.stop_reason == "stopped"


def _answer_ramp(emu: RsiEmulator, sensor: socket.socket, n: int) -> None:
    """Answer ``n`` cycles with A1 = 0.1·i deg and wait until the robot has read them all."""
    enc = SenEncoder("ImFree", LO, HI)
    for i in range(n):
        frame, addr = _recv(sensor)
        sensor.sendto(enc.encode(frame.ipoc, (0.1 * i,) + (0.0,) * 5, False), addr)
    end = time.monotonic() + 5.0
    while emu.stats().corrections_received < n and time.monotonic() < end:
        _recv(sensor)


def test_each_correction_carries_the_monotonic_time_it_was_read(sensor: socket.socket) -> None:
    """Every received AK is stamped on time.monotonic_ns, in order, within the run."""
    emu, _ = _emulator(sensor, late_limit=1000)
    t0_ns = time.monotonic_ns()
    emu.start()
    try:
        _answer_ramp(emu, sensor, 10)
    finally:
        emu.stop()
    t1_ns = time.monotonic_ns()
    ak, t_ns = emu.corrections_deg(), emu.correction_times_ns()
    assert t_ns.shape == (10,)
    np.testing.assert_allclose(ak[:, 0], 0.1 * np.arange(10), atol=1e-6)
    assert np.all(np.diff(t_ns) >= 0)
    assert t0_ns <= t_ns[0] <= t_ns[-1] <= t1_ns


def test_records_past_capacity_keep_the_newest_with_their_times(sensor: socket.socket) -> None:
    """With a ring of 4 records, the last four AKs remain, oldest first, times in order."""
    emu, _ = _emulator(sensor, late_limit=1000, record_capacity=4)
    emu.start()
    try:
        _answer_ramp(emu, sensor, 10)
    finally:
        emu.stop()
    ak, t_ns = emu.corrections_deg(), emu.correction_times_ns()
    np.testing.assert_allclose(ak[:, 0], [0.6, 0.7, 0.8, 0.9], atol=1e-6)
    assert t_ns.shape == (4,)
    assert np.all(np.diff(t_ns) >= 0)


def test_missing_answers_count_into_delay_and_hit_the_late_limit(sensor: socket.socket) -> None:
    """Unanswered cycles count into Delay; late_limit of them in a row stop RSI."""
    emu, plant = _emulator(sensor, late_limit=5)
    emu.start()
    try:
        delays = [_recv(sensor)[0].delay_count for _ in range(5)]
        assert emu.wait_stopped(5.0)
    finally:
        emu.stop()
    assert delays[0] == 0
    assert delays == sorted(delays)
    assert delays[-1] >= 3
    assert emu.stop_reason == "late_limit"
    assert emu.stats().late == 5
    assert np.allclose(plant.joint_positions_rad(), Q0)


def test_correction_outside_axiscorr_stops_rsi_without_moving(sensor: socket.socket) -> None:
    """An AK beyond the robot's AXISCORR limits stops RSI and is never applied."""
    emu, plant = _emulator(sensor)
    wide = SenEncoder("ImFree", (-50.0,) * 6, (50.0,) * 6)
    emu.start()
    try:
        _answer_until_stopped(emu, sensor, wide.encode("0", (0.0, 0.0, 12.0, 0.0, 0.0, 0.0), False))
        assert emu.wait_stopped(5.0)
    finally:
        emu.stop()
    assert emu.stop_reason == "axiscorr_exceeded"
    assert emu.stats().axiscorr_violations == 1
    assert np.allclose(plant.joint_positions_rad(), Q0)


def test_stop_element_ends_rsi(sensor: socket.socket) -> None:
    """An answer with Stop=1 is applied and then RSI stops."""
    emu, plant = _emulator(sensor)
    enc = SenEncoder("ImFree", LO, HI, send_stop=True)
    emu.start()
    try:
        _answer_until_stopped(emu, sensor, enc.encode("0", (0.0, 1.0, 0.0, 0.0, 0.0, 0.0), True))
        assert emu.wait_stopped(5.0)
    finally:
        emu.stop()
    assert emu.stop_reason == "stop_requested"
    assert math.isclose(plant.joint_positions_rad()[1], Q0[1] + math.radians(1.0), abs_tol=1e-9)


def test_stale_and_foreign_answers_are_not_applied(sensor: socket.socket) -> None:
    """An answer with another cycle's IPOC, or from another address, does not move the robot."""
    emu, plant = _emulator(sensor, late_limit=1000)
    enc = SenEncoder("ImFree", LO, HI)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    emu.start()
    try:
        other.bind(("127.0.0.2", 0))
        frame, addr = _recv(sensor)
        sensor.sendto(enc.encode("1", (5.0,) * 6, False), addr)
        other.sendto(enc.encode(frame.ipoc, (5.0,) * 6, False), addr)
        sensor.sendto(b"<Sen><AK A1='oops'/></Sen>", addr)
        _recv(sensor)
        _recv(sensor)
    finally:
        emu.stop()
        other.close()
    stats = emu.stats()
    assert stats.stale_answers == 1
    assert stats.foreign_answers == 1
    assert stats.malformed_answers == 1
    assert np.allclose(plant.joint_positions_rad(), Q0)


def test_config_rejects_impossible_values() -> None:
    """The emulator config refuses a non-positive cycle and short AXISCORR vectors."""
    with pytest.raises(ValueError, match="cycle_s"):
        RsiEmulatorConfig("127.0.0.1", 1, LO, HI, cycle_s=0.0)
    with pytest.raises(ValueError, match="six"):
        RsiEmulatorConfig("127.0.0.1", 1, (1.0,), HI)
