"""Plants on the pybullet world, and the contact models the world applies.

``WorldJointPlant`` and ``WorldJawPlant`` implement ``drivers.sim.plants.JointPlant`` /
``JawPlant`` on a ``SimWorld`` robot, so an emulator (RSI, AUBO, Modbus gripper) drives
the physics: joints are position-controlled, a jaw's width is the sum of its finger
joints, contact comes from pybullet contact points, current from the commanded force
while squeezing. ``WorldAxisPlant`` drives one extra axis (the dual gripper's jaw
spacing L or its angle θ) through the same ``JawPlant`` seam.

The models, pure functions the world calls each step or on a cut:

- holding (paper 001 §2.2.10): a grasp holds while ``μ Σ F_n ≥ m (g + a)``; with the
  Fin Ray's four pads (two per finger) this is ``4 μ F_n ≥ m (g + a)``;
- cutting (Kienzle specific cutting force): ``F_c = k_c1.1 · b · h^(1 - m_c)`` with
  ``b`` the depth of cut and ``h = v_f / (n z)`` the feed per tooth (mm in the formula);
- clamp compliance: the log is an Euler-Bernoulli beam on the two jaws, each jaw a
  spring of stiffness ``k``; the deflection at the cut is the milling error.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from drivers.sim.plants import JawPlant, JointPlant, RobotWorld

# ------------------------------------------------------------------------------ models


def hold_capacity_n(friction: float, normal_forces_n: Sequence[float]) -> float:
    """Friction force available to hold an object: μ times the sum of pad normal forces."""
    return friction * float(sum(normal_forces_n))


def hold_required_n(mass_kg: float, accel_m_s2: float, gravity_m_s2: float = 9.81) -> float:
    """Force the grasp must carry: m (g + a), paper 001's conservative criterion."""
    return mass_kg * (gravity_m_s2 + max(accel_m_s2, 0.0))


@dataclass(frozen=True)
class Species:
    """Wood properties for cutting and bending (values are order-of-magnitude defaults)."""

    name: str
    kc11_n_mm2: float  # specific cutting force at 1 mm x 1 mm chip
    mc: float  # Kienzle exponent
    youngs_modulus_pa: float


SPECIES: dict[str, Species] = {
    s.name: s
    for s in (
        Species("pine", 22.0, 0.35, 10.0e9),
        Species("metasequoia", 18.0, 0.35, 7.5e9),
        Species("willow", 20.0, 0.35, 7.0e9),
        Species("plane", 30.0, 0.35, 10.5e9),
    )
}


@dataclass(frozen=True)
class CutInput:
    """One milling engagement on a held log.

    ``p_base_m`` is the cutter's contact point, ``direction_base`` the unit direction the
    cutting force pushes the log (the feed direction by default).
    """

    p_base_m: tuple[float, float, float]
    direction_base: tuple[float, float, float]
    feed_m_s: float  # 400-500 mm/min in paper 000
    depth_m: float  # axial depth of cut (≤ 50 mm)
    log_diameter_m: float
    species: str = "pine"
    spindle_rpm: float = 18000.0
    teeth: int = 2


@dataclass(frozen=True)
class CutResult:
    """What a cut did: force, the log's displacement at the cutter (milling error)."""

    held: bool
    force_n: float
    deflection_m: float  # inf when nothing holds the log
    span_m: float  # distance between the jaws along the log
    position_m: float  # cut position along the log axis, from the jaws' midpoint


def cutting_force_n(cut: CutInput) -> float:
    """Kienzle cutting force of one tooth in engagement (N)."""
    sp = SPECIES.get(cut.species)
    if sp is None:
        raise ValueError(f"unknown species {cut.species!r}; known: {sorted(SPECIES)}")
    h_mm = cut.feed_m_s / (cut.spindle_rpm / 60.0 * cut.teeth) * 1e3
    b_mm = cut.depth_m * 1e3
    if h_mm <= 0.0 or b_mm <= 0.0:
        return 0.0
    return float(sp.kc11_n_mm2 * b_mm * h_mm ** (1.0 - sp.mc))


def clamp_deflection_m(
    force_n: float,
    x_m: float,
    x1_m: float,
    x2_m: float,
    stiffness_n_m: float,
    youngs_modulus_pa: float,
    diameter_m: float,
) -> float:
    """Displacement at ``x_m`` of a beam resting on springs at ``x1_m`` < ``x2_m``.

    Inside the span: simply supported beam plus the springs' interpolated sag; outside
    (overhang ``a``): cantilever bending over the span plus the springs' rigid tilt.
    """
    span = x2_m - x1_m
    ei = youngs_modulus_pa * math.pi * diameter_m**4 / 64.0
    if x1_m <= x_m <= x2_m:
        a, b = x_m - x1_m, x2_m - x_m
        r1, r2 = force_n * b / span, force_n * a / span
        bend = force_n * a * a * b * b / (3.0 * ei * span)
        springs = (r1 / stiffness_n_m) * b / span + (r2 / stiffness_n_m) * a / span
        return bend + springs
    a = x_m - x2_m if x_m > x2_m else x1_m - x_m
    near = force_n * (span + a) / span  # reaction at the nearer jaw
    far = force_n * a / span  # reaction (opposite) at the farther jaw
    bend = force_n * a * a * (span + a) / (3.0 * ei)
    springs = (near / stiffness_n_m) * (span + a) / span + (far / stiffness_n_m) * a / span
    return bend + springs


# ------------------------------------------------------------------------------ plants


class WorldJointPlant:
    """A world robot's arm joints, in the controller's joint convention (rad)."""

    def __init__(self, world: RobotWorld, robot: str) -> None:
        self._world = world
        self._robot = robot

    def joint_positions_rad(self) -> NDArray[np.float64]:
        """Measured joint positions (rad)."""
        return self._world.joint_positions_rad(self._robot)

    def clock_s(self) -> float:
        """The world's simulated time: a controller emulator paces its trajectories by it,
        so a physics thread that falls behind the wall clock (a loaded CPU) slows the
        motion down instead of letting the setpoint run ahead of the arm."""
        return float(self._world.sim_time_s)

    def on_step(self, fn: Callable[[], None]) -> None:
        """Call ``fn()`` after every physics step (with the world's lock held): an
        emulated controller that interpolates there sets a new setpoint every step, as a
        real one does every servo tick, instead of whenever its thread gets the CPU."""
        self._world.add_step_hook(lambda _world: fn())

    def joint_torques_nm(self) -> NDArray[np.float64]:
        """The joint motors' torques now (N m)."""
        return self._world.joint_torques_nm(self._robot)

    def command_joint_positions_rad(self, q_rad: Sequence[float]) -> None:
        """Set the position setpoint; the world's joint motors track it."""
        self._world.command_joints_rad(self._robot, q_rad)


class WorldJawPlant:
    """One jaw (two fingers) of a world robot's gripper."""

    def __init__(
        self,
        world: RobotWorld,
        robot: str,
        jaw: int = 0,
        amps_per_newton: float = 0.02,
        idle_current_a: float = 0.1,
    ) -> None:
        self._world = world
        self._robot = robot
        self._jaw = jaw
        self._amps_per_newton = amps_per_newton
        self._idle_current_a = idle_current_a

    def command(self, width_m: float, force_n: float, speed_m_s: float) -> None:
        """Drive toward ``width_m`` pushing with at most ``force_n`` per finger."""
        self._world.command_jaw(self._robot, self._jaw, width_m, force_n, speed_m_s)

    def advance(self, dt_s: float) -> None:
        """Nothing: the world steps itself."""

    def clock_s(self) -> float:
        """The world's simulated time (the emulator times a stalled jaw by it)."""
        return float(self._world.sim_time_s)

    def width_m(self) -> float:
        """Opening between the finger pads (m)."""
        return self._world.jaw_width_m(self._robot, self._jaw)

    def contact(self) -> bool:
        """True when both fingers touch the same object short of the commanded width."""
        return self._world.jaw_contact(self._robot, self._jaw)

    def current_a(self) -> float:
        """Idle current plus force-proportional current while squeezing."""
        force = self._world.jaw_force_n(self._robot, self._jaw) if self.contact() else 0.0
        return self._idle_current_a + self._amps_per_newton * force


class WorldAxisPlant:
    """One extra gripper axis as a ``JawPlant``: ``"spacing"`` (L, m) or ``"theta"`` (rad).

    The value travels in the ``width_m`` slot of the seam (for θ it is an angle).
    """

    def __init__(self, world: RobotWorld, robot: str, axis: str) -> None:
        if axis not in ("spacing", "theta"):
            raise ValueError(f"unknown axis {axis!r}; expected 'spacing' or 'theta'")
        self._world = world
        self._robot = robot
        self._axis = axis

    def command(self, width_m: float, force_n: float, speed_m_s: float) -> None:
        """Drive the axis toward ``width_m`` (m or rad) at ``speed_m_s`` (m/s or rad/s)."""
        self._world.command_axis(self._robot, self._axis, width_m, force_n, speed_m_s)

    def advance(self, dt_s: float) -> None:
        """Nothing: the world steps itself."""

    def clock_s(self) -> float:
        """The world's simulated time."""
        return float(self._world.sim_time_s)

    def width_m(self) -> float:
        """Current value (m or rad)."""
        return self._world.axis_value(self._robot, self._axis)

    def contact(self) -> bool:
        """An axis never grips."""
        return False

    def current_a(self) -> float:
        """Idle current."""
        return 0.1


def _conforms(world: RobotWorld) -> tuple[JointPlant, JawPlant, JawPlant]:
    """Never called: mypy checks here that the plants satisfy the seam's Protocols."""
    return WorldJointPlant(world, ""), WorldJawPlant(world, ""), WorldAxisPlant(world, "", "theta")
