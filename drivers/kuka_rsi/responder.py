"""The real-time RSI responder: one process per robot, answering every ``<Rob>`` in time.

Runs in its own process (``multiprocessing`` forkserver or spawn context), so the GIL,
the garbage collector and the CPU load of the owner (perception, planning) stay out of
the cycle. Per datagram: receive → check sender → parse → one ruckig step toward the
current waypoint → clamp → ``<Sen>`` → send; bookkeeping (shared-memory publish,
latency record, commands, events) comes after the send.

Talks to its owner (``driver.KukaRsiDriver``) through

- ``SharedBlock``: two lock-free arrays (``RawArray``) — counters and joint vectors under a
  sequence lock written only here, plus owner-written cells (stop and halt requests,
  outputs, close-with-Stop) and a ring of response latencies (ns);
- a command pipe (``("move", id, waypoints_rad, speed_scale, stop_seq, accel_scale,
  halt_seq)``, ``("close",)``);
- an event pipe (``ready``, ``connected``, ``done``, ``stopped``, ``fault``, ``dropped``).

Documented handling of bad input, all counted and never answered: datagrams from any
host other than ``robot_host`` (``foreign``), over ``max_datagram_bytes`` (``oversize``),
malformed (``malformed``), the empty frame (``empty``), a repeated IPOC (``duplicate``),
a numerically older IPOC (``out_of_order``), one whose cycle is over while a newer one
is already queued (``stale_skipped``: after a stall the newest is answered first).

Two stops. A stop request (``STOP_REQ`` past the motion's ``stop_seq``) brakes along a
ruckig velocity ramp to rest: the controlled stop. A halt request (``HALT_REQ`` past the
motion's ``halt_seq``) is read just before each answer is built, so the first answer
after it already repeats the previous correction: AK is absolute from the start pose
(``RSI_ON(#ABSOLUTE)``), so a repeated AK is zero commanded velocity, and the robot
stands where its last correction left it (an AK of 0 would send it back to the start
pose). The motion ends ``stopped`` / ``halt_now`` and ruckig restarts from that pose at
rest, so the next motion starts without a jump. A halt does not send ``Stop=1``: that
ends the robot program's RSI motion, which nothing but a restart of the robot program
and a reconnect brings back, and the operator's ``reset`` must be able to move again.
No valid datagram for
``silent_cycles_fault`` cycles is the fault ``robot_silent``; a faulted channel answers
nothing (a restarted robot has a new start pose) until the owner reconnects. If the
owner process dies (command pipe at EOF), the responder ends RSI as ``close`` does.
"""

from __future__ import annotations

import gc
import math
import os
import select
import socket
import time
import traceback
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from common.errors import DriverProtocolError, RefusedMarkup
from drivers.base import HALT_DETAIL
from drivers.kuka_rsi.config import RsiConfig
from drivers.kuka_rsi.protocol import SenEncoder, parse_rob
from drivers.kuka_rsi.shared import (
    ANSWERED,
    CLAMPED,
    CLOSE_STOP,
    DUPLICATE,
    EMPTY,
    FOREIGN,
    HALT_REQ,
    LAT_COUNT,
    LATE,
    LATENCY_CAPACITY,
    MALFORMED,
    MAX_LATE_RUN,
    N_INT,
    OUT_OF_ORDER,
    OUTPUT0,
    OVERSIZE,
    PACKETS,
    Q0,
    Q_CMD,
    Q_MEAS,
    ROBOT_DELAY,
    SEQ,
    STALE,
    STATE,
    STOP_REQ,
    SharedBlock,
)
from drivers.kuka_rsi.udp import enable_rx_timestamps, recv_stamped

ST_STARTING, ST_LISTENING, ST_CONNECTED, ST_FAULTED, ST_CLOSED = range(5)
_DROP_EVENTS_PER_KIND = 5
_CLOSE_WAIT_NS = 500_000_000  # how long close() waits for robot packets to answer Stop=1


def _raise_priority(rt_priority: int) -> str:
    """Ask for SCHED_FIFO, else a better nice value; return what was granted."""
    if rt_priority > 0 and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            return f"SCHED_FIFO:{rt_priority}"
        except (PermissionError, OSError):
            pass
    try:
        os.nice(-10)
        return "nice:-10"
    except (PermissionError, OSError):
        return "default"


class _Responder:
    """State of one responder loop; see the module docstring for the behaviour."""

    def __init__(
        self, cfg: RsiConfig, block: SharedBlock, cmd: Connection, evt: Connection
    ) -> None:
        self.cfg = cfg
        self.ints, self.floats, self.lat = block.views()
        self.cmd, self.evt = cmd, evt
        self.cycle_ns = cfg.cycle_ns
        self.silent_ns = cfg.silent_cycles_fault * cfg.cycle_ns
        self.enc = SenEncoder(
            cfg.sentype,
            cfg.axiscorr_min_deg,
            cfg.axiscorr_max_deg,
            cfg.digital_outputs,
            cfg.send_stop,
        )
        self.n_out = len(cfg.digital_outputs)
        self.out_values = [0] * self.n_out
        self.buf = bytearray(cfg.max_datagram_bytes + 1)
        self.view = memoryview(self.buf)
        self.otg = Ruckig(6, cfg.cycle_s)
        self.inp = InputParameter(6)
        self.out = OutputParameter(6)
        self.vmax = [math.radians(v) for v in cfg.max_velocity_deg_s]
        self.amax = [math.radians(v) for v in cfg.max_acceleration_deg_s2]
        self.inp.max_acceleration = list(self.amax)
        self.inp.max_jerk = [math.radians(v) for v in cfg.max_jerk_deg_s3]
        self.inp.max_velocity = self.vmax
        self.blend_rad = math.radians(cfg.waypoint_blend_deg)
        self.settle_rad = math.radians(cfg.settle_tolerance_deg)
        self.settle_ns = round(cfg.settle_timeout_s * 1e9)
        self.settle_start_ns = 0  # >0: setpoint at the target, waiting for AIPos
        self.q0 = np.zeros(6)
        self.q_cmd = np.zeros(6)
        self.ak_deg = [0.0] * 6
        self.connected = False
        self.faulted = False
        self.last_valid_ns = 0
        self.last_ipoc = ""
        self.last_ipoc_int: int | None = None
        self.late_run = 0
        self.drop_events: dict[str, int] = {}
        # Motion: waypoints (rad), index of the current target, id, stop sequence, state.
        self.waypoints: list[list[float]] = []
        self.wp_index = 0
        self.motion_id = -1
        self.motion_stop_seq = 0
        self.motion_halt_seq = 0
        self.stopping = False
        self.closing_left = -1  # Stop=1 answers still to send before exit; -1: not closing
        self.closing_deadline_ns = 0
        self.counts = [0] * N_INT
        self.outbox: list[tuple[Any, ...]] = []
        self.q_meas: list[float] = [0.0] * 6

    # -- per-datagram path -------------------------------------------------------------
    def on_datagram(
        self, n: int, host: str, addr: Any, sock: socket.socket, t_rx: int, t_arrival_rt: int
    ) -> None:
        """Handle one received datagram (answer it, or drop and count it).

        ``t_rx`` is the monotonic time it was read; ``t_arrival_rt`` the kernel's
        arrival stamp (CLOCK_REALTIME ns, 0 if unavailable), from which latency counts.
        """
        c = self.counts
        if host != self.cfg.robot_host:
            c[FOREIGN] += 1
            self._dropped("foreign", f"from {host}")
            return
        if n > self.cfg.max_datagram_bytes:
            c[OVERSIZE] += 1
            self._dropped("oversize", f"{n} bytes")
            return
        try:
            frame = parse_rob(bytes(self.view[:n]), self.cfg.max_datagram_bytes)
        except DriverProtocolError as exc:
            c[MALFORMED] += 1  # refused markup counts here too, and by its own kind below
            self._dropped("refused" if isinstance(exc, RefusedMarkup) else "malformed", str(exc))
            return
        if frame is None:
            c[EMPTY] += 1
            return
        ipoc = frame.ipoc
        if ipoc == self.last_ipoc:
            c[DUPLICATE] += 1
            self._dropped("duplicate", ipoc)
            return
        ipoc_int = int(ipoc) if ipoc.isdigit() else None
        if (
            ipoc_int is not None
            and self.last_ipoc_int is not None
            and ipoc_int < self.last_ipoc_int
        ):
            c[OUT_OF_ORDER] += 1
            self._dropped("out_of_order", ipoc)
            return
        if self.faulted:
            return
        if t_arrival_rt and self.connected and self._stale(sock, t_arrival_rt):
            c[STALE] += 1  # past its deadline and a newer one waits: answer that one
            return
        self.last_ipoc, self.last_ipoc_int = ipoc, ipoc_int
        self.last_valid_ns = t_rx
        c[PACKETS] += 1
        q_meas = [math.radians(v) for v in frame.aipos_deg]
        self.q_meas = q_meas
        if not self.connected:
            # RSI_ON(#ABSOLUTE): corrections count from the commanded pose at RSI start.
            start = frame.aspos_deg if frame.aspos_deg is not None else frame.aipos_deg
            self._on_first_packet([math.radians(v) for v in start])
        stop = False
        if self.closing_left >= 0:
            stop = True
        elif self.waypoints:
            if int(self.ints[HALT_REQ]) > self.motion_halt_seq:
                self._halt()  # this answer already holds the last correction
            else:
                self._step(t_rx)
        ak = self.ak_deg
        q_cmd = self.q_cmd
        for i in range(6):
            v = math.degrees(q_cmd[i] - self.q0[i])
            if math.isfinite(v):
                ak[i] = v
        try:
            data = self.enc.encode(ipoc, ak, stop, self.out_values)
            sock.sendto(data, addr)
        except OSError as exc:
            self._dropped("send_failed", str(exc))
            return
        # Bookkeeping after the answer left. Latency runs from the kernel's arrival stamp,
        # so time the datagram waited while this process was not scheduled counts too.
        t_tx_rt = time.time_ns()
        latency = t_tx_rt - t_arrival_rt if t_arrival_rt else time.perf_counter_ns() - t_rx
        k = c[LAT_COUNT]
        self.lat[k % LATENCY_CAPACITY] = latency
        c[LAT_COUNT] = k + 1
        c[ANSWERED] += 1
        if latency > self.cycle_ns:
            c[LATE] += 1
            self.late_run += 1
            c[MAX_LATE_RUN] = max(c[MAX_LATE_RUN], self.late_run)
        else:
            self.late_run = 0
        if frame.delay_count is not None:
            c[ROBOT_DELAY] = frame.delay_count
        c[CLAMPED] = self.enc.clamped_count
        if self.closing_left > 0:
            self.closing_left -= 1

    def _stale(self, sock: socket.socket, t_arrival_rt: int) -> bool:
        """True when this datagram's cycle is over and a newer datagram is already queued."""
        if time.time_ns() - t_arrival_rt <= self.cycle_ns:
            return False
        ready, _, _ = select.select([sock], [], [], 0.0)
        return bool(ready)

    def _on_first_packet(self, q_start: list[float]) -> None:
        self.connected = True
        self.q0 = np.array(q_start)
        self.q_cmd = self.q0.copy()
        self.inp.current_position = q_start
        self.inp.current_velocity = [0.0] * 6
        self.inp.current_acceleration = [0.0] * 6
        self.counts[STATE] = ST_CONNECTED
        self.floats[Q0 : Q0 + 6] = self.q0
        self.publish()
        self._emit(("connected", tuple(q_start)))

    def _step(self, t_ns: int) -> None:
        """One ruckig cycle toward the current waypoint; advance, settle or end the motion."""
        ints = self.ints
        stop_requested = int(ints[STOP_REQ]) > self.motion_stop_seq
        if self.settle_start_ns:
            self._settle(t_ns, stop_requested)
            return
        if not self.stopping and stop_requested:
            self.stopping = True
            self.inp.control_interface = ControlInterface.Velocity
            self.inp.target_velocity = [0.0] * 6
            self.inp.target_acceleration = [0.0] * 6
        res = self.otg.update(self.inp, self.out)
        if res not in (Result.Working, Result.Finished):
            self._end_motion("fault", f"trajectory_error: ruckig {res}")
            return
        new_pos = self.out.new_position
        self.out.pass_to_input(self.inp)
        self.q_cmd = np.array(new_pos)
        if self.stopping:
            if res == Result.Finished:
                self._end_motion("stopped", "stop_now")
            return
        last = self.wp_index == len(self.waypoints) - 1
        if last:
            if res == Result.Finished:
                self.settle_start_ns = t_ns
                self._settle(t_ns, False)
            return
        wp = self.waypoints[self.wp_index]
        near = max(abs(new_pos[i] - wp[i]) for i in range(6)) <= self.blend_rad
        if res == Result.Finished or near:
            self.wp_index += 1
            self.inp.target_position = self.waypoints[self.wp_index]

    def _settle(self, t_ns: int, stop_requested: bool) -> None:
        """Setpoint at the target: finish once the measured joints are there too."""
        target = self.waypoints[-1]
        q = self.q_meas
        err = max(abs(q[i] - target[i]) for i in range(6))
        if err <= self.settle_rad:
            self._end_motion("finished", "")
        elif stop_requested:
            self._end_motion("stopped", "stop_now while settling")
        elif t_ns - self.settle_start_ns > self.settle_ns:
            detail = (
                f"not_settled: measured joints {math.degrees(err):.4f} deg from the target "
                f"{self.cfg.settle_timeout_s} s after the setpoint reached it"
            )
            self._end_motion("fault", detail)

    def _halt(self) -> None:
        """Hold the setpoint of the last answer (zero velocity) and end the motion; ruckig
        goes on from there at rest."""
        self.inp.current_position = [float(v) for v in self.q_cmd]
        self.inp.current_velocity = [0.0] * 6
        self.inp.current_acceleration = [0.0] * 6
        self._end_motion("stopped", HALT_DETAIL)

    def _end_motion(self, kind: str, detail: str) -> None:
        motion_id = self.motion_id
        self.settle_start_ns = 0
        self.waypoints = []
        self.stopping = False
        # The ruckig state (position, velocity, acceleration) carries on: a superseding
        # motion starts from where the setpoint really is, without a jump.
        self.inp.control_interface = ControlInterface.Position
        self._emit(("motion", kind, motion_id, tuple(float(v) for v in self.q_cmd), detail))

    def _emit(self, msg: tuple[Any, ...]) -> None:
        """Queue an event for the owner; sent by ``flush`` after the answer left."""
        self.outbox.append(msg)

    def flush(self) -> None:
        """Send the queued events in order."""
        for msg in self.outbox:
            self.evt.send(msg)
        self.outbox.clear()

    def publish(self) -> None:
        """Copy counters and joint vectors to shared memory under the sequence lock."""
        ints, floats, c = self.ints, self.floats, self.counts
        ints[SEQ] += 1
        ints[STATE:STOP_REQ] = c[STATE:STOP_REQ]
        floats[Q_MEAS : Q_MEAS + 6] = self.q_meas
        floats[Q_CMD : Q_CMD + 6] = self.q_cmd
        ints[SEQ] += 1

    def _dropped(self, kind: str, detail: str) -> None:
        n = self.drop_events.get(kind, 0)
        self.drop_events[kind] = n + 1
        if n < _DROP_EVENTS_PER_KIND:
            self._emit(("dropped", kind, detail[:200]))

    # -- between datagrams -------------------------------------------------------------
    def check_silence(self, now_ns: int) -> None:
        """Fault when a connected robot sent nothing valid for too long."""
        if self.closing_left >= 0:
            return
        if self.connected and not self.faulted and now_ns - self.last_valid_ns > self.silent_ns:
            self.faulted = True
            self.counts[STATE] = ST_FAULTED
            silent_s = (now_ns - self.last_valid_ns) / 1e9
            detail = (
                f"no valid packet for {silent_s:.3f} s "
                f"(limit {self.cfg.silent_cycles_fault} cycles of {self.cfg.cycle_s} s)"
            )
            self._emit(("fault", "robot_silent", detail))
            if self.waypoints:
                self._end_motion("fault", f"robot_silent: {detail}")
            self.publish()

    def poll_commands(self) -> bool:
        """Apply queued owner commands; False once the owner asked to close."""
        for j in range(self.n_out):
            self.out_values[j] = int(self.ints[OUTPUT0 + j])
        while self.closing_left < 0 and self.cmd.poll(0):
            try:
                msg = self.cmd.recv()
            except EOFError:  # the owner process is gone: end RSI as close() would
                self.ints[CLOSE_STOP] = int(self.cfg.send_stop)
                msg = ("close",)
            if msg[0] == "close":
                if self.connected and not self.faulted and int(self.ints[CLOSE_STOP]):
                    self.closing_left = 3
                    wait_ns = max(10 * self.cycle_ns, _CLOSE_WAIT_NS)
                    self.closing_deadline_ns = time.perf_counter_ns() + wait_ns
                else:
                    return False
            elif msg[0] == "move":
                _, motion_id, waypoints, speed_scale, stop_seq, *rest = msg
                accel_scale = float(rest[0]) if rest else 1.0
                halt_seq = int(rest[1]) if len(rest) > 1 else 0
                q = tuple(float(v) for v in self.q_cmd)
                if int(self.ints[HALT_REQ]) > halt_seq:  # halted before it could start
                    if self.waypoints:
                        self._halt()
                    self._emit(("motion", "stopped", motion_id, q, HALT_DETAIL))
                    continue
                if self.waypoints:
                    self._end_motion("stopped", "superseded by a new motion")
                if self.faulted or not self.connected:
                    self._emit(("motion", "fault", motion_id, q, "channel not connected"))
                    continue
                self.motion_id = motion_id
                self.waypoints = [list(map(float, w)) for w in waypoints]
                self.wp_index = 0
                self.settle_start_ns = 0
                self.motion_stop_seq = stop_seq
                self.motion_halt_seq = halt_seq
                self.stopping = False
                self.inp.control_interface = ControlInterface.Position
                self.inp.max_velocity = [v * speed_scale for v in self.vmax]
                self.inp.max_acceleration = [a * accel_scale for a in self.amax]
                self.inp.target_position = self.waypoints[0]
                self.inp.target_velocity = [0.0] * 6
                self.inp.target_acceleration = [0.0] * 6
        if self.closing_left > 0 and time.perf_counter_ns() > self.closing_deadline_ns:
            return False  # the robot left RSI on the first Stop=1: nothing more to answer
        return self.closing_left != 0


def run_responder(cfg: RsiConfig, block: SharedBlock, cmd: Connection, evt: Connection) -> None:
    """Process entry point: bind, report ``ready``, answer datagrams until ``close``."""
    ints, _, _ = block.views()
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind((cfg.listen_host, cfg.listen_port))
    except OSError as exc:
        evt.send(("bind_failed", f"{cfg.listen_host}:{cfg.listen_port}: {exc}"))
        return
    try:
        rt = _raise_priority(cfg.rt_priority)
        resp = _Responder(cfg, block, cmd, evt)
        resp.counts[STATE] = ST_LISTENING
        ints[STATE] = ST_LISTENING
        evt.send(("ready", sock.getsockname()[1], rt))
        gc.collect()
        gc.freeze()
        gc.disable()
        _loop(resp, sock, cfg)
    except Exception:
        evt.send(("crashed", traceback.format_exc()[-2000:]))
        raise
    finally:
        ints[STATE] = ST_CLOSED
        sock.close()


def _loop(resp: _Responder, sock: socket.socket, cfg: RsiConfig) -> None:
    idle_timeout_s = min(0.05, cfg.cycle_s * 2)
    ancsize = enable_rx_timestamps(sock)
    buf = resp.buf
    clock = time.perf_counter_ns
    oversize = cfg.max_datagram_bytes + 1
    while True:
        if resp.connected and not resp.faulted:
            left_ns = resp.silent_ns - (clock() - resp.last_valid_ns)
            timeout_s = min(max(left_ns / 1e9, 0.0) + 1e-4, idle_timeout_s)
        else:
            timeout_s = idle_timeout_s
        sock.settimeout(timeout_s)
        try:
            n, addr, t_arr, truncated = recv_stamped(sock, buf, ancsize)
        except TimeoutError:
            n, addr, t_arr, truncated = -1, None, 0, False
        except OSError:
            n, addr, t_arr, truncated = -1, None, 0, False  # e.g. a surfaced ICMP error
        t_rx = clock()
        if n >= 0 and addr is not None:
            resp.on_datagram(oversize if truncated else n, addr[0], addr, sock, t_rx, t_arr)
            resp.publish()
        resp.check_silence(clock())
        running = resp.poll_commands()
        resp.flush()
        if not running:
            return
