"""Online jerk-limited streaming of ``servoJoint`` targets with ruckig.

One ``Ruckig(6, servo_period_s)`` is updated every period from the state it produced
the period before (position, velocity, acceleration carried across waypoints, which
are passed at rest), and each new position is sent with ``servoJoint(q, 0, 0,
servo_period_s, lookahead, gain)``. The loop runs in the caller's thread (the driver's
``move_path``), paced on a monotonic clock; it stops on ``stop`` and on the deadline.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import structlog
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from common.errors import DriverError, DriverTimeout
from drivers.aubo.config import AuboConfig
from drivers.base import MotionOutcome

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

    def run(
        self,
        waypoints: Sequence[Sequence[float]],
        speed_scale: float,
        deadline: float,
        stop: threading.Event,
        accel_scale: float = 1.0,
    ) -> ServoRun:
        """Stream through ``waypoints``; ``deadline`` is on ``time.monotonic()``."""
        cfg = self._cfg
        self._limit_s = max(deadline - time.monotonic(), 0.0)  # what a timeout reports
        dof = len(cfg.max_velocity_rad_s)
        otg = Ruckig(dof, cfg.servo_period_s)
        inp = InputParameter(dof)
        out = OutputParameter(dof)
        inp.current_position = list(self._read_q())
        inp.current_velocity = [0.0] * dof
        inp.current_acceleration = [0.0] * dof
        inp.max_velocity = [v * speed_scale for v in cfg.max_velocity_rad_s]
        inp.max_acceleration = [a * accel_scale for a in cfg.max_acceleration_rad_s2]
        inp.max_jerk = list(cfg.max_jerk_rad_s3)
        lower, upper = np.asarray(cfg.lower_rad), np.asarray(cfg.upper_rad)
        cycles = late = retries = 0
        next_t = time.monotonic()
        for target in waypoints:
            inp.target_position = list(target)
            inp.target_velocity = [0.0] * dof
            inp.target_acceleration = [0.0] * dof
            while True:
                if stop.is_set():
                    return ServoRun(MotionOutcome.STOPPED, cycles, late, "stop requested")
                if time.monotonic() > deadline:
                    raise DriverTimeout("servo path not done in time", cfg.name, self._limit_s)
                result = otg.update(inp, out)
                if result not in (Result.Working, Result.Finished):
                    raise DriverError(f"ruckig failed: {result}", cfg.name)
                q = np.clip(np.asarray(out.new_position), lower, upper).tolist()
                if self._send(q):
                    retries += 1
                    if retries > cfg.busy_retries:
                        raise DriverError("servo buffer stayed full", cfg.name)
                else:
                    retries = 0
                    out.pass_to_input(inp)
                    cycles += 1
                next_t += cfg.servo_period_s
                wait = next_t - time.monotonic()
                if wait > 0.0:
                    time.sleep(wait)
                elif wait < -cfg.servo_period_s:
                    late += 1
                    next_t = time.monotonic()
                if result == Result.Finished and retries == 0:
                    break
        return self._settle(waypoints[-1], deadline, stop, cycles, late)

    def _settle(
        self,
        goal: Sequence[float],
        deadline: float,
        stop: threading.Event,
        cycles: int,
        late: int,
    ) -> ServoRun:
        """Wait for the measured joints to reach the last target."""
        cfg = self._cfg
        settle_end = min(deadline, time.monotonic() + cfg.settle_s)
        err = float("inf")
        while time.monotonic() <= settle_end:
            if stop.is_set():
                return ServoRun(MotionOutcome.STOPPED, cycles, late, "stop requested")
            err = float(np.max(np.abs(np.asarray(self._read_q()) - np.asarray(goal))))
            if err <= cfg.goal_tolerance_rad:
                if late:
                    log.warning("aubo_servo_cycles_late", device=cfg.name, late_cycles=late)
                return ServoRun(MotionOutcome.FINISHED, cycles, late)
            time.sleep(cfg.poll_period_s)
        if time.monotonic() > deadline:
            raise DriverTimeout("servo path did not settle in time", cfg.name, self._limit_s)
        return ServoRun(
            MotionOutcome.FAULT, cycles, late, f"arm settled {err:.4f} rad from the goal"
        )
