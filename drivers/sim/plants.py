"""Seams between the device emulators and the simulated physics.

An emulator (RSI robot, AUBO controller, Modbus gripper) speaks the wire protocol and
moves a *plant*. The pybullet world provides plants attached to its robots and jaws;
the kinematic plants here stand in when an emulator runs without a world (its own
protocol tests). Plants are called from the emulator's thread; implementations lock.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray


class JointPlant(Protocol):
    """A position-controlled joint chain."""

    def joint_positions_rad(self) -> NDArray[np.float64]:
        """Measured joint positions (rad)."""

    def command_joint_positions_rad(self, q_rad: Sequence[float]) -> None:
        """Set the joint position setpoint (rad); the plant tracks it."""

    def joint_torques_nm(self) -> NDArray[np.float64]:
        """The torques the joints' motors apply now (N m): what holds the chain and its
        load against gravity."""


class JawPlant(Protocol):
    """A jaw pair (or one axis) driven toward a width with a force limit."""

    def command(self, width_m: float, force_n: float, speed_m_s: float) -> None:
        """Drive toward ``width_m`` at ``speed_m_s``, pushing with at most ``force_n``."""

    def advance(self, dt_s: float) -> None:
        """Advance the plant by ``dt_s`` (the world steps itself and may ignore this)."""

    def clock_s(self) -> float:
        """The plant's own time (s): the sum of ``advance`` steps, or the world's clock."""

    def width_m(self) -> float:
        """Current opening (m)."""

    def contact(self) -> bool:
        """True when the jaws stopped on an object before reaching the target."""

    def current_a(self) -> float:
        """Motor current (A), rising with the force pushed."""


class RobotWorld(Protocol):
    """What the world plants (``physics_plants``) use of ``world.SimWorld``: a robot's
    joints, jaws and extra axes, the simulated clock and a hook after each step."""

    @property
    def sim_time_s(self) -> float:
        """Simulated time since the world opened."""

    def add_step_hook(self, hook: Callable[[Any], None]) -> None:
        """Call ``hook(world)`` after every step."""

    def command_joints_rad(self, robot: str, q_rad: Sequence[float]) -> None:
        """Joint setpoint of ``robot``."""

    def joint_positions_rad(self, robot: str) -> NDArray[np.float64]:
        """Measured joints of ``robot``."""

    def joint_torques_nm(self, robot: str) -> NDArray[np.float64]:
        """The torques ``robot``'s joint motors apply now (N m)."""

    def command_jaw(
        self, robot: str, jaw: int, width_m: float, force_n: float, speed_m_s: float
    ) -> None:
        """Drive a jaw toward ``width_m`` with at most ``force_n``."""

    def jaw_width_m(self, robot: str, jaw: int) -> float:
        """Opening between a jaw's pads."""

    def jaw_force_n(self, robot: str, jaw: int) -> float:
        """The commanded per-finger force of a jaw."""

    def jaw_contact(self, robot: str, jaw: int) -> bool:
        """True when a closing jaw touches one object with both fingers."""

    def command_axis(
        self, robot: str, axis: str, value: float, force_n: float, speed: float
    ) -> None:
        """Drive an extra axis (the dual gripper's L or θ)."""

    def axis_value(self, robot: str, axis: str) -> float:
        """Current value of an extra axis."""


class KinematicJointPlant:
    """Joints that reach each setpoint at once; for emulator tests without physics."""

    def __init__(self, q0_rad: Sequence[float]) -> None:
        self._lock = threading.Lock()
        self._q = np.asarray(q0_rad, dtype=np.float64).copy()

    def joint_positions_rad(self) -> NDArray[np.float64]:
        """Measured joint positions (rad)."""
        with self._lock:
            return self._q.copy()

    def command_joint_positions_rad(self, q_rad: Sequence[float]) -> None:
        """Jump to the setpoint."""
        with self._lock:
            self._q = np.asarray(q_rad, dtype=np.float64).copy()

    def joint_torques_nm(self) -> NDArray[np.float64]:
        """No physics: nothing loads the joints."""
        with self._lock:
            return np.zeros_like(self._q)


class KinematicJawPlant:
    """Jaws moving at the commanded speed, stopping on an object of a given width.

    ``object_width_m`` (None: nothing between the jaws) may be changed by a test to
    put an object in or take it away (a slip).
    """

    def __init__(
        self,
        width_m: float,
        min_width_m: float,
        max_width_m: float,
        amps_per_newton: float = 0.02,
        idle_current_a: float = 0.1,
    ) -> None:
        self._lock = threading.Lock()
        self._width_m = width_m
        self._min_width_m = min_width_m
        self._max_width_m = max_width_m
        self._target_m = width_m
        self._force_n = 0.0
        self._speed_m_s = 0.05
        self._amps_per_newton = amps_per_newton
        self._idle_current_a = idle_current_a
        self.object_width_m: float | None = None
        self._time_s = 0.0

    def command(self, width_m: float, force_n: float, speed_m_s: float) -> None:
        """Drive toward ``width_m``, clamped to the stroke."""
        with self._lock:
            self._target_m = min(max(width_m, self._min_width_m), self._max_width_m)
            self._force_n = max(force_n, 0.0)
            self._speed_m_s = max(speed_m_s, 1e-4)

    def advance(self, dt_s: float) -> None:
        """Move toward the target; stop at the object's width when closing on it."""
        with self._lock:
            self._time_s += dt_s
            step = self._speed_m_s * dt_s
            target = self._target_m
            obj = self.object_width_m
            if obj is not None and target < obj <= self._width_m + 1e-12:
                target = obj
            if abs(target - self._width_m) <= step:
                self._width_m = target
            else:
                self._width_m += step if target > self._width_m else -step

    def clock_s(self) -> float:
        """The time advanced so far (s)."""
        with self._lock:
            return self._time_s

    def width_m(self) -> float:
        """Current opening (m)."""
        with self._lock:
            return self._width_m

    def contact(self) -> bool:
        """True when resting on the object short of a smaller target."""
        with self._lock:
            obj = self.object_width_m
            return (
                obj is not None and self._target_m < obj - 1e-6 and abs(self._width_m - obj) < 1e-6
            )

    def current_a(self) -> float:
        """Idle current, plus force-proportional current while squeezing."""
        squeezing = self.contact()
        with self._lock:
            extra = self._force_n * self._amps_per_newton if squeezing else 0.0
            return self._idle_current_a + extra
