"""The RSI emergency halt (``halt_now``) against the real responder over UDP.

A hand-driven robot socket sends one ``<Rob>`` at a time, so the answer to the first
datagram sent after ``halt_now()`` returned is exactly the first answer after the
request; the emulator-backed test shows the plant itself holding still and moving again
after ``release_halt()`` (what the operator's reset calls).
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from rsiconfig import loopback_rsi_config

from drivers.base import HALT_DETAIL, HALT_LATCHED_DETAIL, JointPath, MotionOutcome, MotionResult
from drivers.kuka_rsi import KukaRsiDriver, RsiConfig
from drivers.kuka_rsi.protocol import RobEncoder, SenFrame, parse_sen
from drivers.sim.plants import KinematicJointPlant
from drivers.sim.rsi_emulator import RsiEmulator, axiscorr_ok, emulator_config_for

Q0 = (0.1, -math.pi / 2, math.pi / 2, 0.0, math.pi / 4, -0.2)
LIMIT_DEG = 15.0
MAX_CYCLES = 20_000  # bound on any hand-driven wait (80 s of robot time at 4 ms)


def _config(**kw: Any) -> RsiConfig:
    # The hand-driven robot may pause between datagrams on a loaded machine: no silence
    # fault within 10 s.
    return loopback_rsi_config("kuka_handling", LIMIT_DEG, silent_cycles_fault=2500, **kw)


def _offset(deg: float) -> tuple[float, ...]:
    return tuple(q + math.radians(deg) for q in Q0)


class _HandRobot:
    """The robot side by hand: each ``cycle()`` sends one ``<Rob>`` (AIPos where the last
    correction put the arm) and returns the answer with its IPOC."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)
        self.addr = ("127.0.0.1", port)
        self.enc = RobEncoder()
        self.q0_deg = [math.degrees(v) for v in Q0]
        self.ipoc = 1000
        self.ak_deg: tuple[float, ...] = (0.0,) * 6

    def cycle(self) -> SenFrame:
        """One robot cycle: send, then read answers until the one with this IPOC."""
        self.ipoc += 4
        aipos = [q + a for q, a in zip(self.q0_deg, self.ak_deg, strict=True)]
        self.sock.sendto(self.enc.encode(str(self.ipoc), aipos), self.addr)
        while True:
            sen = parse_sen(self.sock.recv(65536))
            if sen.ipoc == str(self.ipoc):
                self.ak_deg = sen.ak_deg
                return sen

    def cycle_until(self, done: Callable[[list[SenFrame]], bool]) -> list[SenFrame]:
        """Cycle until ``done(answers so far)``; every answer, oldest first."""
        out: list[SenFrame] = []
        for _ in range(MAX_CYCLES):
            out.append(self.cycle())
            if done(out):
                return out
        raise AssertionError("the condition never held")

    def close(self) -> None:
        """Release the socket."""
        self.sock.close()


class _Move:
    """``move_path`` on its own thread."""

    def __init__(self, drv: KukaRsiDriver, path: JointPath) -> None:
        self.result: list[MotionResult] = []
        self.thread = threading.Thread(
            target=lambda: self.result.append(drv.move_path(path, timeout_s=60.0)), daemon=True
        )
        self.thread.start()

    def done(self, _: object = None) -> bool:
        """True once ``move_path`` returned."""
        return not self.thread.is_alive()


@pytest.fixture
def hand() -> Iterator[tuple[KukaRsiDriver, _HandRobot]]:
    """A connected driver and the hand-driven robot it answers."""
    cfg = _config()
    drv = KukaRsiDriver(cfg)
    robot = _HandRobot(drv.listen(timeout_s=20.0))
    robot.cycle()
    drv.connect(timeout_s=10.0)
    yield drv, robot
    robot.close()
    drv.close()


def _moving(answers: list[SenFrame]) -> bool:
    """The last two answers differ (the setpoint moves) and A1 is 2 deg out."""
    return (
        len(answers) >= 2
        and answers[-1].ak_deg != answers[-2].ak_deg
        and answers[-1].ak_deg[0] > 2.0
    )


def test_first_answer_after_halt_repeats_the_last_correction(
    hand: tuple[KukaRsiDriver, _HandRobot],
) -> None:
    """The first <Sen> after halt_now() repeats the previous AK on every axis (zero
    commanded velocity, not AK=0, which would send the arm back to the start pose), with
    Stop=0 (RSI stays on); the AK holds there and the motion ends STOPPED / halt_now."""
    drv, robot = hand
    move = _Move(drv, JointPath((_offset(12.0),), max_speed_scale=0.5))
    before = robot.cycle_until(_moving)[-1]
    drv.halt_now()
    first = robot.cycle()
    assert first.ak_deg == before.ak_deg
    assert all(a > 2.0 for a in first.ak_deg)  # held out there, not at the start pose
    assert first.stop is False
    held = [robot.cycle() for _ in range(25)]
    assert all(s.ak_deg == before.ak_deg for s in held)
    robot.cycle_until(move.done)
    (result,) = move.result
    assert result.outcome is MotionOutcome.STOPPED
    assert result.detail == HALT_DETAIL


def test_halt_latches_until_release_then_moves_from_rest(
    hand: tuple[KukaRsiDriver, _HandRobot],
) -> None:
    """After a halt every move ends STOPPED at once and nothing moves; after
    release_halt() a move starts from the held pose at rest (no jump) and finishes."""
    drv, robot = hand
    move = _Move(drv, JointPath((_offset(12.0),), max_speed_scale=0.5))
    robot.cycle_until(_moving)
    drv.halt_now()
    robot.cycle_until(move.done)
    held_deg = robot.ak_deg
    refused = drv.move_path(JointPath((_offset(-5.0),)), timeout_s=10.0)
    assert refused.outcome is MotionOutcome.STOPPED
    assert refused.detail == HALT_LATCHED_DETAIL
    assert all(robot.cycle().ak_deg == held_deg for _ in range(25))

    drv.release_halt()
    back = _Move(drv, JointPath((_offset(-5.0),)))
    answers = robot.cycle_until(back.done)
    (result,) = back.result
    assert result.outcome is MotionOutcome.FINISHED, result.detail
    ak = np.array([held_deg] + [s.ak_deg for s in answers])
    steps = np.abs(np.diff(ak, axis=0)).max(axis=1)
    first_step = steps[np.flatnonzero(steps)[0]]
    # From rest ruckig's first cycle moves j·t³/6 = 6.4e-5 deg; had the halt kept the old
    # velocity (about 40 deg/s) it would move 0.16 deg in that cycle.
    assert first_step < 1e-2
    cfg = drv.config
    assert steps.max() <= max(cfg.max_velocity_deg_s) * cfg.cycle_s + 1e-5
    assert np.allclose(ak[-1], [-5.0] * 6, atol=1e-5)


def test_halt_mid_move_holds_the_plant_and_a_released_arm_moves_again() -> None:
    """Against the emulator: the halted plant stands where its last correction left it,
    RSI stays on, a move while halted leaves it there, and after release_halt() the arm
    moves back; no AK outside AXISCORR was ever sent."""
    cfg = _config()
    drv = KukaRsiDriver(cfg)
    plant = KinematicJointPlant(Q0)
    emu = RsiEmulator(emulator_config_for(cfg, drv.listen(timeout_s=20.0), late_limit=250), plant)
    emu.start()
    try:
        drv.connect(timeout_s=10.0)
        move = _Move(drv, JointPath((_offset(-14.0),), max_speed_scale=0.3))
        for _ in range(MAX_CYCLES):
            if plant.joint_positions_rad()[0] < Q0[0] - math.radians(2.0) or move.done():
                break
            time.sleep(0.004)
        drv.halt_now()
        move.thread.join(30.0)
        (result,) = move.result
        assert result.outcome is MotionOutcome.STOPPED
        assert result.detail == HALT_DETAIL
        q = plant.joint_positions_rad()
        assert not np.allclose(q, Q0, atol=1e-3)
        assert not np.allclose(q, _offset(-14.0), atol=1e-3)
        time.sleep(0.1)
        assert np.array_equal(plant.joint_positions_rad(), q)
        assert drv.move_path(JointPath((Q0,)), timeout_s=10.0).detail == HALT_LATCHED_DETAIL
        time.sleep(0.1)
        assert np.array_equal(plant.joint_positions_rad(), q)
        assert emu.running
        drv.release_halt()
        again = drv.move_path(JointPath((Q0,)), timeout_s=30.0)
        assert again.ok, again.detail
        assert np.allclose(plant.joint_positions_rad(), Q0, atol=1e-4)
    finally:
        drv.close()
        emu.stop()
    assert emu.stats().axiscorr_violations == 0
    assert axiscorr_ok(emu.corrections_deg(), cfg.axiscorr_min_deg, cfg.axiscorr_max_deg)
