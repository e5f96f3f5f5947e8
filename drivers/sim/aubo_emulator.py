"""AUBO ARCS controller emulator: the RPC server (TCP, ``SOF`` frames, JSON-RPC 2.0) that
the vendor SDK ``pyaubo_sdk.RpcClient`` logs in to and drives, moving a ``JointPlant``.

Wire format and method table: ``drivers.aubo.protocol``. Behaviour modelled:

- login with the SDK's password hash (user table in the config; ``None`` accepts any);
- ``moveJoint`` into a bounded planning queue, each motion with an id; a background
  thread executes the queue at the commanded speed and acceleration, clamped to the
  joint limits, so ``getExecId`` is the id of the running motion (-1 when idle);
- ``servoJoint`` in servo mode: targets go into a bounded buffer (full: ``QUEUE_FULL``,
  resend later), each reached by linear interpolation over its ``t`` on the plant's clock
  (the simulated world's time), inside the joint speed limits; an empty buffer holds
  the arm where the last target left it. A stream sent on the wall clock is so played
  at its own pace in the world even when the world runs slower than real time;
- ``stopJoint``/``stopMove`` (decelerate along the path, drop the queue), each request
  and the moment the motion it interrupted came to rest stamped on ``time.monotonic_ns``
  (``stop_record``, for the e-stop benchmark);
- robot mode (``poweron`` -> Idle, ``startup`` -> Running, ``poweroff``) and safety mode
  (a test may force a protective stop: the arm halts, motions are refused);
- standard/tool digital outputs and standard digital inputs;
- ``getJointCurrents``: the plant's joint torques over each joint's torque constant
  (the motor's, times its gear), with the current sensing's noise (seeded).

Several clients are served at once (a thread each). A malformed frame closes that
client's connection and is counted; the others keep being served. Tests inject faults:
refuse connections, stop answering, answer a method with a given result or RPC error.

The vendor SDK holds the GIL during each call, so an SDK client needs the emulator in
another process: ``AuboEmulatorProcess`` (kinematic plant, control over a pipe). With the
pybullet plant the emulator runs in the world's process and the driver uses the codec
link (``AuboConfig(link="codec")``).
"""

from __future__ import annotations

import collections
import contextlib
import math
import multiprocessing
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import DriverProtocolError
from drivers.aubo import protocol as p
from drivers.aubo.config import NOMINAL_TORQUE_PER_AMP_NM
from drivers.sim.plants import JointPlant
from planning.robots import AUBO_I5_LIMITS, JointLimits

log = structlog.get_logger()

_DOF = 6


@dataclass(frozen=True)
class AuboEmulatorConfig:
    """Where the emulator listens and how its controller behaves."""

    host: str = "127.0.0.1"
    port: int = 0  # 0: pick a free port; read it back from ``AuboEmulator.port``
    robot_name: str = "rob1"
    users: tuple[tuple[str, str | None], ...] = (("aubo", p.LOGIN_HASH_123456),)
    limits: JointLimits = AUBO_I5_LIMITS
    max_acceleration_rad_s2: float = 15.0
    tick_s: float = 0.004
    queue_capacity: int = 32
    servo_buffer: int = 50  # servoJoint targets held ahead (250 ms at 5 ms each)
    standard_do_count: int = 16
    standard_di_count: int = 16
    tool_do_count: int = 4
    max_payload_bytes: int = p.DEFAULT_MAX_PAYLOAD_BYTES
    start_running: bool = True  # False: start powered off, as after switching on
    # The joints' torque per ampere (N m/A, motor constant times gear) and the current
    # readings' noise (A rms, each read), seeded.
    torque_per_amp_nm: tuple[float, ...] = NOMINAL_TORQUE_PER_AMP_NM
    current_noise_a: float = 0.01
    noise_seed: int = 0


@dataclass(frozen=True)
class StopRecord:
    """When stop requests arrived and when the motions they interrupted came to rest.

    Both on ``time.monotonic_ns`` (system-wide on Linux, so comparable across processes),
    oldest first. ``rest_ns`` gets one entry per stop that caught a queued motion or a
    servo target (the commanded joint velocity reached zero, on a motion tick); a stop
    of an idle arm adds a request and no rest.
    """

    requested_ns: tuple[int, ...]
    rest_ns: tuple[int, ...]


@dataclass
class _Motion:
    exec_id: int
    q_goal: NDArray[np.float64]
    speed_rad_s: float
    accel_rad_s2: float
    duration_s: float


@dataclass
class _Segment:
    """One moveJoint being executed: a trapezoid along the straight joint-space line."""

    motion: _Motion
    q0: NDArray[np.float64]
    dq: NDArray[np.float64]
    length_rad: float
    v_max: float
    a_max: float
    s: float = 0.0
    s_dot: float = 0.0
    stop_decel: float | None = None  # set by stopJoint: decelerate to rest, then end


@dataclass
class _Injected:
    result: Any
    rpc_error: tuple[int, str] | None
    remaining: int | None


class AuboEmulator:
    """ARCS RPC server on loopback driving ``plant``; ``start()``/``stop()``."""

    def __init__(self, plant: JointPlant, config: AuboEmulatorConfig | None = None) -> None:
        self.config = config or AuboEmulatorConfig()
        self._plant = plant
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._clients: set[socket.socket] = set()
        self._port = self.config.port
        # Controller state (under _lock).
        self._robot_mode = (
            p.RobotMode.RUNNING if self.config.start_running else p.RobotMode.POWER_OFF
        )
        self._safety_mode = p.SafetyMode.NORMAL
        self._q_cmd = np.zeros(_DOF)
        self._step_last: float | None = None  # plant clock at the last step tick
        self._queue: collections.deque[_Motion] = collections.deque()
        self._segment: _Segment | None = None
        self._next_id = 1
        self._servo_enabled = False
        # servoJoint: targets with their time t, and the one being interpolated toward
        # as [q_from, q_to, t, t_done].
        self._servo_queue: collections.deque[tuple[NDArray[np.float64], float]] = (
            collections.deque()
        )
        self._servo_seg: list[Any] | None = None
        self._servo_last: NDArray[np.float64] | None = None  # the last target taken
        self._speed_fraction = 1.0
        self._do = [False] * self.config.standard_do_count
        self._di = [False] * self.config.standard_di_count
        self._tool_do = [False] * self.config.tool_do_count
        # Faults and counters.
        self._silent = False
        self._injected: dict[str, _Injected] = {}
        self.malformed_frames = 0
        self.connections_accepted = 0
        self.calls: collections.Counter[str] = collections.Counter()
        self._stop_requested_ns: list[int] = []
        self._stop_rest_ns: list[int] = []
        self._noise = np.random.default_rng(self.config.noise_seed)
        self._handlers: dict[str, Callable[[dict[str, Any]], Any]] = self._build_handlers()

    # ----------------------------------------------------------------- lifecycle
    @property
    def port(self) -> int:
        """The TCP port clients connect to."""
        return self._port

    def start(self) -> None:
        """Listen and start the motion thread."""
        self._q_cmd = np.asarray(self._plant.joint_positions_rad(), dtype=np.float64).copy()
        self._stop.clear()
        self._open_listener()
        on_step = getattr(self._plant, "on_step", None)
        if on_step is not None:  # a simulated plant: interpolate on its physics steps
            self._step_last = None
            on_step(self._on_plant_step)
        else:
            motion = threading.Thread(target=self._motion_loop, name="aubo-emu-motion", daemon=True)
            motion.start()
            self._threads.append(motion)
        log.info("aubo_emulator_started", port=self._port)

    def stop(self) -> None:
        """Close every connection and stop the threads."""
        self._stop.set()
        self._close_listener()
        with self._lock:
            clients = list(self._clients)
        for conn in clients:
            _close_quietly(conn)
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads.clear()
        log.info("aubo_emulator_stopped", port=self._port)

    def __enter__(self) -> AuboEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def reset(self, q_rad: Sequence[float] | None = None) -> None:
        """Back to a fresh controller (Running, Normal, no faults, zeroed counters); with
        ``q_rad`` the plant is also put there. Open sessions stay logged in."""
        with self._lock:
            self._halt()
            self._servo_enabled = False
            self._robot_mode = p.RobotMode.RUNNING
            self._safety_mode = p.SafetyMode.NORMAL
            self._speed_fraction = 1.0
            self._silent = False
            self._injected.clear()
            self._do = [False] * self.config.standard_do_count
            self._di = [False] * self.config.standard_di_count
            self._tool_do = [False] * self.config.tool_do_count
            self.calls.clear()
            self.malformed_frames = 0
            self._stop_requested_ns.clear()
            self._stop_rest_ns.clear()
            if q_rad is not None:
                self._q_cmd = np.asarray(q_rad, dtype=np.float64).copy()
                self._plant.command_joint_positions_rad(self._q_cmd.tolist())
        if self._listener is None and not self._stop.is_set():
            self._open_listener()

    # ---------------------------------------------------------- fault injection
    def refuse_connections(self, refuse: bool) -> None:
        """Close the listening port (connections are refused) or open it again."""
        if refuse:
            self._close_listener()
        elif self._listener is None:
            self._open_listener()

    def drop_clients(self) -> None:
        """Close every client connection (a cable pulled)."""
        with self._lock:
            clients = list(self._clients)
        for conn in clients:
            _close_quietly(conn)

    def set_silent(self, silent: bool) -> None:
        """Keep reading requests but stop answering them."""
        with self._lock:
            self._silent = silent

    def inject_result(self, method: str, result: Any, count: int | None = 1) -> None:
        """Answer the next ``count`` calls of ``method`` (no robot prefix, e.g.
        ``MotionControl.moveJoint``) with ``result`` instead of executing them."""
        with self._lock:
            self._injected[method] = _Injected(result, None, count)

    def inject_rpc_error(self, method: str, code: int, message: str, count: int | None = 1) -> None:
        """Answer the next ``count`` calls of ``method`` with a JSON-RPC error."""
        with self._lock:
            self._injected[method] = _Injected(None, (code, message), count)

    def set_safety_mode(self, mode: p.SafetyMode) -> None:
        """Force a safety mode; one that forbids motion halts the arm at once."""
        with self._lock:
            self._safety_mode = mode
            if mode not in p.MOTION_SAFETY_MODES:
                self._halt()

    def set_digital_input(self, index: int, value: bool) -> None:
        """Drive a standard digital input."""
        with self._lock:
            self._di[index] = value

    # ----------------------------------------------------------------- inspection
    @property
    def robot_mode(self) -> p.RobotMode:
        """Current robot mode."""
        with self._lock:
            return self._robot_mode

    @property
    def digital_outputs(self) -> tuple[bool, ...]:
        """Standard digital outputs."""
        with self._lock:
            return tuple(self._do)

    def stop_record(self) -> StopRecord:
        """The stop requests and the rests they led to so far (``time.monotonic_ns``)."""
        with self._lock:
            return StopRecord(tuple(self._stop_requested_ns), tuple(self._stop_rest_ns))

    @property
    def busy(self) -> bool:
        """True while a motion runs or waits in the queue."""
        with self._lock:
            return self._segment is not None or bool(self._queue)

    # ---------------------------------------------------------------- networking
    def _open_listener(self) -> None:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((self.config.host, self._port))
        srv.listen(8)
        srv.settimeout(0.1)
        self._port = srv.getsockname()[1]
        self._listener = srv
        thread = threading.Thread(
            target=self._accept_loop, args=(srv,), name="aubo-emu-accept", daemon=True
        )
        thread.start()
        self._threads.append(thread)

    def _close_listener(self) -> None:
        srv, self._listener = self._listener, None
        if srv is not None:
            _close_quietly(srv)

    def _accept_loop(self, srv: socket.socket) -> None:
        while not self._stop.is_set() and self._listener is srv:
            try:
                conn, peer = srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                self.connections_accepted += 1
                self._clients.add(conn)
            thread = threading.Thread(
                target=self._serve, args=(conn, peer), name="aubo-emu-client", daemon=True
            )
            thread.start()
            self._threads.append(thread)

    def _serve(self, conn: socket.socket, peer: tuple[str, int]) -> None:
        conn.settimeout(0.1)
        decoder = p.FrameDecoder(self.config.max_payload_bytes)
        session = {"logged_in": False}
        try:
            while not self._stop.is_set():
                try:
                    data = conn.recv(65536)
                except TimeoutError:
                    continue
                if not data:
                    return
                for payload in decoder.feed(data):
                    answer = self._answer(payload, session)
                    if answer is not None:
                        conn.sendall(p.encode_frame(answer))
                    if session.get("close"):
                        return
        except DriverProtocolError as exc:
            with self._lock:
                self.malformed_frames += 1
            log.warning(
                "aubo_emulator_malformed_frame",
                peer=str(peer),
                reason=str(exc),
                size_bytes=len(exc.data),
            )
        except OSError:
            return
        finally:
            with self._lock:
                self._clients.discard(conn)
            _close_quietly(conn)

    def _answer(self, payload: bytes, session: dict[str, bool]) -> bytes | None:
        msg = p.parse_message(payload)
        with self._lock:
            if self._silent:
                return None
        if isinstance(msg, p.LoginRequest):
            users = dict(self.config.users)
            ok = msg.user in users and users[msg.user] in (None, msg.password_hash)
            session["logged_in"] = ok
            session["close"] = not ok
            log.info("aubo_emulator_login", user=msg.user, accepted=ok)
            return p.LOGIN_OK if ok else p.LOGIN_FAILED
        method = msg.method
        prefix = self.config.robot_name + "."
        if method.startswith(prefix):
            method = method[len(prefix) :]
        if not session["logged_in"] and not method.startswith("SystemInfo."):
            return p.build_error(msg.id, p.RPC_NOT_LOGGED_IN, "not logged in")
        with self._lock:
            self.calls[method] += 1
            injected = self._take_injected(method)
        if injected is not None:
            if injected.rpc_error is not None:
                return p.build_error(msg.id, *injected.rpc_error)
            return p.build_result(msg.id, injected.result)
        handler = self._handlers.get(method)
        if handler is None:
            return p.build_error(msg.id, p.RPC_METHOD_NOT_FOUND, f"method not found: {msg.method}")
        try:
            with self._lock:
                result = handler(msg.params)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            return p.build_error(msg.id, p.RPC_INVALID_PARAMS, f"invalid params: {exc}")
        except Exception as exc:  # a handler bug answers, it never kills the session
            log.error("aubo_emulator_handler_failed", method=method, reason=repr(exc))
            return p.build_error(msg.id, p.RPC_INTERNAL_ERROR, f"internal error: {exc!r}")
        return p.build_result(msg.id, result)

    def _take_injected(self, method: str) -> _Injected | None:
        inj = self._injected.get(method)
        if inj is None:
            return None
        if inj.remaining is not None:
            inj.remaining -= 1
            if inj.remaining <= 0:
                del self._injected[method]
        return inj

    # ------------------------------------------------------------------ methods
    def _build_handlers(self) -> dict[str, Callable[[dict[str, Any]], Any]]:
        version = p.INTERFACE_VERSION_CODE
        return {
            "SystemInfo.getInterfaceVersionCode": lambda _: version,
            "SystemInfo.getControlSoftwareFullVersion": lambda _: "cellctl ARCS emulator 0.24.0",
            "getRobotNames": lambda _: [self.config.robot_name],
            "getAxisNames": lambda _: [],
            "RobotState.getJointPositions": lambda _: [
                float(x) for x in self._plant.joint_positions_rad()
            ],
            "RobotState.getJointCurrents": lambda _: self._joint_currents_a(),
            "RobotState.getRobotModeType": lambda _: self._robot_mode.value,
            "RobotState.getSafetyModeType": lambda _: self._safety_mode.value,
            "RobotState.isPowerOn": lambda _: self._powered(),
            "RobotManage.poweron": self._poweron,
            "RobotManage.startup": self._startup,
            "RobotManage.poweroff": self._poweroff,
            "RobotManage.setUnlockProtectiveStop": self._unlock,
            "MotionControl.moveJoint": self._move_joint,
            "MotionControl.getExecId": lambda _: (
                self._segment.motion.exec_id if self._segment is not None else -1
            ),
            "MotionControl.getQueueSize": lambda _: len(self._queue),
            "MotionControl.stopJoint": lambda prm: self._stop_joint(_num(prm, "acc")),
            "MotionControl.stopMove": lambda _: self._stop_joint(1e3),
            "MotionControl.setServoMode": self._set_servo_mode,
            "MotionControl.isServoModeEnabled": lambda _: self._servo_enabled,
            "MotionControl.servoJoint": self._servo_joint,
            "MotionControl.setSpeedFraction": self._set_speed_fraction,
            "MotionControl.getSpeedFraction": lambda _: self._speed_fraction,
            "IoControl.setStandardDigitalOutput": lambda prm: _set_bit(self._do, prm),
            "IoControl.getStandardDigitalOutput": lambda prm: self._do[_index(prm, self._do)],
            "IoControl.getStandardDigitalOutputs": lambda _: _mask(self._do),
            "IoControl.getStandardDigitalOutputNum": lambda _: len(self._do),
            "IoControl.getStandardDigitalInput": lambda prm: self._di[_index(prm, self._di)],
            "IoControl.getStandardDigitalInputs": lambda _: _mask(self._di),
            "IoControl.getStandardDigitalInputNum": lambda _: len(self._di),
            "IoControl.setToolDigitalOutput": lambda prm: _set_bit(self._tool_do, prm),
            "IoControl.getToolDigitalOutput": lambda prm: self._tool_do[_index(prm, self._tool_do)],
            "IoControl.getToolDigitalOutputNum": lambda _: len(self._tool_do),
        }

    def _joint_currents_a(self) -> list[float]:
        """The joint motors' currents now: torque over torque constant, plus noise."""
        torque = np.asarray(self._plant.joint_torques_nm(), dtype=np.float64)
        with self._lock:
            noise = self._noise.normal(0.0, self.config.current_noise_a, torque.shape)
        per_amp = np.asarray(self.config.torque_per_amp_nm, dtype=np.float64)
        return [float(x) for x in torque / per_amp + noise]

    def _powered(self) -> bool:
        return self._robot_mode not in (p.RobotMode.POWER_OFF, p.RobotMode.POWER_OFFING)

    def _poweron(self, _: dict[str, Any]) -> int:
        if self._robot_mode is p.RobotMode.POWER_OFF:
            self._robot_mode = p.RobotMode.IDLE
        return p.ReturnCode.OK

    def _startup(self, _: dict[str, Any]) -> int:
        if self._robot_mode is p.RobotMode.POWER_OFF:
            return p.ReturnCode.NOT_RUNNING
        self._robot_mode = p.RobotMode.RUNNING
        return p.ReturnCode.OK

    def _poweroff(self, _: dict[str, Any]) -> int:
        self._halt()
        self._robot_mode = p.RobotMode.POWER_OFF
        return p.ReturnCode.OK

    def _unlock(self, _: dict[str, Any]) -> int:
        if self._safety_mode is p.SafetyMode.PROTECTIVE_STOP:
            self._safety_mode = p.SafetyMode.NORMAL
        return p.ReturnCode.OK

    def _motion_refused(self) -> int | None:
        if self._robot_mode is not p.RobotMode.RUNNING:
            return p.ReturnCode.NOT_RUNNING
        if self._safety_mode not in p.MOTION_SAFETY_MODES:
            return p.ReturnCode.BAD_STATE
        return None

    def _move_joint(self, prm: dict[str, Any]) -> int:
        q = _joints(prm, "q")
        speed, accel = _num(prm, "v"), _num(prm, "a")
        duration = float(prm.get("duration", 0.0))
        if q is None or not self._in_limits(q) or speed <= 0.0 or accel <= 0.0 or duration < 0.0:
            return p.ReturnCode.NEG_INVALID_ARGUMENT
        refused = self._motion_refused()
        if refused is not None:
            return refused
        if self._servo_enabled:
            return p.ReturnCode.BUSY
        if len(self._queue) >= self.config.queue_capacity:
            return p.ReturnCode.QUEUE_FULL
        self._queue.append(_Motion(self._next_id, np.asarray(q), speed, accel, duration))
        self._next_id += 1
        return p.ReturnCode.OK

    def _in_limits(self, q: Sequence[float]) -> bool:
        lim = self.config.limits
        return all(lo <= x <= hi for x, lo, hi in zip(q, lim.lower_rad, lim.upper_rad, strict=True))

    def _stop_joint(self, acc: float) -> int:
        if acc <= 0.0:
            return p.ReturnCode.NEG_INVALID_ARGUMENT
        now_ns = time.monotonic_ns()
        self._stop_requested_ns.append(now_ns)
        self._queue.clear()
        if (self._servo_queue or self._servo_seg is not None) and self._segment is None:
            self._stop_rest_ns.append(now_ns)  # servo: the targets are dropped, the arm holds
        self._drop_servo()
        if self._segment is not None:
            self._segment.stop_decel = acc
        return p.ReturnCode.OK

    def _set_servo_mode(self, prm: dict[str, Any]) -> int:
        enable = prm["enable"]
        if not isinstance(enable, bool):
            raise TypeError("enable must be a bool")
        if enable and (self._segment is not None or self._queue):
            return p.ReturnCode.BUSY
        self._servo_enabled = enable
        self._drop_servo()
        return p.ReturnCode.OK

    def _drop_servo(self) -> None:
        self._servo_queue.clear()
        self._servo_seg = None
        self._servo_last = None

    def _servo_joint(self, prm: dict[str, Any]) -> int:
        q = _joints(prm, "q")
        if q is None:
            return p.ReturnCode.NEG_INVALID_ARGUMENT
        refused = self._motion_refused()
        if refused is not None:
            return refused
        if not self._servo_enabled:
            return p.ReturnCode.NOT_RUNNING
        t = float(prm.get("t", 0.005))
        if not (math.isfinite(t) and t > 0.0):
            return p.ReturnCode.NEG_INVALID_ARGUMENT
        if len(self._servo_queue) >= self.config.servo_buffer:
            return p.ReturnCode.QUEUE_FULL
        lim = self.config.limits
        self._servo_queue.append((np.clip(np.asarray(q), lim.lower_rad, lim.upper_rad), t))
        return p.ReturnCode.OK

    def _set_speed_fraction(self, prm: dict[str, Any]) -> int:
        fraction = _num(prm, "fraction")
        if not 0.0 <= fraction <= 1.0:
            return p.ReturnCode.NEG_INVALID_ARGUMENT
        self._speed_fraction = fraction
        return p.ReturnCode.OK

    # ------------------------------------------------------------------ motion
    def _halt(self) -> None:
        """Stop at once (protective stop, power off): no deceleration, no queue."""
        self._queue.clear()
        self._segment = None
        self._drop_servo()

    def _on_plant_step(self) -> None:
        """One interpolation tick on the plant's step (its lock held). The emulator's lock
        is only tried: an RPC thread holding it may be waiting for the plant's lock, and
        the step must not wait for it (the next step catches up by the clock)."""
        if self._stop.is_set() or not self._lock.acquire(blocking=False):
            return
        try:
            now = float(self._plant.clock_s())  # type: ignore[attr-defined]
            last, self._step_last = self._step_last, now
            if last is None or now <= last:
                return
            moved = self._advance(min(now - last, 0.05))
            q = self._q_cmd.copy()
        finally:
            self._lock.release()
        if moved:
            self._plant.command_joint_positions_rad(q.tolist())

    def _motion_loop(self) -> None:
        # The plant's own clock where it has one (the simulated world's time), else the
        # wall clock: the controller's interpolator runs on the time the arm moves in.
        clock = getattr(self._plant, "clock_s", None) or time.monotonic
        last = clock()
        while not self._stop.wait(self.config.tick_s):
            now = clock()
            dt = min(now - last, 0.05)
            if dt <= 0.0:
                continue
            last = now
            with self._lock:
                moved = self._advance(dt)
                q = self._q_cmd.copy()
            if moved:
                self._plant.command_joint_positions_rad(q.tolist())

    def _advance(self, dt: float) -> bool:
        if self._servo_enabled:
            return self._advance_servo(dt)
        if self._segment is None:
            if not self._queue:
                return False
            self._segment = self._plan(self._queue.popleft())
        seg = self._segment
        if seg.stop_decel is not None:
            seg.s_dot = max(seg.s_dot - seg.stop_decel * dt, 0.0)
            seg.s = min(seg.s + seg.s_dot * dt, seg.length_rad)
            done = seg.s_dot <= 0.0 or seg.s >= seg.length_rad
        else:
            remaining = seg.length_rad - seg.s
            # Brake when the remaining path equals the stopping distance, else speed up.
            if seg.s_dot**2 / (2.0 * seg.a_max) >= remaining:
                seg.s_dot = max(seg.s_dot - seg.a_max * dt, 0.0)
            else:
                seg.s_dot = min(seg.s_dot + seg.a_max * dt, seg.v_max)
            seg.s = min(seg.s + max(seg.s_dot, seg.a_max * dt * 0.5) * dt, seg.length_rad)
            done = seg.s >= seg.length_rad - 1e-12
        self._q_cmd = seg.q0 + seg.dq * (seg.s / seg.length_rad if seg.length_rad > 0 else 1.0)
        if done:
            self._segment = None
            if seg.stop_decel is not None:
                self._stop_rest_ns.append(time.monotonic_ns())
        return True

    def _advance_servo(self, dt: float) -> bool:
        """Spend dt of the plant's clock on the buffered targets, each over its own t."""
        vmax = np.asarray(self.config.limits.max_speed_rad_s)
        moved, left = False, dt
        while left > 1e-12:
            if self._servo_seg is None:
                if not self._servo_queue:
                    # The buffer ran dry: go on to the last target (one the speed limit
                    # held back) and hold it there.
                    if self._servo_last is not None and np.any(self._servo_last != self._q_cmd):
                        step = vmax * left
                        d = np.clip(self._servo_last - self._q_cmd, -step, step)
                        self._q_cmd = self._q_cmd + d
                        moved = True
                    break
                q_to, t = self._servo_queue.popleft()
                self._servo_seg = [self._q_cmd.copy(), q_to, t, 0.0]
                self._servo_last = q_to
            q0, q1, t_seg, t_done = self._servo_seg
            use = min(left, t_seg - t_done)
            t_done += use
            left -= use
            q_want = q0 + (q1 - q0) * (t_done / t_seg)
            step = vmax * use
            self._q_cmd = self._q_cmd + np.clip(q_want - self._q_cmd, -step, step)
            moved = True
            if t_done >= t_seg - 1e-12:
                self._servo_seg = None
            else:
                self._servo_seg[3] = t_done
        return moved

    def _plan(self, motion: _Motion) -> _Segment:
        dq = motion.q_goal - self._q_cmd
        abs_dq = np.abs(dq)
        length = float(abs_dq.max())
        v_joint = np.asarray(self.config.limits.max_speed_rad_s)
        v = motion.speed_rad_s * max(self._speed_fraction, 1e-3)
        a = min(motion.accel_rad_s2, self.config.max_acceleration_rad_s2)
        if length > 0.0:
            # The leading axis moves at v; every axis stays inside its own speed limit.
            ratio = abs_dq / length
            moving = ratio > 1e-9
            v = min(v, float(np.min(v_joint[moving] / ratio[moving])))
            if motion.duration_s > 0.0:
                v = min(v, length / motion.duration_s)
        return _Segment(motion, self._q_cmd.copy(), dq, length, max(v, 1e-6), max(a, 1e-6))


def _close_quietly(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    sock.close()


def _num(prm: dict[str, Any], key: str) -> float:
    value = prm[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise TypeError(f"{key} must be a finite number")
    return float(value)


def _joints(prm: dict[str, Any], key: str) -> list[float] | None:
    value = prm[key]
    if not isinstance(value, list) or len(value) != _DOF:
        return None
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
        return None
    q = [float(x) for x in value]
    return q if all(math.isfinite(x) for x in q) else None


def _index(prm: dict[str, Any], bits: Sequence[bool]) -> int:
    index = prm["index"]
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(bits):
        raise IndexError(f"index {index!r} outside 0..{len(bits) - 1}")
    return index


def _set_bit(bits: list[bool], prm: dict[str, Any]) -> int:
    value = prm["value"]
    try:
        index = _index(prm, bits)
    except IndexError:
        return p.ReturnCode.NEG_INVALID_ARGUMENT
    if not isinstance(value, bool):
        raise TypeError("value must be a bool")
    bits[index] = value
    return p.ReturnCode.OK


def _mask(bits: Sequence[bool]) -> int:
    return sum(1 << i for i, b in enumerate(bits) if b)


class AuboEmulatorProcess:
    """The emulator in a child process, on a ``KinematicJointPlant`` at ``q0_rad``.

    The vendor SDK holds the GIL for the whole of each call, so an SDK client cannot
    be answered by an emulator thread of its own process; SDK tests use this. Control
    calls (fault injection, counters) go over a pipe: ``control("set_silent", True)``
    calls the child emulator's method, ``control("calls")`` reads an attribute.
    """

    def __init__(
        self, config: AuboEmulatorConfig | None = None, q0_rad: Sequence[float] = (0.0,) * _DOF
    ) -> None:
        self.config = config or AuboEmulatorConfig()
        self._q0 = tuple(float(x) for x in q0_rad)
        self._proc: Any = None
        self._conn: Any = None
        self._port = 0

    @property
    def port(self) -> int:
        """The TCP port the child listens on."""
        return self._port

    def start(self, timeout_s: float = 20.0) -> None:
        """Spawn the child and wait for its port."""
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_child_main, args=(child, self.config, self._q0), daemon=True
        )
        self._proc.start()
        self._conn = parent
        if not parent.poll(timeout_s):
            self.stop()
            raise RuntimeError("AUBO emulator process did not start")
        self._port = int(parent.recv())

    def control(self, name: str, *args: Any) -> Any:
        """Call a method of (or read an attribute of) the child's emulator."""
        self._conn.send((name, args))
        ok, value = self._conn.recv()
        if not ok:
            raise RuntimeError(f"emulator control {name} failed: {value}")
        return value

    def stop(self) -> None:
        """Stop the child's emulator and the child."""
        if self._proc is None:
            return
        try:
            if self._proc.is_alive():
                self._conn.send(("__stop__", ()))
            self._proc.join(timeout=5.0)
        finally:
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
            self._conn.close()
            self._proc = None

    def __enter__(self) -> AuboEmulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _child_main(conn: Any, config: AuboEmulatorConfig, q0: tuple[float, ...]) -> None:
    from drivers.sim.plants import KinematicJointPlant

    emulator = AuboEmulator(KinematicJointPlant(q0), config)
    emulator.start()
    conn.send(emulator.port)
    try:
        while True:
            try:
                name, args = conn.recv()
            except EOFError:
                return
            if name == "__stop__":
                return
            try:
                attr = getattr(emulator, name)
                value = attr(*args) if callable(attr) else attr
                if isinstance(value, collections.Counter):
                    value = dict(value)
                conn.send((True, value))
            except Exception as exc:  # reported to the parent, which raises
                conn.send((False, repr(exc)))
    finally:
        emulator.stop()
