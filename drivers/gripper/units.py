"""Every conversion between gripper register values, motor steps and SI units.

Nothing else in cellctl scales a gripper byte or a step count; the driver and the
emulator both call these.

- ``AxisScale``: one axis's byte scales. Position follows Robotiq: byte 0 is fully open
  (``width_max_m``), 255 fully closed (``width_min_m``); speed and force bytes are
  linear from the slowest speed / zero force (0) to the fastest / the largest force
  (255); the current byte counts ``current_a_per_count`` amperes (Robotiq: 10 mA).
- ``StepperDrive``: motor microsteps ↔ opening width through the lead screw and the
  (linearised) four-bar linkage of paper 001 §2.2.4.
- ``FinRayCalibration``: the fingertip force-displacement line of paper 001 (§2.2.9,
  Table 14): ``F = K_f·δ + F_0`` with ``K_f = 2.56 N/mm`` and ``F_0 = 0.11 N``. ``F`` is
  the normal contact force of *one* fingertip (the per-finger ``F_n`` that Table 17
  multiplies by four fingers and μ), ``δ`` the actuation displacement of that fingertip
  past first contact, fitted over δ = 1…6 mm (2.74…15.47 N measured). To hold a
  requested force the jaw closes ``δ = (F − F_0)/K_f`` further on each side after
  contact, so the opening shrinks by ``2δ``.
"""

from __future__ import annotations

from dataclasses import dataclass

BYTE_MAX = 255


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def _byte_of(fraction: float) -> int:
    return round(_clamp(fraction, 0.0, 1.0) * BYTE_MAX)


@dataclass(frozen=True)
class AxisScale:
    """Byte ↔ SI scales of one axis (a jaw opening, or the rail's jaw spacing)."""

    width_min_m: float
    width_max_m: float
    speed_min_m_s: float
    speed_max_m_s: float
    force_max_n: float
    current_a_per_count: float = 0.01

    def __post_init__(self) -> None:
        if not 0.0 <= self.width_min_m < self.width_max_m:
            raise ValueError("need 0 <= width_min_m < width_max_m")
        if not 0.0 < self.speed_min_m_s <= self.speed_max_m_s:
            raise ValueError("need 0 < speed_min_m_s <= speed_max_m_s")
        if self.force_max_n <= 0.0 or self.current_a_per_count <= 0.0:
            raise ValueError("force_max_n and current_a_per_count must be positive")

    @property
    def width_per_count_m(self) -> float:
        """Opening change of one position count (the resolution)."""
        return (self.width_max_m - self.width_min_m) / BYTE_MAX

    def position_byte(self, width_m: float) -> int:
        """Nearest position byte for ``width_m`` (clamped to the stroke)."""
        return _byte_of((self.width_max_m - width_m) / (self.width_max_m - self.width_min_m))

    def width_m(self, position_byte: int) -> float:
        """Opening (m) of a position byte."""
        return self.width_max_m - position_byte * self.width_per_count_m

    def speed_byte(self, speed_m_s: float) -> int:
        """Nearest speed byte for ``speed_m_s`` (clamped to the speed range)."""
        span = self.speed_max_m_s - self.speed_min_m_s
        if span == 0.0:
            return BYTE_MAX
        return _byte_of((speed_m_s - self.speed_min_m_s) / span)

    def speed_m_s(self, speed_byte: int) -> float:
        """Jaw speed (m/s) of a speed byte."""
        span = self.speed_max_m_s - self.speed_min_m_s
        return self.speed_min_m_s + span * speed_byte / BYTE_MAX

    def force_byte(self, force_n: float) -> int:
        """Nearest force byte for ``force_n`` (clamped to 0..force_max_n)."""
        return _byte_of(force_n / self.force_max_n)

    def force_n(self, force_byte: int) -> float:
        """Force (N) of a force byte."""
        return self.force_max_n * force_byte / BYTE_MAX

    def current_a(self, current_byte: int) -> float:
        """Motor current (A) of a current byte."""
        return current_byte * self.current_a_per_count

    def current_byte(self, current_a: float) -> int:
        """Nearest current byte for ``current_a`` (saturating at 255)."""
        return min(max(round(current_a / self.current_a_per_count), 0), BYTE_MAX)


@dataclass(frozen=True)
class StepperDrive:
    """Stepper, lead screw and linkage: microsteps counted from the closed end of the stroke.

    ``width_per_lead_m`` is the opening change per metre of crossbeam travel (the
    four-bar linkage, linearised about mid-stroke).
    """

    steps_per_rev: int = 200
    microsteps: int = 16
    lead_m: float = 0.002
    width_per_lead_m: float = 2.0

    def __post_init__(self) -> None:
        if self.steps_per_rev <= 0 or self.microsteps <= 0:
            raise ValueError("steps_per_rev and microsteps must be positive")
        if self.lead_m <= 0.0 or self.width_per_lead_m <= 0.0:
            raise ValueError("lead_m and width_per_lead_m must be positive")

    @property
    def steps_per_m(self) -> float:
        """Microsteps per metre of opening change."""
        return self.steps_per_rev * self.microsteps / (self.lead_m * self.width_per_lead_m)

    def steps(self, width_m: float, width_min_m: float) -> int:
        """Nearest microstep count for ``width_m`` on a stroke closing at ``width_min_m``."""
        return round((width_m - width_min_m) * self.steps_per_m)

    def width_m(self, steps: int, width_min_m: float) -> float:
        """Opening (m) at ``steps`` microsteps from the closed end."""
        return width_min_m + steps / self.steps_per_m


@dataclass(frozen=True)
class FinRayCalibration:
    """Fingertip force F = stiffness · δ + offset (paper 001, §2.2.9 and Table 14)."""

    stiffness_n_per_m: float = 2.56e3  # K_f = 2.56 N/mm
    offset_n: float = 0.11
    displacement_min_m: float = 1.0e-3  # fitted range of δ, Table 14
    displacement_max_m: float = 6.0e-3

    def __post_init__(self) -> None:
        if self.stiffness_n_per_m <= 0.0:
            raise ValueError("stiffness_n_per_m must be positive")
        if not 0.0 <= self.displacement_min_m < self.displacement_max_m:
            raise ValueError("need 0 <= displacement_min_m < displacement_max_m")

    def force_n(self, displacement_m: float) -> float:
        """Fingertip normal force (N) at actuation displacement ``displacement_m``."""
        if displacement_m <= 0.0:
            return 0.0
        return self.stiffness_n_per_m * displacement_m + self.offset_n

    def displacement_m(self, force_n: float) -> float:
        """Actuation displacement past contact (m) giving fingertip force ``force_n``.

        Zero for forces at or below the line's offset (the fingertip only touches).
        """
        return max(force_n - self.offset_n, 0.0) / self.stiffness_n_per_m

    def closing_past_contact_m(self, force_n: float) -> float:
        """Opening reduction past contact (m): both sides displace by δ."""
        return 2.0 * self.displacement_m(force_n)

    def calibrated(self, force_n: float) -> bool:
        """True when ``force_n`` lies on the fitted part of the line (no extrapolation)."""
        d = self.displacement_m(force_n)
        return self.displacement_min_m - 1e-12 <= d <= self.displacement_max_m + 1e-12

    @property
    def force_range_n(self) -> tuple[float, float]:
        """Forces (N) at the ends of the fitted displacement range."""
        return self.force_n(self.displacement_min_m), self.force_n(self.displacement_max_m)


PAPER_001_FINRAY = FinRayCalibration()

# The Fin Ray gripper of paper 001 (Table 1: objects 10-120 mm). The largest force is
# the top of the calibrated line (δ = 6 mm → 15.47 N per fingertip); speeds are the
# stepper's range and belong in config.
FINRAY_SCALE = AxisScale(
    width_min_m=0.010,
    width_max_m=0.120,
    speed_min_m_s=0.005,
    speed_max_m_s=0.050,
    force_max_n=PAPER_001_FINRAY.force_n(6.0e-3),
)
