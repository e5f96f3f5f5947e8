"""Streaming a timed joint path as ``servoJoint`` targets.

The path from the measured joints through every waypoint is timed once as one motion
(``planning.trajectory.time_move``: a sampled line by ``time_path``, the cubic spline
through the waypoints over joint-space arc length with a jerk-limited ruckig profile
along it inside every joint's velocity, acceleration and jerk limit; a free move's via
points by per-joint ruckig through them), so the interior waypoints are passed, not
stopped at; a collision check of the move looks at the same curve
(``planning.trajectory.path_geometry``). Each sample is sent with ``servoJoint(q, 0, 0,
servo_period_s, lookahead, gain)`` every ``servo_period_s``; the loop runs in the
caller's thread (the driver's ``move_path``), paced on a monotonic clock; it stops on
``stop`` and on the deadline.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import structlog

from common.errors import DriverError, DriverTimeout, PlanningError
from drivers.aubo.config import AuboConfig
from drivers.base import JointPath, MotionOutcome
from planning.trajectory import MotionLimits, brake_on_line, time_move, time_through

log = structlog.get_logger()


@dataclass(frozen=True)
class ServoRun:
    """How a streamed path ended and how many targets were sent."""

    outcome: MotionOutcome
    cycles: int
    late_cycles: int
    detail: str = ""


class ServoStreamer:
    """Streams a joint path as ruckig-timed ``servoJoint`` targets.

    ``send(q)`` sends one target and returns True when the controller asks to resend
    it later (buffer full); ``read_q()`` reads the measured joints.
    """

    def __init__(
        self,
        config: AuboConfig,
        send: Callable[[list[float]], bool],
        read_q: Callable[[], list[float]],
    ) -> None:
        self._cfg = config
        self._send = send
        self._read_q = read_q
        self._limit_s = 0.0
        self._cycles = self._late = 0

    def run(
        self,
        waypoints: Sequence[Sequence[float]],
        speed_scale: float,
        deadline: float,
        stop: threading.Event,
        accel_scale: float = 1.0,
        free: bool = False,
        then: JointPath | None = None,
        gate: threading.Event | None = None,
    ) -> ServoRun:
        """Stream through ``waypoints``; ``deadline`` is on ``time.monotonic()``.

        ``speed_scale`` scales the velocity limits, ``accel_scale`` the acceleration
        limits and, by its 1.5th power, the jerk limits: a path run at s and s² is the
        full-speed motion slowed by s in time (every acceleration of it times s²).
        ``free``: the waypoints are via points (``JointPath.free``, ``time_move``).
        ``then``: a line the move runs on into without a stop (``JointPath.then``),
        entered once ``gate`` is set (``JointPath.then_gate``).
        """
        cfg = self._cfg
        self._limit_s = max(deadline - time.monotonic(), 0.0)  # what a timeout reports
        self._cycles = self._late = 0
        start = np.asarray(self._read_q(), dtype=np.float64)
        limits = self._limits(speed_scale, accel_scale)
        if then is None:
            return self._stream(self._timed(start, waypoints, limits, free), deadline, stop) or (
                self._settle(waypoints[-1], deadline, stop)
            )
        line_limits = self._limits(then.max_speed_scale, then.max_accel_scale)
        line = np.vstack([np.asarray(waypoints[-1], dtype=np.float64), then.waypoints_rad])
        try:
            through = time_through(
                np.vstack([start, waypoints]), line, limits, line_limits, cfg.servo_period_s
            )
        except PlanningError as exc:
            raise DriverError(f"servo path not timed: {exc}", cfg.name) from exc
        if through is None:  # not to be timed through the join: stop there
            log.info("aubo_through_stopped_at_join", device=cfg.name)
            run = self._stream(
                self._timed(start, waypoints, limits, free), deadline, stop
            ) or self._settle(waypoints[-1], deadline, stop)
            if run.outcome is not MotionOutcome.FINISHED:
                return run
            return self._wait(gate, deadline, stop) or self._follow(
                line[0], line[1:], line_limits, then.waypoints_rad[-1], deadline, stop
            )
        q = through.sampled.q_rad
        join = through.join_index
        cut_short = self._stream(q[:join], deadline, stop)
        if cut_short is not None:
            return cut_short
        if gate is None or gate.is_set():
            return self._stream(q[join - 1 :], deadline, stop) or self._settle(
                then.waypoints_rad[-1], deadline, stop
            )
        braked, rest = brake_on_line(through, cfg.servo_period_s)
        log.info("aubo_braked_at_join", device=cfg.name, join_speed=round(through.join_speed, 3))
        return (
            self._stream(np.vstack([q[join - 1], braked]), deadline, stop)
            or self._wait(gate, deadline, stop)
            or self._follow(rest[0], rest[1:], line_limits, then.waypoints_rad[-1], deadline, stop)
        )

    def _limits(self, speed_scale: float, accel_scale: float) -> MotionLimits:
        cfg = self._cfg
        return MotionLimits(
            tuple(v * speed_scale for v in cfg.max_velocity_rad_s),
            tuple(a * accel_scale for a in cfg.max_acceleration_rad_s2),
            tuple(j * accel_scale**1.5 for j in cfg.max_jerk_rad_s3),
        )

    def _follow(
        self,
        start: np.ndarray,
        waypoints: Sequence[Sequence[float]] | np.ndarray,
        limits: MotionLimits,
        goal: Sequence[float],
        deadline: float,
        stop: threading.Event,
    ) -> ServoRun:
        """Follow the line from ``start`` (at rest) through ``waypoints`` and settle at ``goal``."""
        if len(waypoints) == 0:
            return self._settle(goal, deadline, stop)
        samples = self._timed(start, waypoints, limits, False)
        return self._stream(samples, deadline, stop) or self._settle(goal, deadline, stop)

    def _wait(
        self, gate: threading.Event | None, deadline: float, stop: threading.Event
    ) -> ServoRun | None:
        """Wait at rest for ``gate``; None once it is set, else how the wait ended."""
        cfg = self._cfg
        while gate is not None and not gate.wait(cfg.servo_period_s):
            if stop.is_set():
                return ServoRun(MotionOutcome.STOPPED, self._cycles, self._late, "stop requested")
            if time.monotonic() > deadline:
                raise DriverTimeout(
                    "the path waited at its join for what it goes on after (the jaws)",
                    cfg.name,
                    self._limit_s,
                )
        return None

    def _stream(
        self, samples: np.ndarray, deadline: float, stop: threading.Event
    ) -> ServoRun | None:
        """Send ``samples[1:]`` (sample 0: where the arm is, or the last sent); None
        when all went out, else how it ended (stopped)."""
        cfg = self._cfg
        lower, upper = np.asarray(cfg.lower_rad), np.asarray(cfg.upper_rad)
        # The controller plays each target over servo_period_s from its buffer: the stream
        # keeps that buffer full (samples go out until it answers full, then one period's
        # wait), so a stall of this process shorter than the buffer never starves the arm.
        # ``late`` counts the refills that found the buffer no longer full after a wait
        # of more than two periods (the process was held up).
        full_since: float | None = None
        waited_at: float | None = None
        i = 1
        while i < len(samples):
            if stop.is_set():
                return ServoRun(MotionOutcome.STOPPED, self._cycles, self._late, "stop requested")
            now = time.monotonic()
            if now > deadline:
                raise DriverTimeout("servo path not done in time", cfg.name, self._limit_s)
            q = np.clip(samples[i], lower, upper).tolist()
            if self._send(q):  # the controller's buffer is full: send it again later
                full_since = now if full_since is None else full_since
                if now - full_since > cfg.servo_full_timeout_s:
                    raise DriverError(
                        f"servo buffer stayed full for {cfg.servo_full_timeout_s} s", cfg.name
                    )
                waited_at = time.monotonic()
                time.sleep(cfg.servo_period_s)
                continue
            if waited_at is not None and now - waited_at > 2.0 * cfg.servo_period_s:
                self._late += 1
            full_since = waited_at = None
            self._cycles += 1
            i += 1
        return None

    def _timed(
        self,
        start: np.ndarray,
        waypoints: Sequence[Sequence[float]] | np.ndarray,
        limits: MotionLimits,
        free: bool = False,
    ) -> np.ndarray:
        """The joints every servo period from ``start`` through ``waypoints``."""
        cfg = self._cfg
        path = np.vstack([start, waypoints])
        try:
            _, sampled = time_move(path, limits, cfg.servo_period_s, free=free)
        except PlanningError as exc:
            raise DriverError(f"servo path not timed: {exc}", cfg.name) from exc
        return np.asarray(sampled.q_rad)

    def _settle(self, goal: Sequence[float], deadline: float, stop: threading.Event) -> ServoRun:
        """Wait for the measured joints to reach the last target."""
        cfg = self._cfg
        settle_end = min(deadline, time.monotonic() + cfg.settle_s)
        err = float("inf")
        while time.monotonic() <= settle_end:
            if stop.is_set():
                return ServoRun(MotionOutcome.STOPPED, self._cycles, self._late, "stop requested")
            err = float(np.max(np.abs(np.asarray(self._read_q()) - np.asarray(goal))))
            if err <= cfg.goal_tolerance_rad:
                if self._late:
                    log.warning("aubo_servo_cycles_late", device=cfg.name, late_cycles=self._late)
                return ServoRun(MotionOutcome.FINISHED, self._cycles, self._late)
            time.sleep(cfg.poll_period_s)
        if time.monotonic() > deadline:
            raise DriverTimeout("servo path did not settle in time", cfg.name, self._limit_s)
        return ServoRun(
            MotionOutcome.FAULT,
            self._cycles,
            self._late,
            f"arm settled {err:.4f} rad from the goal",
        )
