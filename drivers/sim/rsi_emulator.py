"""A KUKA RSI robot on loopback: sends ``<Rob>`` every cycle, applies the ``<Sen>`` answers.

``RsiEmulator`` plays the robot side of Ethernet RSI for one KUKA, driving a
``JointPlant`` (the pybullet world's robot, or ``KinematicJointPlant`` alone):

- a UDP client that sends ``<Rob Type="KUKA">`` on an absolute-deadline grid
  (``t0 + k·cycle``, so sleep overshoot never accumulates into drift), with
  ``AIPos`` (measured), ``ASPos`` (start pose + AK), ``Delay`` and an ``IPOC`` that
  advances by the cycle in ms;
- expects the ``<Sen>`` answer with the same IPOC within one cycle of sending (judged
  by the kernel's arrival stamp); a missing or late answer counts into ``Delay``;
  ``late_limit`` of them in a row stop RSI;
- applies the absolute AK correction (start pose + AK) to the plant; stops RSI when a
  correction leaves the AXISCORR limits or when ``Stop`` is 1;
- records every ``<Sen>`` AK it receives (in time, late or duplicated) so tests can
  assert that nothing outside AXISCORR was ever sent, with the ``time.monotonic_ns`` it
  was read at (system-wide on Linux: the e-stop benchmark compares it with the time the
  operator's command left another process), and its send-period jitter.

It runs in its own thread (``start``/``stop``); ``run_emulator_process`` runs one in a
separate process for the benchmark. ``datagram_filter(k, data) -> datagrams`` lets a
test lose, duplicate, reorder, corrupt or delay what the robot sends in cycle ``k``.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.errors import DriverProtocolError
from drivers.kuka_rsi.config import RsiConfig
from drivers.kuka_rsi.protocol import RobEncoder, parse_sen
from drivers.kuka_rsi.udp import enable_rx_timestamps, recv_stamped
from drivers.sim.plants import JointPlant, KinematicJointPlant

DatagramFilter = Callable[[int, bytes], Sequence[bytes]]
ForwardKinematics = Callable[[NDArray[np.float64]], Sequence[float]]
_PR_SET_TIMERSLACK = 29


@dataclass(frozen=True)
class RsiEmulatorConfig:
    """The robot-side RSI context: where the PC is, cycle, AXISCORR, late-answer limit.

    ``late_limit``: consecutive cycles without an in-time answer after which RSI stops
    (``Delay`` reports the total count).
    """

    driver_host: str
    driver_port: int
    axiscorr_min_deg: tuple[float, ...]
    axiscorr_max_deg: tuple[float, ...]
    cycle_s: float = 0.004
    late_limit: int = 100
    local_host: str = "127.0.0.1"
    robot_type: str = "KUKA"
    output_names: tuple[str, ...] = ()
    ipoc_start: int = 1_000_000
    record_capacity: int = 1 << 17
    rt_priority: int = 0  # SCHED_FIFO priority for the robot thread if permitted (0: none)

    def __post_init__(self) -> None:
        """Reject impossible settings."""
        if self.cycle_s <= 0 or self.late_limit < 1 or self.record_capacity < 1:
            raise ValueError("cycle_s > 0, late_limit >= 1 and record_capacity >= 1 needed")
        if len(self.axiscorr_min_deg) != 6 or len(self.axiscorr_max_deg) != 6:
            raise ValueError("AXISCORR limits need six values each")


@dataclass(frozen=True)
class RsiEmulatorStats:
    """What the robot side saw; jitter is |send period - cycle| in µs."""

    cycles_sent: int
    answered: int
    late: int
    max_late_run: int
    stale_answers: int
    malformed_answers: int
    foreign_answers: int
    corrections_received: int
    axiscorr_violations: int
    overruns: int
    stop_reason: str
    jitter_p50_us: float
    jitter_p99_us: float
    jitter_max_us: float


def _set_thread_timer_slack_ns(slack_ns: int) -> None:
    """Tighten this thread's timer slack (Linux) so timed waits wake closer to deadline."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0)


class RsiEmulator:
    """One emulated KUKA RSI robot; construct, ``start()``, ``stop()``."""

    def __init__(
        self,
        config: RsiEmulatorConfig,
        plant: JointPlant,
        fk: ForwardKinematics | None = None,
        datagram_filter: DatagramFilter | None = None,
    ) -> None:
        self.config = config
        self._plant = plant
        self._fk = fk
        self._filter = datagram_filter
        self._enc = RobEncoder(config.robot_type)
        self._lo = np.asarray(config.axiscorr_min_deg, dtype=np.float64)
        self._hi = np.asarray(config.axiscorr_max_deg, dtype=np.float64)
        self._cycle_ns = round(config.cycle_s * 1e9)
        self._cycle_ms = max(1, round(config.cycle_s * 1000))
        self._stop_evt = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        cap = config.record_capacity
        self._ak_log = np.zeros((cap, 6))
        self._ak_ns = np.zeros(cap, dtype=np.int64)
        self._send_ns = np.zeros(cap, dtype=np.int64)
        self._n_ak = 0
        self._n_sent = 0
        self._answered = self._late = self._late_run = self._max_late_run = 0
        self._stale = self._malformed = self._foreign = self._violations = 0
        self._overruns = 0
        self._stop_reason = ""
        self._q_start = np.zeros(6)
        self._ak_applied = np.zeros(6)
        self._outputs: dict[str, int] = {}

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        """Bind the robot's socket and start sending ``<Rob>`` from the plant's pose."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.config.local_host, 0))
        self._sock = sock
        self._q_start = np.asarray(self._plant.joint_positions_rad(), dtype=np.float64).copy()
        self._thread = threading.Thread(target=self._run, name="rsi-emulator", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop sending and release the socket; safe to call twice."""
        self._stop_evt.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> RsiEmulator:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def wait_stopped(self, timeout_s: float) -> bool:
        """Block until RSI stopped by itself (limit, Stop, AXISCORR); True if it did."""
        thread = self._thread
        if thread is None:
            return False
        thread.join(timeout_s)
        return not thread.is_alive()

    @property
    def running(self) -> bool:
        """True while RSI is on and ``<Rob>`` datagrams go out."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def stop_reason(self) -> str:
        """Why RSI stopped: late_limit, stop_requested, axiscorr_exceeded or stopped."""
        return self._stop_reason

    @property
    def local_address(self) -> tuple[str, int]:
        """The robot's (host, port)."""
        if self._sock is None:
            raise RuntimeError("emulator not started")
        host, port = self._sock.getsockname()
        return str(host), int(port)

    # -- records -----------------------------------------------------------------------
    def corrections_deg(self) -> NDArray[np.float64]:
        """Every AK received (up to ``record_capacity``, oldest first), shape (n, 6)."""
        with self._lock:
            return _ring(self._ak_log, self._n_ak)

    def correction_times_ns(self) -> NDArray[np.int64]:
        """When each AK of ``corrections_deg`` was read (``time.monotonic_ns``), shape (n,)."""
        with self._lock:
            return _ring(self._ak_ns, self._n_ak)

    def send_periods_ns(self) -> NDArray[np.int64]:
        """Intervals between consecutive ``<Rob>`` sends (ns)."""
        with self._lock:
            n = min(self._n_sent, self.config.record_capacity)
            return np.diff(self._send_ns[:n])

    def outputs(self) -> dict[str, int]:
        """The digital outputs of the last in-time answer."""
        with self._lock:
            return dict(self._outputs)

    def stats(self) -> RsiEmulatorStats:
        """Counters and send jitter so far."""
        jitter = np.abs(self.send_periods_ns() - self._cycle_ns) / 1e3
        p50, p99, mx = (
            (
                float(np.percentile(jitter, 50)),
                float(np.percentile(jitter, 99)),
                float(jitter.max()),
            )
            if jitter.size
            else (0.0, 0.0, 0.0)
        )
        with self._lock:
            return RsiEmulatorStats(
                cycles_sent=self._n_sent,
                answered=self._answered,
                late=self._late,
                max_late_run=self._max_late_run,
                stale_answers=self._stale,
                malformed_answers=self._malformed,
                foreign_answers=self._foreign,
                corrections_received=self._n_ak,
                axiscorr_violations=self._violations,
                overruns=self._overruns,
                stop_reason=self._stop_reason,
                jitter_p50_us=p50,
                jitter_p99_us=p99,
                jitter_max_us=mx,
            )

    # -- the robot's cycle -------------------------------------------------------------
    def _run(self) -> None:
        _set_thread_timer_slack_ns(1000)
        if self.config.rt_priority > 0:
            with contextlib.suppress(PermissionError, OSError, AttributeError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.config.rt_priority))
        sock = self._sock
        assert sock is not None
        sock.setblocking(False)
        ancsize = enable_rx_timestamps(sock)
        dest = (self.config.driver_host, self.config.driver_port)
        buf = bytearray(65536)
        clock = time.perf_counter_ns
        cycle = self._cycle_ns
        t0 = clock()
        k = 0
        reason = "stopped"
        while not self._stop_evt.is_set():
            now = clock()
            deadline = t0 + (k + 1) * cycle
            if now >= deadline:  # fell behind by a whole cycle: keep the grid, skip
                skipped = (now - t0) // cycle - k
                self._overruns += int(skipped)
                k += int(skipped)
                continue
            ipoc = str(self.config.ipoc_start + k * self._cycle_ms)
            # The answer is due one cycle after this datagram really left: a robot thread
            # that itself woke late must not charge its own delay to the sensor.
            deadline_rt = time.time_ns() + cycle
            self._send_rob(sock, dest, k, ipoc, clock())
            answered = False
            while True:
                left = deadline - clock()
                if left > 0 and answered:  # sleep (ns resolution) to the deadline
                    time.sleep(left / 1e9)
                    continue
                if left > 0:
                    ready, _, _ = select.select([sock], [], [], left / 1e9)  # µs resolution
                    if not ready:
                        continue
                # Datagrams count as in time by their kernel arrival stamp, so a robot
                # thread that woke late still judges the wire, not its own wake-up.
                verdict = self._drain(sock, buf, dest, ipoc, answered, deadline_rt, ancsize)
                if verdict == "answered":
                    answered = True
                elif verdict:
                    reason = verdict
                    break
                if left <= 0:
                    break
            if reason != "stopped":
                break
            with self._lock:
                if answered:
                    self._answered += 1
                    self._late_run = 0
                else:
                    self._late += 1
                    self._late_run += 1
                    self._max_late_run = max(self._max_late_run, self._late_run)
                late_run = self._late_run
            if late_run >= self.config.late_limit:
                reason = "late_limit"
                break
            k += 1
        with self._lock:
            self._stop_reason = reason

    def _drain(
        self,
        sock: socket.socket,
        buf: bytearray,
        dest: tuple[str, int],
        ipoc: str,
        answered: bool,
        deadline_rt: int,
        ancsize: int,
    ) -> str:
        """Read every queued datagram; "answered", a stop reason, or ""."""
        verdict = "answered" if answered else ""
        while True:
            try:
                n, addr, t_arrival, _ = recv_stamped(sock, buf, ancsize)
            except BlockingIOError:
                return verdict
            except OSError:
                continue  # ICMP unreachable while the PC side is not up yet
            in_time = (t_arrival or time.time_ns()) <= deadline_rt
            done = verdict == "answered" or not in_time
            v = self._on_answer(bytes(buf[:n]), addr, dest, ipoc, done)
            if v and v != "answered":
                return v
            if v:
                verdict = v

    def _send_rob(
        self, sock: socket.socket, dest: tuple[str, int], k: int, ipoc: str, t: int
    ) -> None:
        q = np.asarray(self._plant.joint_positions_rad(), dtype=np.float64)
        aspos = self._q_start + np.radians(self._ak_applied)
        rist = None if self._fk is None else list(self._fk(q))
        data = self._enc.encode(
            ipoc, np.degrees(q).tolist(), np.degrees(aspos).tolist(), rist, self._late
        )
        with self._lock:
            self._send_ns[self._n_sent % self.config.record_capacity] = t
            self._n_sent += 1
        datagrams = [data] if self._filter is None else self._filter(k, data)
        for d in datagrams:
            with contextlib.suppress(OSError):
                sock.sendto(d, dest)

    def _on_answer(
        self, data: bytes, addr: tuple[str, int], dest: tuple[str, int], ipoc: str, done: bool
    ) -> str:
        """Record one received datagram; return "answered", a stop reason, or ""."""
        t_read_ns = time.monotonic_ns()
        if (addr[0], addr[1]) != dest:
            with self._lock:
                self._foreign += 1
            return ""
        try:
            sen = parse_sen(data, self.config.output_names)
        except DriverProtocolError:
            with self._lock:
                self._malformed += 1
            return ""
        ak = np.asarray(sen.ak_deg)
        inside = bool(np.all((ak >= self._lo) & (ak <= self._hi)))
        with self._lock:
            slot = self._n_ak % self.config.record_capacity
            self._ak_log[slot] = ak
            self._ak_ns[slot] = t_read_ns
            self._n_ak += 1
            if not inside:
                self._violations += 1
        if not inside:
            return "axiscorr_exceeded"
        if sen.ipoc != ipoc or done:
            with self._lock:
                self._stale += 1
            return ""
        self._ak_applied = ak
        self._plant.command_joint_positions_rad(self._q_start + np.radians(ak))
        with self._lock:
            self._outputs = dict(sen.outputs)
        if sen.stop:
            return "stop_requested"
        return "answered"


def run_emulator_process(
    config: RsiEmulatorConfig, q0_rad: Sequence[float], seconds: float, conn: Connection
) -> None:
    """Process entry point for the benchmark: run a kinematic robot, send back results.

    Runs until RSI stops, ``seconds`` pass, or the parent sends anything on ``conn``;
    then sends ``(stats, send periods, corrections, correction times)``.
    """
    gc.disable()
    emu = RsiEmulator(config, KinematicJointPlant(q0_rad))
    emu.start()
    deadline = time.monotonic() + seconds
    while not emu.wait_stopped(0.05) and time.monotonic() < deadline:
        if conn.poll():  # the parent asks the robot to stop now
            break
    emu.stop()
    conn.send(
        (emu.stats(), emu.send_periods_ns(), emu.corrections_deg(), emu.correction_times_ns())
    )
    conn.close()


def _ring(records: NDArray[Any], n: int) -> NDArray[Any]:
    """The ``n`` records written round ``records`` (a ring), oldest first, as a copy."""
    cap = len(records)
    if n <= cap:
        return records[:n].copy()
    k = n % cap
    return np.concatenate([records[k:], records[:k]])


def axiscorr_ok(ak_deg: NDArray[np.float64], lo: Sequence[float], hi: Sequence[float]) -> bool:
    """True when every recorded correction lies inside [lo, hi] per axis."""
    if ak_deg.size == 0:
        return True
    return bool(np.all(ak_deg >= np.asarray(lo)) and np.all(ak_deg <= np.asarray(hi)))


def emulator_config_for(
    driver_config: RsiConfig, driver_port: int, **overrides: Any
) -> RsiEmulatorConfig:
    """The robot-side context matching a driver's ``RsiConfig`` (same AXISCORR, cycle)."""
    fields: dict[str, Any] = {
        "driver_host": driver_config.listen_host,
        "driver_port": driver_port,
        "axiscorr_min_deg": tuple(driver_config.axiscorr_min_deg),
        "axiscorr_max_deg": tuple(driver_config.axiscorr_max_deg),
        "cycle_s": driver_config.cycle_s,
        "local_host": driver_config.robot_host,
        "output_names": tuple(driver_config.digital_outputs),
    }
    fields.update(overrides)
    return RsiEmulatorConfig(**fields)
