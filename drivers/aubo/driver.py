"""``AuboArm``: the AUBO i5 as an ``Arm`` and a ``DigitalOut``, over the ARCS RPC.

``move_path`` queues one ``moveJoint`` per waypoint (refilling the planning queue as it
drains) and polls ``getExecId``/``getQueueSize`` every ``poll_period_s`` until the arm
is idle at the last waypoint; or, with ``use_servo``, streams ruckig output through
``servoJoint`` (``drivers.aubo.servo``). It blocks; states call it with a timeout.

Return codes (``drivers.aubo.protocol.ReturnCode``) become outcomes or errors:
queue full / busy -> retried (bounded while the arm is idle); not running / bad safety
state when queueing -> ``DriverError``; a fault mid-motion (protective stop, robot mode
no longer Running) -> ``MotionResult(FAULT)``; controller timeout or no answer ->
``DriverTimeout``; refused connection -> ``DeviceUnavailable``.

``stop_now`` only sets events: a stop thread sends ``stopJoint`` over a second,
dedicated session, so a stop never waits behind the motion loop's requests. It
decelerates at ``stop_deceleration_rad_s2`` (the controlled stop).

``halt_now`` (the emergency halt) sets the same events and a latch; while the latch is
on, the stop thread sends ``stopMove(quick=True, all_tasks=True)`` instead: the ARCS
SDK's quick stop, the fastest stop its RPC offers short of ``poweroff`` (which drops
power and needs a ``startup`` before the next move). The SDK has no software
emergency-stop call; its e-stop is the safety circuit. The emulator brakes a quick stop
at 1000 rad/s² (``stopJoint`` brakes at the requested ``acc``). Once the motion loop has
seen the halt it sends one more quick stop on its own session, after its last
``moveJoint``, so a motion queued while the first was on its way is dropped too. Every
``move_path`` ends ``STOPPED`` at once, and sends nothing, until ``release_halt``; a
halt released before the stop thread sent its quick stop sends nothing.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import DeviceUnavailable, DriverError, DriverProtocolError, DriverTimeout
from drivers.aubo import protocol as p
from drivers.aubo.config import AuboConfig
from drivers.aubo.link import AuboLink, CodecLink, SdkLink, check_return_code, joints_from
from drivers.aubo.servo import ServoStreamer
from drivers.base import (
    HALT_DETAIL,
    HALT_LATCHED_DETAIL,
    ArmStatus,
    JointPath,
    MotionOutcome,
    MotionResult,
    as_q_tuple,
)

log = structlog.get_logger()

_MC = "MotionControl"
_QUICK_STOP = {"quick": True, "all_tasks": True}  # stopMove: the SDK's fastest stop


def sdk_available() -> bool:
    """Whether the vendor SDK (``pip install "cellctl[aubo]"``, CPython 3.11 only) imports."""
    import importlib.util

    return importlib.util.find_spec("pyaubo_sdk") is not None


def make_link(config: AuboConfig) -> AuboLink:
    """The link the config asks for; ``link = "sdk"`` without the SDK installed falls back
    to our own codec (the same wire format), and says so in the log."""
    if config.link == "codec":
        return CodecLink(config.name)
    if not sdk_available():
        log.warning(
            "aubo_sdk_missing_using_codec",
            device=config.name,
            hint='pip install "cellctl[aubo]" (CPython 3.11) for the vendor SDK',
        )
        return CodecLink(config.name)
    return SdkLink(config.name)


class AuboArm:
    """AUBO i5 driver; construct, ``connect(timeout_s)``, use, ``close()``."""

    def __init__(self, config: AuboConfig) -> None:
        self.config = config
        self.name = config.name
        self._link: AuboLink | None = None
        self._stop_link: AuboLink | None = None
        self._stop_requested = threading.Event()  # seen by the motion loops
        self._path_timeout_s = 0.0
        self._stop_pending = threading.Event()  # consumed by the stop thread
        self._halted = threading.Event()  # halt_now's latch; only release_halt lifts it
        self._brake_lock = threading.Lock()  # held only to set or take _brake_pending
        self._brake_pending = False  # a stop_now the stop thread has not yet sent
        self._closing = threading.Event()
        self._stop_thread: threading.Thread | None = None
        self._outputs = dict(config.digital_outputs)
        # The last streamed path's planned time (its targets x the servo period): the move's
        # log line sets its measured time beside it (what settling and start-up cost).
        self._planned_s: float | None = None

    # ---------------------------------------------------------------- lifecycle
    def connect(self, timeout_s: float) -> None:
        """Open both sessions, log in, check (or bring up) power and safety state."""
        cfg = self.config
        if self._link is not None:
            self.close()
        deadline = time.monotonic() + timeout_s
        link, stop_link = make_link(cfg), make_link(cfg)
        request_s = min(cfg.timeout_s, timeout_s)
        try:
            for each in (link, stop_link):
                each.connect(cfg.host, cfg.port, request_s)
                each.login(cfg.user, cfg.password)
        except Exception:
            link.close()
            stop_link.close()
            raise
        self._link, self._stop_link = link, stop_link
        try:
            self._bring_up(deadline, timeout_s)
        except Exception:
            self.close()
            raise
        self._closing.clear()
        with self._brake_lock:
            self._brake_pending = False  # a stop_now from before the link has nothing to stop
        self._stop_thread = threading.Thread(
            target=self._stop_loop, name=f"{self.name}-stop", daemon=True
        )
        self._stop_thread.start()
        log.info(
            "aubo_connected",
            device=self.name,
            host=cfg.host,
            port=cfg.port,
            link=cfg.link,
            q_rad=as_q_tuple(self.joint_positions_rad()),
        )

    def _bring_up(self, deadline: float, timeout_s: float) -> None:
        mode = self._robot_mode()
        if mode is not p.RobotMode.RUNNING:
            if not self.config.startup_on_connect:
                raise DriverError(f"robot mode is {mode.value}, not Running", self.name)
            log.info("aubo_startup_requested", device=self.name, robot_mode=mode.value)
            if not self._call("RobotState", "isPowerOn", {}):
                check_return_code(self._call("RobotManage", "poweron", {}), "poweron", self.name)
            check_return_code(self._call("RobotManage", "startup", {}), "startup", self.name)
            while self._robot_mode() is not p.RobotMode.RUNNING:
                if time.monotonic() > deadline:
                    raise DriverTimeout("arm did not reach Running", self.name, timeout_s)
                time.sleep(self.config.poll_period_s)
        safety = self._safety_mode()
        if safety not in p.MOTION_SAFETY_MODES:
            raise DriverError(f"safety mode is {safety.value}", self.name)

    def close(self) -> None:
        """Stop streaming, end the stop thread, close both sessions; safe twice."""
        self._closing.set()
        self._stop_pending.set()
        thread, self._stop_thread = self._stop_thread, None
        if thread is not None:
            thread.join(timeout=2.0)
        for attr in ("_link", "_stop_link"):
            link = getattr(self, attr)
            setattr(self, attr, None)
            if link is not None:
                link.close()
        self._stop_pending.clear()

    def __enter__(self) -> AuboArm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------- state
    def status(self) -> ArmStatus:
        """Health and joints; ``connected=False`` (no raise) when the link is down."""
        if self._link is None:
            return ArmStatus(connected=False, enabled=False, q_rad=(), fault="not connected")
        try:
            mode, safety = self._robot_mode(), self._safety_mode()
            q = as_q_tuple(self.joint_positions_rad())
        except DeviceUnavailable as exc:
            return ArmStatus(connected=False, enabled=False, q_rad=(), fault=str(exc))
        except DriverError as exc:  # answering badly or not at all: linked but not usable
            return ArmStatus(connected=True, enabled=False, q_rad=(), fault=str(exc))
        enabled = mode is p.RobotMode.RUNNING and safety in p.MOTION_SAFETY_MODES
        fault = "" if enabled else f"robot mode {mode.value}, safety mode {safety.value}"
        return ArmStatus(connected=True, enabled=enabled, q_rad=q, fault=fault)

    def joint_positions_rad(self) -> NDArray[np.float64]:
        """Measured joint positions (rad), read-only."""
        q = np.asarray(joints_from(self._call("RobotState", "getJointPositions", {}), self.name))
        q.setflags(write=False)
        return q

    def joint_torques_nm(self) -> NDArray[np.float64]:
        """The joints' motor torques now (N m): ``getJointCurrents`` times each joint's
        ``torque_per_amp_nm``, read-only. Raises ``DriverProtocolError`` for an answer
        that is not six finite currents."""
        raw = self._call("RobotState", "getJointCurrents", {})
        amps = np.asarray(joints_from(raw, self.name), dtype=np.float64)
        if not np.isfinite(amps).all():
            raise DriverProtocolError("joint currents not finite", self.name, repr(raw).encode())
        tau = amps * np.asarray(self.config.torque_per_amp_nm, dtype=np.float64)
        tau.setflags(write=False)
        return tau

    def _robot_mode(self) -> p.RobotMode:
        value = self._call("RobotState", "getRobotModeType", {})
        try:
            return p.RobotMode(value)
        except ValueError:
            return p.RobotMode.NO_CONTROLLER

    def _safety_mode(self) -> p.SafetyMode:
        value = self._call("RobotState", "getSafetyModeType", {})
        try:
            return p.SafetyMode(value)
        except ValueError:
            return p.SafetyMode.UNDEFINED

    # ------------------------------------------------------------------ motion
    def move_path(self, path: JointPath, timeout_s: float) -> MotionResult:
        """Move through ``path``; FINISHED at the last waypoint, STOPPED, or FAULT."""
        waypoints = self._checked_waypoints(path)
        start = time.monotonic()
        deadline = start + timeout_s
        self._path_timeout_s = timeout_s  # what a timeout of this path reports
        self._stop_requested.clear()
        self._planned_s = None
        if self._halted.is_set():  # after the clear: halt_now sets the latch first
            q = as_q_tuple(self.joint_positions_rad())
            return MotionResult(
                MotionOutcome.STOPPED, q, time.monotonic() - start, HALT_LATCHED_DETAIL
            )
        try:
            if self.config.use_servo:
                outcome, detail = self._servo_path(waypoints, path, deadline)
            else:
                outcome, detail = self._queued_path(
                    waypoints, path.max_speed_scale, deadline, path.max_accel_scale
                )
                if path.then is not None and outcome is MotionOutcome.FINISHED:
                    # Queued moves stop at their ends: the line follows once the gate is set.
                    outcome, detail = self._queued_then(path, deadline)
        except DriverError:
            self.stop_now()  # never leave queued motion running behind an error
            raise
        q = as_q_tuple(self.joint_positions_rad())
        duration_s = time.monotonic() - start
        err_rad = float(np.max(np.abs(np.asarray(q) - np.asarray(path.final_rad))))
        log.info(
            "aubo_move_done",
            device=self.name,
            outcome=outcome.value,
            label=path.label,
            duration_s=round(duration_s, 4),
            planned_s=None if self._planned_s is None else round(self._planned_s, 4),
            err_rad=err_rad,
            detail=detail,
        )
        return MotionResult(outcome=outcome, q_rad=q, duration_s=duration_s, detail=detail)

    def _checked_waypoints(self, path: JointPath) -> NDArray[np.float64]:
        if path.then is not None:
            self._checked_waypoints(path.then)
        cfg = self.config
        wps = np.asarray(path.waypoints_rad, dtype=np.float64)
        if wps.ndim != 2 or wps.shape[0] == 0 or wps.shape[1] != len(cfg.lower_rad):
            raise DriverError(f"path needs shape (n, 6), got {wps.shape}", self.name)
        if not np.all(np.isfinite(wps)):
            raise DriverError("path holds non-finite joint values", self.name)
        if np.any(wps < np.asarray(cfg.lower_rad)) or np.any(wps > np.asarray(cfg.upper_rad)):
            raise DriverError("path leaves the joint limits", self.name)
        if not 0.0 < path.max_speed_scale <= 1.0:
            raise DriverError("max_speed_scale must lie in (0, 1]", self.name)
        if not 0.0 < path.max_accel_scale <= 1.0:
            raise DriverError("max_accel_scale must lie in (0, 1]", self.name)
        return wps

    def _queued_path(
        self,
        waypoints: NDArray[np.float64],
        scale: float,
        deadline: float,
        accel_scale: float = 1.0,
    ) -> tuple[MotionOutcome, str]:
        cfg = self.config
        speed = min(cfg.max_velocity_rad_s) * scale
        accel = min(cfg.max_acceleration_rad_s2) * accel_scale
        pending = [w.tolist() for w in waypoints]
        idle_retries = 0
        seen_running = False
        idle_since: float | None = None
        while True:
            if self._stop_requested.is_set():
                detail = self._stopped_detail()
                return self._await_rest(deadline), detail
            if time.monotonic() > deadline:
                raise DriverTimeout("path not done in time", self.name, self._path_timeout_s)
            exec_id = int(self._call(_MC, "getExecId", {}))
            seen_running = seen_running or exec_id != -1
            if pending:
                params = {
                    "q": pending[0],
                    "a": accel,
                    "v": speed,
                    "blend_radius": 0.0,
                    "duration": 0.0,
                }
                if not check_return_code(
                    self._call(_MC, "moveJoint", params), "moveJoint", self.name
                ):
                    pending.pop(0)
                    idle_retries = 0
                    continue
                # Queue full or busy: wait; count only the waits while nothing runs.
                idle_retries += exec_id == -1
                if idle_retries > cfg.busy_retries:
                    raise DriverError("planning queue stays full while the arm is idle", self.name)
                log.debug("aubo_queue_full_waited", device=self.name, retries=idle_retries)
            elif exec_id == -1 and int(self._call(_MC, "getQueueSize", {})) == 0:
                q = np.asarray(
                    joints_from(self._call("RobotState", "getJointPositions", {}), self.name)
                )
                if float(np.max(np.abs(q - waypoints[-1]))) <= cfg.goal_tolerance_rad:
                    return MotionOutcome.FINISHED, ""
                fault = self._motion_fault()
                if fault:
                    return MotionOutcome.FAULT, fault
                now = time.monotonic()
                idle_since = now if idle_since is None else idle_since
                if seen_running and now - idle_since > cfg.settle_s:
                    return MotionOutcome.FAULT, "motion ended short of the last waypoint"
            else:
                idle_since = None
            time.sleep(cfg.poll_period_s)

    def _stopped_detail(self) -> str:
        """Why a motion loop stopped; after a halt, one more quick stop on this session,
        after the last ``moveJoint`` it sent (which may have crossed the stop thread's)."""
        if not self._halted.is_set():
            return "stop requested"
        try:
            check_return_code(self._call(_MC, "stopMove", _QUICK_STOP), "stopMove", self.name)
        except DriverError as exc:  # the stop thread's quick stop went out before this one
            log.error("aubo_halt_failed", device=self.name, reason=str(exc))
        return HALT_DETAIL

    def _motion_fault(self) -> str:
        mode, safety = self._robot_mode(), self._safety_mode()
        if mode is not p.RobotMode.RUNNING:
            return f"robot mode {mode.value}"
        if safety not in p.MOTION_SAFETY_MODES:
            return f"safety mode {safety.value}"
        return ""

    def _await_rest(self, deadline: float) -> MotionOutcome:
        """After a stop: wait (bounded) for the controller to report the arm idle."""
        end = min(deadline, time.monotonic() + self.config.settle_s + self.config.timeout_s)
        while time.monotonic() < end:
            if int(self._call(_MC, "getExecId", {})) == -1:
                break
            time.sleep(self.config.poll_period_s)
        return MotionOutcome.STOPPED

    def _queued_then(self, path: JointPath, deadline: float) -> tuple[MotionOutcome, str]:
        """After a queued move: wait for ``path.then_gate``, then queue ``path.then``."""
        then, gate = path.then, path.then_gate
        assert then is not None
        while gate is not None and not gate.wait(self.config.poll_period_s):
            if self._stop_requested.is_set():
                return MotionOutcome.STOPPED, self._stopped_detail()
            if time.monotonic() > deadline:
                raise DriverTimeout(
                    "the path waited at its join for what it goes on after",
                    self.name,
                    self._path_timeout_s,
                )
        wps = np.asarray(then.waypoints_rad, dtype=np.float64)
        return self._queued_path(wps, then.max_speed_scale, deadline, then.max_accel_scale)

    def _servo_path(
        self, waypoints: NDArray[np.float64], path: JointPath, deadline: float
    ) -> tuple[MotionOutcome, str]:
        cfg = self.config
        code = self._call(_MC, "setServoMode", {"enable": True})
        if check_return_code(code, "setServoMode", self.name):
            raise DriverError("servo mode refused: a queued motion is running", self.name)

        def send(q: list[float]) -> bool:
            params = {
                "q": q,
                "a": 0.0,
                "v": 0.0,
                "t": cfg.servo_period_s,
                "lookahead_time": cfg.servo_lookahead_s,
                "gain": cfg.servo_gain,
            }
            return check_return_code(self._call(_MC, "servoJoint", params), "servoJoint", self.name)

        def read_q() -> list[float]:
            return joints_from(self._call("RobotState", "getJointPositions", {}), self.name)

        streamer = ServoStreamer(cfg, send, read_q)
        try:
            run = streamer.run(
                waypoints.tolist(),
                path.max_speed_scale,
                deadline,
                self._stop_requested,
                path.max_accel_scale,
                path.free,
                path.then,
                path.then_gate,
            )
        except DriverError as exc:
            fault = self._motion_fault()
            if fault and not isinstance(exc, DriverTimeout):
                return MotionOutcome.FAULT, f"{fault}: {exc}"
            raise
        finally:
            try:
                self._call(_MC, "setServoMode", {"enable": False})
            except DriverError as exc:
                log.warning("aubo_servo_mode_not_left", device=self.name, reason=str(exc))
        self._planned_s = run.cycles * cfg.servo_period_s
        log.debug(
            "aubo_servo_streamed", device=self.name, cycles=run.cycles, late_cycles=run.late_cycles
        )
        if run.outcome is MotionOutcome.STOPPED:
            return run.outcome, self._stopped_detail()
        return run.outcome, run.detail

    def stop_now(self) -> None:
        """Request a controlled stop; thread-safe, returns at once."""
        self._stop_requested.set()
        with self._brake_lock:
            self._brake_pending = True
        self._stop_pending.set()

    def halt_now(self) -> None:
        """Emergency halt: a quick ``stopMove`` from the stop thread, the motion ends
        ``STOPPED``; latched until ``release_halt``. Thread-safe, returns at once."""
        self._halted.set()  # first: move_path and the stop thread read it
        self._stop_requested.set()
        self._stop_pending.set()

    def release_halt(self) -> None:
        """Let ``move_path`` move again after ``halt_now`` (the operator's reset)."""
        self._halted.clear()

    def _stop_loop(self) -> None:
        while True:
            self._stop_pending.wait()
            if self._closing.is_set():
                return
            self._stop_pending.clear()
            link = self._stop_link
            if link is None:
                continue
            with self._brake_lock:
                brake, self._brake_pending = self._brake_pending, False
            try:
                if self._halted.is_set():  # a halt, or a stop while halted: the quick stop
                    code = link.call(_MC, "stopMove", _QUICK_STOP)
                    check_return_code(code, "stopMove", self.name)
                    log.info("aubo_halt_sent", device=self.name, **_QUICK_STOP)
                    continue
                if not brake:  # a halt released before it went out: nothing to stop
                    continue
                acc = {"acc": self.config.stop_deceleration_rad_s2}
                check_return_code(link.call(_MC, "stopJoint", acc), "stopJoint", self.name)
                log.info(
                    "aubo_stop_sent",
                    device=self.name,
                    deceleration_rad_s2=self.config.stop_deceleration_rad_s2,
                )
            except DriverError as exc:
                log.error("aubo_stop_failed", device=self.name, reason=str(exc))

    # ------------------------------------------------------------------ outputs
    def set_output(self, name: str, value: bool) -> None:
        """Set a named standard digital output."""
        index = self._output_index(name)
        params = {"index": index, "value": bool(value)}
        code = self._call("IoControl", "setStandardDigitalOutput", params)
        if check_return_code(code, "setStandardDigitalOutput", self.name):
            raise DriverError(f"output {name} busy", self.name)

    def outputs(self) -> dict[str, bool]:
        """Values of every configured output, read in one request."""
        mask = self._call("IoControl", "getStandardDigitalOutputs", {})
        if isinstance(mask, bool) or not isinstance(mask, int):
            raise DriverError(f"output mask {mask!r} is not an int", self.name)
        return {name: bool(mask >> index & 1) for name, index in self._outputs.items()}

    def _output_index(self, name: str) -> int:
        try:
            return self._outputs[name]
        except KeyError:
            raise DriverError(f"no digital output named {name!r}", self.name) from None

    def _call(self, iface: str, method: str, params: dict[str, Any]) -> Any:
        link = self._link
        if link is None:
            raise DeviceUnavailable("not connected", self.name)
        return link.call(iface, method, params)
