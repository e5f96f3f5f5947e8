"""Device Protocols: what the rest of cellctl may ask of an arm, a gripper, a camera.

SI units inside (m, rad, s, N). Every blocking call takes ``timeout_s`` and raises
``DriverTimeout`` past it. An arm stops two ways, both thread-safe and never blocking:
``stop_now()`` is the controlled stop (brake along the driver's ramp; the watchdog and
``Recover`` use it), ``halt_now()`` the emergency halt of the operator's ``estop``
(zero commanded velocity from the next control cycle on, latched until
``release_halt()``, which the operator's ``reset`` calls). Neither is a safety-rated
stop: that is the robot's own e-stop circuit.
"""

from __future__ import annotations

import enum
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, Self, cast, runtime_checkable

import numpy as np
from numpy.typing import NDArray

HALT_DETAIL = "halt_now"  # the detail of a motion that halt_now() ended or refused
HALT_LATCHED_DETAIL = f"{HALT_DETAIL} latched: release_halt() first"


class MotionOutcome(enum.Enum):
    """How a motion call ended. Broken contracts raise instead."""

    FINISHED = "finished"
    STOPPED = "stopped"  # stop_now(), halt_now() or an operator/estop interrupt
    FAULT = "fault"  # the device reported a fault mid-motion (see detail)


@dataclass(frozen=True)
class MotionResult:
    """Result of a joint motion: how it ended, where the arm is, how long it took."""

    outcome: MotionOutcome
    q_rad: tuple[float, ...]
    duration_s: float
    detail: str = ""

    @property
    def ok(self) -> bool:
        """True when the motion reached its target."""
        return self.outcome is MotionOutcome.FINISHED


@dataclass(frozen=True)
class ArmStatus:
    """Snapshot of an arm's health and position."""

    connected: bool
    enabled: bool
    q_rad: tuple[float, ...]
    fault: str = ""


@dataclass(frozen=True)
class JointPath:
    """Joint waypoints (rad) to pass through in order; the driver times them with ruckig.

    ``waypoints_rad`` has shape (n, dof). ``max_speed_scale`` in (0, 1] scales the
    configured velocity limits (for approach and cutting segments); ``max_accel_scale``
    in (0, 1] the acceleration limits (a heavy load that the grip holds only so fast).
    ``free``: the waypoints are the via points of a free move, each joint timed at its own
    limits through them (``planning.trajectory.time_move``); else (a sampled Cartesian
    line) the move follows the curve through them.

    ``then``: a line (not ``free``, no ``then`` of its own) that the move runs on into
    from its last waypoint without stopping there, at ``then``'s own scales (the free
    move to the pregrasp into the descent: ``planning.trajectory.time_through``); a driver
    that cannot blend them stops at the join. ``then_gate``: the line is entered only
    once this event is set (the jaws open); until then the arm stops on the line as soon
    as it can (``brake_on_line``) and waits there, to the move's timeout.
    """

    waypoints_rad: tuple[tuple[float, ...], ...]
    max_speed_scale: float = 1.0
    label: str = ""
    max_accel_scale: float = 1.0
    free: bool = False
    then: JointPath | None = None
    then_gate: threading.Event | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.then is not None and (self.then.free or self.then.then is not None):
            raise ValueError("a path's 'then' must be a line with no 'then' of its own")

    @property
    def final_rad(self) -> tuple[float, ...]:
        """Where the move ends: the last waypoint of ``then``, else its own."""
        return (self.then or self).waypoints_rad[-1]


@runtime_checkable
class Arm(Protocol):
    """A position-controlled manipulator."""

    name: str

    def connect(self, timeout_s: float) -> None:
        """Open the link, log in, check the arm is powered and running."""

    def close(self) -> None:
        """Stop streaming and release the link; safe to call twice."""

    def status(self) -> ArmStatus:
        """Current health and joint positions."""

    def joint_positions_rad(self) -> NDArray[np.float64]:
        """Measured joint positions (rad)."""

    def move_path(self, path: JointPath, timeout_s: float) -> MotionResult:
        """Move through ``path`` with jerk-limited timing; block until done or stopped."""

    def stop_now(self) -> None:
        """Request an immediate controlled stop; thread-safe, non-blocking."""

    def halt_now(self) -> None:
        """Emergency halt: command zero velocity from the next cycle on; thread-safe,
        lock-free, never blocks. A running motion ends ``STOPPED`` (detail
        ``HALT_DETAIL``); latched: every ``move_path`` until ``release_halt()`` ends
        ``STOPPED`` at once without moving (``HALT_LATCHED_DETAIL``)."""

    def release_halt(self) -> None:
        """Lift the latch of ``halt_now`` (the operator's reset); moves run again."""


@runtime_checkable
class JointTorqueSensing(Protocol):
    """An arm that reports what its joints' motors apply (the AUBO's currents): what
    the arm carries shows in the change at one pose (``planning.payload``)."""

    def joint_torques_nm(self) -> NDArray[np.float64]:
        """The joints' motor torques now (N m, the arm's joint signs)."""


@dataclass(frozen=True)
class GripperStatus:
    """Snapshot of a gripper: activation, object contact, jaw width and motor current."""

    activated: bool
    object_detected: bool
    width_m: float
    current_a: float = 0.0
    fault: str = ""


@dataclass(frozen=True)
class GripResult:
    """Outcome of a grip or open command."""

    object_detected: bool
    width_m: float
    force_n: float


@runtime_checkable
class Gripper(Protocol):
    """A jaw gripper commanded by opening width and grip force."""

    name: str

    def connect(self, timeout_s: float) -> None:
        """Open the line and activate the gripper."""

    def close(self) -> None:
        """Release the line; safe to call twice."""

    def status(self) -> GripperStatus:
        """Read activation, contact, width and current."""

    def open(self, width_m: float, timeout_s: float) -> GripResult:
        """Open to ``width_m``; block until reached."""

    def grip(
        self, width_m: float, force_n: float, speed_m_s: float, timeout_s: float
    ) -> GripResult:
        """Close toward ``width_m`` with at most ``force_n``; block until contact or reached."""

    def stop_now(self) -> None:
        """Stop the jaws where they are; thread-safe, non-blocking."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the colour stream (depth is aligned to it)."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def K(self) -> NDArray[np.float64]:
        """3x3 camera matrix."""
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )


@dataclass(frozen=True)
class RGBDFrame:
    """One aligned colour + depth frame. ``depth_m`` is 0 where the sensor has no value."""

    rgb: NDArray[np.uint8]  # (H, W, 3)
    depth_m: NDArray[np.float32]  # (H, W)
    intrinsics: CameraIntrinsics
    stamp_s: float
    frame_index: int
    # Simulation only: instance ids per pixel (0 = background) and class ids per instance.
    instance_mask: NDArray[np.int32] | None = None
    extras: dict[str, object] = field(default_factory=dict)


@runtime_checkable
class Camera(Protocol):
    """An RGB-D camera."""

    name: str

    def connect(self, timeout_s: float) -> None:
        """Start the streams."""

    def close(self) -> None:
        """Stop the streams; safe to call twice."""

    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics of the colour stream."""

    def capture(self, timeout_s: float) -> RGBDFrame:
        """Next aligned frame; ``DriverTimeout`` if none arrives in time."""


@runtime_checkable
class DigitalOut(Protocol):
    """Named digital outputs (spindle on, feed enable, gripper valves)."""

    def set_output(self, name: str, value: bool) -> None:
        """Set one output."""

    def outputs(self) -> dict[str, bool]:
        """Current values of all configured outputs."""


class ClosesOnExit:
    """``with driver:`` releases the device on exit; connecting stays an explicit
    ``connect(timeout_s=...)`` (no hardware in ``__init__`` or ``__enter__``)."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        cast(Any, self).close()


def as_q_tuple(q: Sequence[float] | NDArray[np.float64]) -> tuple[float, ...]:
    """Joint vector as an immutable tuple of floats."""
    return tuple(float(x) for x in q)
