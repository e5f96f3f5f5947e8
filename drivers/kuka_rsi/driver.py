"""``KukaRsiDriver``: the ``Arm`` (and ``DigitalOut``) of one KUKA over Ethernet RSI.

The object lives in the controller process and owns one responder process
(``drivers.kuka_rsi.responder``) that answers the robot every cycle. This side only
hands over waypoints, reads shared state, and turns responder events into results:

- ``listen(timeout_s)`` starts the responder and returns the bound UDP port;
- ``connect(timeout_s)`` also waits for the robot's first ``<Rob>`` (the start pose);
- ``move_path`` sends the waypoints and blocks until ``finished``/``stopped``/``fault``;
- ``stop_now`` bumps a shared counter (lock-free, thread-safe, never blocks): the
  responder brakes with ruckig to rest and the motion ends ``STOPPED``; RSI stays on;
- ``halt_now`` latches and bumps another counter (the same way): the responder's next
  answer repeats the last correction (zero commanded velocity) and the motion ends
  ``STOPPED`` / ``halt_now``; RSI stays on, the robot holds still, and every
  ``move_path`` ends ``STOPPED`` without moving until ``release_halt``;
- ``close`` answers with ``Stop=1`` for a few cycles (when ``send_stop``), so the robot
  program leaves its RSI motion, then ends the responder.

Faults (``robot_silent``, a crashed responder) reach the owner through
``on_fault(cause, detail)``, called from the event thread: it must not block.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import DriverError, DriverTimeout
from drivers.base import (
    HALT_LATCHED_DETAIL,
    ArmStatus,
    ClosesOnExit,
    JointPath,
    MotionOutcome,
    MotionResult,
)
from drivers.kuka_rsi import responder as rsp
from drivers.kuka_rsi import shared as shm
from drivers.kuka_rsi.config import RsiConfig

log = structlog.get_logger()

FaultCallback = Callable[[str, str], None]
_JOIN_TIMEOUT_S = 2.0
_STOP_GRACE_S = 5.0
_WIRE_RESOLUTION_DEG = 1e-6


@dataclass(frozen=True)
class RsiStats:
    """Counters of one channel since ``listen``; see ``responder`` for each drop rule."""

    packets: int
    answered: int
    foreign: int
    malformed: int
    oversize: int
    empty: int
    duplicate: int
    out_of_order: int
    late: int
    max_late_run: int
    clamped: int
    robot_delay: int
    latency_samples: int
    stale_skipped: int
    rt_policy: str


class KukaRsiDriver(ClosesOnExit):
    """One KUKA KR 270 over RSI; construct offline, then ``connect``."""

    def __init__(self, config: RsiConfig, on_fault: FaultCallback | None = None) -> None:
        self.name = config.name
        self.config = config
        self._on_fault = on_fault
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._move_lock = threading.Lock()
        self._proc: Any = None
        self._cmd: Connection | None = None
        self._evt: Connection | None = None
        self._reader: threading.Thread | None = None
        self._block: shm.SharedBlock | None = None
        self._views: tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]] | None = None
        self._port: int | None = None
        self._rt_policy = ""
        self._connected = False
        self._fault = ""
        self._start_pose: tuple[float, ...] | None = None
        self._results: dict[int, tuple[str, tuple[float, ...], str]] = {}
        self._next_motion = 0
        self._outputs = dict.fromkeys(config.digital_outputs, False)
        self._bind_error = ""
        self._closing = False
        self._halted = False  # halt_now's latch; only release_halt lifts it

    # -- lifecycle ---------------------------------------------------------------------

    def listen(self, timeout_s: float) -> int:
        """Start the responder process, bind the UDP server; return the bound port."""
        if self._port is not None:
            return self._port
        self._closing = False
        self._fault = self._bind_error = ""
        self._connected = False
        self._start_pose = None
        self._results.clear()
        ctx = mp.get_context(self.config.start_method)
        block = shm.SharedBlock(
            ints=ctx.RawArray("q", shm.N_INT),
            floats=ctx.RawArray("d", shm.N_FLOAT),
            latencies=ctx.RawArray("q", shm.LATENCY_CAPACITY),
        )
        cmd_recv, cmd_send = ctx.Pipe(duplex=False)
        evt_recv, evt_send = ctx.Pipe(duplex=False)
        proc = ctx.Process(  # type: ignore[attr-defined]
            target=rsp.run_responder,
            args=(self.config, block, cmd_recv, evt_send),
            name=f"rsi-{self.name}",
            daemon=True,
        )
        proc.start()
        cmd_recv.close()
        evt_send.close()
        self._proc, self._cmd, self._evt, self._block = proc, cmd_send, evt_recv, block
        self._views = block.views()
        for j, name in enumerate(self.config.digital_outputs):
            self._views[0][shm.OUTPUT0 + j] = int(self._outputs[name])
        self._reader = threading.Thread(target=self._read_events, name=f"rsi-{self.name}-events")
        self._reader.daemon = True
        self._reader.start()
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self.port is None and not self._bind_error and not self._fault:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(left)
            port, bind_error, fault = self.port, self._bind_error, self._fault
        if port is None:
            self.close()
            if bind_error or fault:
                raise DriverError(bind_error or fault, device=self.name)
            raise DriverTimeout("responder did not start", self.name, timeout_s)
        log.info("rsi_listening", robot=self.name, port=port, rt_policy=self._rt_policy)
        return port

    def connect(self, timeout_s: float) -> None:
        """Listen (if not yet) and wait for the robot's first packet; ``DriverTimeout``."""
        t0 = time.monotonic()
        self.listen(timeout_s)
        deadline = t0 + timeout_s
        with self._cond:
            while not self._connected and not self._fault:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(left)
            connected, fault = self._connected, self._fault
        if not connected:
            self.close()
            if fault:
                raise DriverError(fault, device=self.name)
            raise DriverTimeout("no <Rob> packet from the robot", self.name, timeout_s)
        log.info("rsi_connected", robot=self.name, q0_rad=self._start_pose)

    def close(self) -> None:
        """Send ``Stop`` for a few cycles (if configured), end the responder; idempotent."""
        proc, cmd = self._proc, self._cmd
        if proc is None:
            return
        self._closing = True
        views = self._views
        if views is not None:
            views[0][shm.CLOSE_STOP] = int(self.config.send_stop)
        if cmd is not None:
            with contextlib.suppress(OSError, ValueError):
                cmd.send(("close",))
        proc.join(_JOIN_TIMEOUT_S)
        if proc.is_alive():
            proc.terminate()
            proc.join(_JOIN_TIMEOUT_S)
        if cmd is not None:
            cmd.close()
        if self._reader is not None:
            self._reader.join(_JOIN_TIMEOUT_S)
        if self._evt is not None:
            self._evt.close()
        with self._cond:
            self._proc = self._cmd = self._evt = self._reader = None
            self._port = None
            self._connected = False
            self._cond.notify_all()
        log.info("rsi_closed", robot=self.name)

    # -- events from the responder -----------------------------------------------------
    def _read_events(self) -> None:
        evt = self._evt
        assert evt is not None
        while True:
            try:
                msg = evt.recv()
            except (EOFError, OSError):
                break
            self._handle(msg)
        if not self._closing and not self._fault and not self._bind_error:
            self._set_fault("responder_died", "the RSI responder process ended")

    def _handle(self, msg: tuple[Any, ...]) -> None:
        kind = msg[0]
        with self._cond:
            if kind == "ready":
                self._port, self._rt_policy = int(msg[1]), str(msg[2])
            elif kind == "bind_failed":
                self._bind_error = str(msg[1])
            elif kind == "connected":
                self._start_pose = tuple(msg[1])
                self._connected = True
            elif kind == "motion":
                _, outcome, motion_id, q, detail = msg
                self._results[int(motion_id)] = (str(outcome), tuple(q), str(detail))
            self._cond.notify_all()
        if kind == "fault":
            self._set_fault(str(msg[1]), str(msg[2]))
        elif kind == "crashed":
            self._set_fault("responder_crashed", str(msg[1]))
        elif kind == "dropped":
            log.warning("rsi_datagram_dropped", robot=self.name, reason=msg[1], detail=msg[2])

    def _set_fault(self, cause: str, detail: str) -> None:
        """Report first, then wake waiters: the owner hears of it before move_path returns."""
        log.error("rsi_fault_raised", robot=self.name, cause=cause, detail=detail)
        if self._on_fault is not None:
            try:
                self._on_fault(cause, detail)
            except Exception as exc:  # the owner's callback must not end the event thread
                log.error("rsi_fault_callback_failed", robot=self.name, error=repr(exc))
        with self._cond:
            self._fault = f"{cause}: {detail}"
            self._cond.notify_all()

    # -- Arm -----------------------------------------------------------------------------
    def _snapshot(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        if self._views is None:
            raise DriverError("not connected", device=self.name)
        return shm.read_consistent(self._views[0], self._views[1])

    def status(self) -> ArmStatus:
        """Connection, fault and measured joints (zeros before the first packet)."""
        if self._views is None:
            return ArmStatus(connected=False, enabled=False, q_rad=(0.0,) * 6, fault=self._fault)
        _, floats = self._snapshot()
        q = tuple(float(v) for v in floats[shm.Q_MEAS : shm.Q_MEAS + 6])
        ok = self._connected and not self._fault
        return ArmStatus(connected=self._connected, enabled=ok, q_rad=q, fault=self._fault)

    def joint_positions_rad(self) -> NDArray[np.float64]:
        """Measured joints from the last valid ``AIPos`` (rad)."""
        if not self._connected:
            raise DriverError("not connected", device=self.name)
        _, floats = self._snapshot()
        return floats[shm.Q_MEAS : shm.Q_MEAS + 6].copy()

    @property
    def start_pose_rad(self) -> tuple[float, ...]:
        """The pose at RSI start; AK corrections are absolute from it."""
        if self._start_pose is None:
            raise DriverError("not connected", device=self.name)
        return self._start_pose

    def check_path(self, path: JointPath) -> NDArray[np.float64]:
        """Waypoints as an (n, 6) array; ``DriverError`` if any leaves the AXISCORR box."""
        if path.then is not None:  # the responder's ruckig runs one waypoint list at a time
            raise DriverError("RSI moves do not run on into a second path ('then')", self.name)
        wps = np.asarray(path.waypoints_rad, dtype=np.float64)
        if wps.ndim != 2 or wps.shape[1] != 6 or wps.shape[0] == 0:
            raise DriverError(f"waypoints must have shape (n, 6), not {wps.shape}", self.name)
        if not np.all(np.isfinite(wps)):
            raise DriverError("waypoints are not finite", self.name)
        if not 0.0 < path.max_speed_scale <= 1.0:
            raise DriverError("max_speed_scale must be in (0, 1]", self.name)
        if not 0.0 < path.max_accel_scale <= 1.0:
            raise DriverError("max_accel_scale must be in (0, 1]", self.name)
        cfg = self.config
        # The start pose came over the wire in 1e-6 deg steps; allow that much.
        eps = _WIRE_RESOLUTION_DEG
        boxes = [
            (
                np.degrees(wps - np.asarray(self.start_pose_rad)),
                cfg.axiscorr_min_deg,
                cfg.axiscorr_max_deg,
                eps,
                "deg from the start pose, outside AXISCORR",
            )
        ]
        if cfg.joint_min_deg is not None and cfg.joint_max_deg is not None:
            boxes.append((np.degrees(wps), cfg.joint_min_deg, cfg.joint_max_deg, 0.0,
                          "deg, outside the joint range"))  # fmt: skip
        for deg, lo, hi, tol, what in boxes:
            outside = np.argwhere((deg < np.asarray(lo) - tol) | (deg > np.asarray(hi) + tol))
            if outside.size:
                i, axis = (int(v) for v in outside[0])
                raise DriverError(
                    f"waypoint {i} A{axis + 1} is {deg[i, axis]:.3f} {what} "
                    f"[{lo[axis]}, {hi[axis]}] deg",
                    self.name,
                )
        return wps

    def move_path(self, path: JointPath, timeout_s: float) -> MotionResult:
        """Follow the waypoints; block until finished, stopped, faulted or ``timeout_s``."""
        t0 = time.monotonic()
        if not self._connected or self._cmd is None or self._views is None:
            raise DriverError("not connected", device=self.name)
        wps = self.check_path(path)
        if not self._move_lock.acquire(blocking=False):
            raise DriverError("another move_path is running", device=self.name)
        try:
            with self._cond:
                if self._fault:
                    return MotionResult(
                        MotionOutcome.FAULT, self._q_meas(), time.monotonic() - t0, self._fault
                    )
            # The halt counter is read before the latch: a halt_now after this read is
            # past halt_seq, so the responder halts the motion even if it is sent.
            halt_seq = int(self._views[0][shm.HALT_REQ])
            if self._halted:
                duration_s = time.monotonic() - t0
                q = self._q_meas()
                return MotionResult(MotionOutcome.STOPPED, q, duration_s, HALT_LATCHED_DETAIL)
            with self._cond:
                motion_id = self._next_motion
                self._next_motion += 1
            stop_seq = int(self._views[0][shm.STOP_REQ])
            self._cmd.send(
                ("move", motion_id, wps.tolist(), path.max_speed_scale, stop_seq,
                 path.max_accel_scale, halt_seq)
            )  # fmt: skip
            log.info("rsi_move_started", robot=self.name, waypoints=len(wps), label=path.label)
            result = self._wait_motion(motion_id, t0 + timeout_s)
            if result is None:
                self.stop_now()
                self._wait_motion(motion_id, time.monotonic() + _STOP_GRACE_S)
                raise DriverTimeout("move_path did not finish", self.name, timeout_s)
            outcome, _, detail = result
            duration_s = time.monotonic() - t0
            mo = {"finished": MotionOutcome.FINISHED, "stopped": MotionOutcome.STOPPED}.get(
                outcome, MotionOutcome.FAULT
            )
            q = self._q_meas()
            log.info("rsi_move_ended", robot=self.name, outcome=mo.value, duration_s=duration_s)
            return MotionResult(mo, q, duration_s, detail)
        finally:
            self._move_lock.release()

    def _wait_motion(
        self, motion_id: int, deadline: float
    ) -> tuple[str, tuple[float, ...], str] | None:
        with self._cond:
            while motion_id not in self._results:
                if self._fault:
                    return ("fault", (), self._fault)
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._results.pop(motion_id)

    def _q_meas(self) -> tuple[float, ...]:
        _, floats = self._snapshot()
        return tuple(float(v) for v in floats[shm.Q_MEAS : shm.Q_MEAS + 6])

    def stop_now(self) -> None:
        """Brake the running motion to rest; thread-safe, lock-free, never blocks."""
        views = self._views
        if views is not None:
            views[0][shm.STOP_REQ] += 1

    def halt_now(self) -> None:
        """Emergency halt: the responder's next answer holds the last correction (zero
        commanded velocity), the motion ends ``STOPPED``; latched until ``release_halt``.
        Thread-safe, lock-free, never blocks."""
        self._halted = True  # before the counter: see move_path
        views = self._views
        if views is not None:
            views[0][shm.HALT_REQ] += 1

    def release_halt(self) -> None:
        """Let ``move_path`` move again after ``halt_now`` (the operator's reset)."""
        self._halted = False

    # -- DigitalOut ----------------------------------------------------------------------
    def set_output(self, name: str, value: bool) -> None:
        """Set a configured ``<Sen>`` output element; sent from the next cycle on."""
        if name not in self._outputs:
            raise DriverError(f"no digital output {name!r} configured", device=self.name)
        self._outputs[name] = bool(value)
        views = self._views
        if views is not None:
            views[0][shm.OUTPUT0 + self.config.digital_outputs.index(name)] = int(bool(value))

    def outputs(self) -> dict[str, bool]:
        """Values of all configured outputs."""
        return dict(self._outputs)

    # -- diagnostics ---------------------------------------------------------------------
    def stats(self) -> RsiStats:
        """Counters since ``listen`` (drops, late answers, clamps)."""
        ints, _ = self._snapshot()
        first = shm.PACKETS
        counts = {name: int(ints[first + i]) for i, name in enumerate(shm.COUNTER_NAMES)}
        return RsiStats(**counts, rt_policy=self._rt_policy)

    def latencies_ns(self) -> NDArray[np.int64]:
        """Receive → send latency of the most recent answers (ns), oldest first."""
        if self._views is None:
            raise DriverError("not connected", device=self.name)
        ints, _, lat = self._views
        n = int(ints[shm.LAT_COUNT])
        cap = shm.LATENCY_CAPACITY
        if n <= cap:
            return lat[:n].copy()
        k = n % cap
        return np.concatenate([lat[k:], lat[:k]])

    @property
    def responder_pid(self) -> int | None:
        """Process id of the real-time responder (for CPU pinning or diagnosis)."""
        proc = self._proc
        return None if proc is None else int(proc.pid)

    @property
    def port(self) -> int | None:
        """The bound UDP port while listening."""
        return self._port
