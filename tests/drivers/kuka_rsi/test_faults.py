"""The RSI driver under broken traffic: each fault is ignored-and-counted or a fault event.

The robot emulator's ``datagram_filter`` loses, delays, duplicates, reorders, corrupts
and inflates what the robot sends; a second loopback address plays a foreign host. In
every test the emulator (and any extra socket) checks every ``<Sen>`` it received
against the AXISCORR limits, and the motion still ends as documented.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest
from rsiconfig import loopback_rsi_config

from drivers.base import JointPath, MotionOutcome
from drivers.kuka_rsi import KukaRsiDriver, RsiConfig
from drivers.kuka_rsi.protocol import RobEncoder, parse_sen
from drivers.sim.plants import KinematicJointPlant
from drivers.sim.rsi_emulator import RsiEmulator, axiscorr_ok, emulator_config_for

Q0 = (0.0, -math.pi / 2, math.pi / 2, 0.0, 0.5, 0.0)
LIMIT_DEG = 12.0
TARGET = tuple(q + math.radians(9.0) for q in Q0)
Filter = Callable[[int, bytes], Sequence[bytes]]


def _config(**kw: Any) -> RsiConfig:
    return loopback_rsi_config("kuka_milling", LIMIT_DEG, **kw)


class Rig:
    """A driver, an emulated robot with a datagram filter, and the faults reported."""

    def __init__(self, flt: Filter | None, **cfg_kw: Any) -> None:
        self.cfg = _config(**cfg_kw)
        self.faults: list[tuple[str, str]] = []
        self.drv = KukaRsiDriver(self.cfg, on_fault=lambda c, d: self.faults.append((c, d)))
        port = self.drv.listen(timeout_s=20.0)
        self.plant = KinematicJointPlant(Q0)
        self.emu = RsiEmulator(
            emulator_config_for(self.cfg, port, late_limit=250), self.plant, datagram_filter=flt
        )
        self.emu.start()
        self.drv.connect(timeout_s=10.0)

    def move(self) -> Any:
        return self.drv.move_path(JointPath((TARGET,)), timeout_s=20.0)

    def finish(self) -> None:
        self.drv.close()
        self.emu.stop()
        stats = self.emu.stats()
        ak = self.emu.corrections_deg()
        assert stats.axiscorr_violations == 0
        assert len(ak) == stats.corrections_received
        assert axiscorr_ok(ak, self.cfg.axiscorr_min_deg, self.cfg.axiscorr_max_deg)


def _reached(rig: Rig) -> bool:
    return bool(np.allclose(rig.plant.joint_positions_rad(), TARGET, atol=1e-4))


def test_packet_loss_is_tolerated() -> None:
    """Losing every 4th robot datagram still finishes the move; the robot counts them late."""
    rig = Rig(lambda k, d: [] if k % 4 == 3 else [d])
    try:
        assert rig.move().ok
        assert _reached(rig)
        stats = rig.emu.stats()
        assert stats.late >= stats.cycles_sent // 4 - 1
        assert rig.drv.stats().robot_delay > 0
        assert rig.faults == []
    finally:
        rig.finish()


def test_delayed_packets_are_answered_and_counted_late_by_the_robot() -> None:
    """A datagram held back past the cycle is answered late; the robot counts it, RSI goes on."""

    def delay(k: int, d: bytes) -> list[bytes]:
        if k % 10 == 5:
            time.sleep(0.0045)
        return [d]

    rig = Rig(delay)
    try:
        assert rig.move().ok
        assert _reached(rig)
        stats = rig.emu.stats()
        assert stats.late >= 3
        assert stats.stale_answers >= 1
        assert rig.emu.running
    finally:
        rig.finish()


def test_duplicated_ipoc_is_answered_once() -> None:
    """Every datagram sent twice: the copy is dropped and counted, each IPOC answered once."""
    rig = Rig(lambda k, d: [d, d])
    try:
        assert rig.move().ok
        stats = rig.drv.stats()
        # Each extra copy is dropped: as a duplicate, or, when the responder ran late
        # and the copy was already waiting, the first copy as stale and the copy taken.
        assert stats.duplicate + stats.stale_skipped >= stats.packets - 2
        assert stats.answered == stats.packets
        assert rig.emu.stats().corrections_received <= rig.emu.stats().cycles_sent + 2
    finally:
        rig.finish()


def test_out_of_order_ipoc_is_dropped() -> None:
    """An older IPOC arriving after a newer one is dropped and counted, never answered."""
    previous: list[bytes] = [b""]

    def reorder(k: int, d: bytes) -> list[bytes]:
        out = [d, previous[0]] if k % 5 == 0 and previous[0] else [d]
        previous[0] = d
        return out

    rig = Rig(reorder)
    try:
        assert rig.move().ok
        assert _reached(rig)
        stats = rig.drv.stats()
        assert stats.out_of_order >= 3
        assert stats.answered == stats.packets
    finally:
        rig.finish()


BAD = [
    b"<Rob Type='KUKA'><AIPos A1='1'",
    b'<!DOCTYPE l [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;">]><Rob>&b;</Rob>',
    b"<Rob><AIPos A1='x' A2='0' A3='0' A4='0' A5='0' A6='0'/><IPOC>1</IPOC></Rob>",
    b"\x00\xff\xfe garbage",
    b"<Sen Type='ImFree'><IPOC>1</IPOC></Sen>",
]


def test_malformed_xml_is_dropped_and_counted() -> None:
    """Malformed datagrams (truncated, DTD bomb, bad numbers, junk) are counted, not answered."""
    rig = Rig(lambda k, d: [BAD[k % len(BAD)], d] if k % 3 == 0 else [d])
    try:
        assert rig.move().ok
        assert _reached(rig)
        stats = rig.drv.stats()
        assert stats.malformed >= 5
        assert stats.answered == stats.packets
        assert rig.emu.stats().malformed_answers == 0
    finally:
        rig.finish()


def test_oversize_datagram_is_dropped_and_counted() -> None:
    """A datagram above max_datagram_bytes is dropped unparsed and counted."""
    rig = Rig(lambda k, d: [d[:-6] + b" " * 6000 + b"</Rob>"] if k % 7 == 0 else [d])
    try:
        assert rig.move().ok
        assert _reached(rig)
        assert rig.drv.stats().oversize >= 3
    finally:
        rig.finish()


def test_foreign_address_is_ignored() -> None:
    """Datagrams from 127.0.0.2 are dropped and counted; the foreign host gets no answer."""
    rig = Rig(None)
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        foreign.bind(("127.0.0.2", 0))
        foreign.settimeout(0.02)
        port = rig.drv.port
        assert port is not None
        enc = RobEncoder()
        got: list[bytes] = []
        for i in range(20):
            wild = enc.encode(str(10**9 + i), (90.0, 0, 0, 0, 0, 0))
            foreign.sendto(wild, ("127.0.0.1", port))
            with contextlib.suppress(TimeoutError):
                got.append(foreign.recv(65536))
        assert rig.move().ok
        assert got == []
        assert rig.drv.stats().foreign == 20
        assert np.allclose(rig.drv.joint_positions_rad(), TARGET, atol=1e-4)
    finally:
        foreign.close()
        rig.finish()


def test_robot_falling_silent_is_a_fault() -> None:
    """No datagram for silent_cycles_fault cycles: on_fault(robot_silent) and a FAULT result."""
    silent_from: list[float] = []

    def fall_silent(k: int, d: bytes) -> list[bytes]:
        if k < 60:
            return [d]
        if not silent_from:
            silent_from.append(time.monotonic())
        return []

    rig = Rig(fall_silent, silent_cycles_fault=20)
    try:
        result = rig.drv.move_path(JointPath((TARGET,), max_speed_scale=0.2), timeout_s=20.0)
        assert result.outcome is MotionOutcome.FAULT
        assert "robot_silent" in result.detail
        assert [c for c, _ in rig.faults] == ["robot_silent"]
        status = rig.drv.status()
        assert status.connected
        assert not status.enabled
        assert "robot_silent" in status.fault
        again = rig.move()
        assert again.outcome is MotionOutcome.FAULT
    finally:
        rig.finish()


def test_responder_death_is_a_fault() -> None:
    """A killed responder process is reported as responder_died, and moves end FAULT."""
    rig = Rig(None)
    try:
        pid = rig.drv.responder_pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 10.0
        while not rig.faults and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [c for c, _ in rig.faults] == ["responder_died"]
        assert rig.move().outcome is MotionOutcome.FAULT
    finally:
        rig.finish()


@pytest.mark.parametrize("cycle_s", [0.012])
def test_slow_cycle_and_raw_sensor_view(cycle_s: float) -> None:
    """At 12 ms a raw robot socket: empty first frame dropped, each IPOC echoed, AK in limits."""
    cfg = _config(cycle_s=cycle_s)
    drv = KukaRsiDriver(cfg)
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = drv.listen(timeout_s=20.0)
        robot.bind(("127.0.0.1", 0))
        robot.settimeout(1.0)
        enc = RobEncoder()
        q0_deg = [math.degrees(v) for v in Q0]
        robot.sendto(b'<Rob Type="KUKA"/>', ("127.0.0.1", port))  # the empty first frame
        robot.sendto(enc.encode("100", q0_deg), ("127.0.0.1", port))
        first = parse_sen(robot.recv(65536))
        drv.connect(timeout_s=5.0)
        assert first.ipoc == "100"
        assert first.ak_deg == (0.0,) * 6
        answers = []
        for i in range(1, 30):
            robot.sendto(enc.encode(str(100 + 12 * i), q0_deg), ("127.0.0.1", port))
            answers.append(parse_sen(robot.recv(65536)))
        assert [a.ipoc for a in answers] == [str(100 + 12 * i) for i in range(1, 30)]
        assert drv.stats().empty == 1
        ak = np.array([a.ak_deg for a in answers])
        assert axiscorr_ok(ak, cfg.axiscorr_min_deg, cfg.axiscorr_max_deg)
    finally:
        robot.close()
        drv.close()


def _rx_queue_bytes(port: int) -> int | None:
    """Bytes waiting in the UDP socket bound to ``port`` (``/proc/net/udp``), None if unseen."""
    try:
        with open("/proc/net/udp", encoding="ascii") as f:
            lines = f.readlines()[1:]
    except OSError:
        return None
    for line in lines:
        fields = line.split()
        local_port = int(fields[1].rsplit(":", 1)[1], 16)
        if local_port == port:
            return int(fields[4].split(":")[1], 16)
    return None


def _wait_rx_queue_above(port: int, floor: int, timeout_s: float = 2.0) -> int:
    """Wait until the socket on ``port`` holds more than ``floor`` bytes; what it holds."""
    deadline = time.monotonic() + timeout_s
    while True:
        queued = _rx_queue_bytes(port)
        if queued is None:  # no /proc/net/udp to read: give the kernel a moment instead
            time.sleep(0.03)
            return floor + 1
        if queued > floor or time.monotonic() > deadline:
            return queued
        time.sleep(0.001)


def test_stalled_responder_answers_the_newest_datagram() -> None:
    """After a stall, a datagram whose cycle is over is skipped for the newer one queued."""
    cfg = _config()
    drv = KukaRsiDriver(cfg)
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = drv.listen(timeout_s=20.0)
        robot.bind(("127.0.0.1", 0))
        robot.settimeout(2.0)
        enc = RobEncoder()
        q0_deg = [math.degrees(v) for v in Q0]
        robot.sendto(enc.encode("100", q0_deg), ("127.0.0.1", port))
        assert parse_sen(robot.recv(65536)).ipoc == "100"
        drv.connect(timeout_s=5.0)
        pid = drv.responder_pid
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)
        try:
            robot.sendto(enc.encode("104", q0_deg), ("127.0.0.1", port))
            one_queued = _wait_rx_queue_above(port, 0)
            time.sleep(0.03)
            robot.sendto(enc.encode("108", q0_deg), ("127.0.0.1", port))
            # On a loaded machine the kernel may hand a loopback datagram to ksoftirqd,
            # so it reaches the socket after sendto returned: resume only once both wait.
            _wait_rx_queue_above(port, one_queued)
        finally:
            os.kill(pid, signal.SIGCONT)
        answer = parse_sen(robot.recv(65536))
        assert answer.ipoc == "108"
        assert axiscorr_ok(np.array([answer.ak_deg]), cfg.axiscorr_min_deg, cfg.axiscorr_max_deg)
        time.sleep(0.05)
        stats = drv.stats()
        assert stats.stale_skipped == 1
        assert stats.answered == 2
    finally:
        robot.close()
        drv.close()


_OWNER_SCRIPT = """
import math, sys, time
from drivers.kuka_rsi import KukaRsiDriver, RsiConfig
cfg = RsiConfig(name="owner", listen_host="127.0.0.1", listen_port=0, robot_host="127.0.0.1",
    cycle_s=0.004, sentype="ImFree", axiscorr_min_deg=(-12.0,) * 6, axiscorr_max_deg=(12.0,) * 6,
    max_velocity_deg_s=(90.0,) * 6, max_acceleration_deg_s2=(600.0,) * 6,
    max_jerk_deg_s3=(6000.0,) * 6, silent_cycles_fault=100)
if __name__ == "__main__":
    drv = KukaRsiDriver(cfg)
    print("PORT", drv.listen(timeout_s=30.0), flush=True)
    drv.connect(timeout_s=30.0)
    print("CONNECTED", flush=True)
    time.sleep(60)
"""


def _line_starting(stream: Any, prefix: str) -> str:
    for line in stream:  # the owner's log lines come first
        if line.startswith(prefix):
            return str(line.strip())
    raise AssertionError(f"owner never printed {prefix}")


def test_owner_death_ends_rsi_with_stop(tmp_path: Any) -> None:
    """When the owning process is killed, the responder answers Stop=1 and the robot ends RSI."""
    script = tmp_path / "owner.py"
    script.write_text(_OWNER_SCRIPT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    owner = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env
    )
    emu: RsiEmulator | None = None
    try:
        assert owner.stdout is not None
        port = int(_line_starting(owner.stdout, "PORT").split()[1])
        emu = RsiEmulator(
            emulator_config_for(_config(), port, late_limit=250), KinematicJointPlant(Q0)
        )
        emu.start()
        assert _line_starting(owner.stdout, "CONNECTED") == "CONNECTED"
        owner.kill()
        owner.wait(10.0)
        assert emu.wait_stopped(10.0)
        assert emu.stop_reason == "stop_requested"
    finally:
        owner.kill()
        owner.wait(10.0)
        if emu is not None:
            emu.stop()
            assert emu.stats().axiscorr_violations == 0


def test_fuzzed_traffic_never_crashes_the_responder() -> None:
    """Three mutated copies after every robot datagram: counted, never fatal, motion finishes."""
    rng = random.Random(7)
    tokens = [b"<", b">", b"/>", b'"', b"&", b"<!", b"nan", b"\x00", b"\xff", b"1e999"]

    def mutate(d: bytes) -> bytes:
        head, sep, tail = d.partition(b"<IPOC>")
        body = bytearray(head)
        for _ in range(rng.randint(1, 6)):
            pos = rng.randrange(len(body) + 1)
            op = rng.randrange(3)
            if op == 0:
                body[pos:pos] = rng.choice(tokens)
            elif op == 1:
                del body[pos : pos + rng.randint(1, 12)]
            else:
                body[min(pos, len(body) - 1)] = rng.randrange(256)
        return bytes(body) + sep + tail

    rig = Rig(lambda k, d: [d, mutate(d), mutate(d), mutate(d)])
    try:
        assert rig.move().ok
        assert _reached(rig)
        stats = rig.drv.stats()
        assert stats.malformed + stats.duplicate >= 3 * (stats.packets - 2)
        assert rig.faults == []
        assert rig.drv.status().enabled
    finally:
        rig.finish()
