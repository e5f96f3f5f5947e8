"""Published robot geometry, kept in one place.

Kinematics (``planning.kinematics``) and the simulator's URDF generator
(``drivers.sim``) both read these numbers; nothing else may restate them.
Lengths in metres, angles in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class OPWParameters:
    """Ortho-parallel wrist parameters (Brandstötter et al.) of a 6R industrial arm."""

    a1_m: float
    a2_m: float
    b_m: float
    c1_m: float
    c2_m: float
    c3_m: float
    c4_m: float
    # Sign of each joint against the kinematic model (KUKA: A1, A4, A6 negated).
    joint_signs: tuple[int, int, int, int, int, int]
    # Offset added to each (signed) joint angle to reach the model's zero.
    joint_offsets_rad: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class JointLimits:
    """Per-joint position range and speed limit, in the controller's joint convention."""

    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]
    max_speed_rad_s: tuple[float, ...]


@dataclass(frozen=True)
class UR6RGeometry:
    """Joint origins of a UR-type 6R arm (AUBO i5), each offset along its named axis.

    The AUBO i5 joint chain: shoulder height d1 along z, shoulder offset along y,
    upper arm a2 along x, forearm a3 along x, wrist 1 offset along y, wrist 2 along -y.
    """

    d1_m: float
    shoulder_offset_m: float
    a2_m: float
    a3_m: float
    d4_m: float
    d5_m: float


def _deg(values: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(math.radians(v) for v in values)


KR270_R2700_OPW = OPWParameters(
    a1_m=0.35,
    a2_m=0.041,
    b_m=0.0,
    c1_m=0.675,
    c2_m=1.15,
    c3_m=1.2,
    c4_m=0.24,
    joint_signs=(-1, 1, 1, -1, 1, -1),
    joint_offsets_rad=(0.0, math.pi / 2, 0.0, 0.0, 0.0, 0.0),
)

KR270_R2700_LIMITS = JointLimits(
    lower_rad=_deg((-185.0, -140.0, -120.0, -350.0, -122.5, -350.0)),
    upper_rad=_deg((185.0, -5.0, 155.0, 350.0, 122.5, 350.0)),
    max_speed_rad_s=_deg((105.0, 101.0, 107.0, 122.0, 113.0, 175.0)),
)

AUBO_I5_GEOMETRY = UR6RGeometry(
    d1_m=0.122,
    shoulder_offset_m=0.1215,
    a2_m=0.408,
    a3_m=0.376,
    d4_m=0.1025,
    d5_m=0.094,
)

AUBO_I5_LIMITS = JointLimits(
    lower_rad=(-3.05,) * 6,
    upper_rad=(3.05,) * 6,
    # AUBO i5 datasheet: 150 deg/s on every joint.
    max_speed_rad_s=_deg((150.0,) * 6),
)
