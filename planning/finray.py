"""Fin Ray gripper force model of paper 001 (§2.2.4-2.2.6, §2.2.10, §3.3).

The chain from motor to fingertip, SI units throughout:

* Eq. (3) lead screw: ``F_total = 2π η M_d / P``;
* Eq. (4) one of four chains: ``F_link = (F_total / 4) / cos α = π η M_d / (2 P cos α)``;
* Eq. (5) finger base torque: ``M_finger = F_link L1 sin β``;
* Eq. (6) pseudo-rigid-body restoring torque ``M_res = K_eq Δφ`` and the balance
  ``M_finger = M_res + F_c L_eff``;
* Eq. (7) contact force: ``F_c = (K_trans M_d - K_eq Δφ) / L_eff`` with
  ``K_trans = π η L1 sin β / (2 P cos α)``;
* Eq. (8) stability: ``4 F_c (sin θ + μ cos θ) >= m (g + a_max)``;
* Eq. (9) minimum motor torque:
  ``M_d_min = (m (g + a_max) L_eff / (4 (sin θ + μ cos θ)) + K_eq Δφ) / K_trans``.

The friction-only check of §2.2.10, ``4 μ F_n >= m (g + a_max)``, is Eq. (8) at θ = 0
and is what Table 17 reports. The fingertip calibration ``F = 2.56 N/mm · δ + 0.11 N``
is the least-squares line through Table 14's measurements.

The paper gives neither the transmission's dimensions nor the motor's rating;
``TransmissionParams`` and ``GRIPPER_MOTOR_RATED_TORQUE_NM`` defaults are labelled
assumptions for the simulated gripper, to be replaced by the real drive's data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike

from common.errors import PlanningError

G_M_S2 = 9.81
N_FINGERS = 4
A_MAX_M_S2 = 1.0  # §2.2.10: controlled transfer acceleration

# Table 14: actuation displacement δ (mm) and measured normal contact force Fm (N).
TABLE14_ACTUATION_MM = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
TABLE14_FORCE_N = (2.74, 5.18, 7.72, 10.35, 12.93, 15.47)
TABLE14_PREDICTED_N = (2.98, 5.55, 8.03, 10.58, 13.08, 15.64)

# Assumption (not in paper 001): a NEMA 17 integrated stepper servo's holding torque.
GRIPPER_MOTOR_RATED_TORQUE_NM = 0.45


class GripForceReason(StrEnum):
    """Why no grip force holds an object (OK when one does)."""

    OK = ""
    SLIP = "slip_condition"  # 4 μ F_n < m (g + a_max) at the commanded force
    FORCE_RANGE = "force_beyond_finger_range"  # needs actuation past the calibrated range
    TORQUE = "torque_over_rating"  # the motor's rating is below the needed torque


@dataclass(frozen=True)
class FingertipCalibration:
    """Linear fingertip response F = k δ + F0 over the calibrated actuation range."""

    stiffness_n_per_m: float = 2560.0  # 2.56 N/mm, Table 14 fit
    offset_n: float = 0.11
    min_actuation_m: float = 0.001  # Table 14 measured 1-6 mm
    max_actuation_m: float = 0.006
    r_squared: float = float("nan")  # of the fit, when produced by fit_fingertip_calibration

    def force_n(self, actuation_m: float) -> float:
        """Normal contact force of one finger at an actuation displacement."""
        return self.stiffness_n_per_m * actuation_m + self.offset_n

    def actuation_m(self, force_n: float) -> float:
        """Actuation displacement that gives a normal contact force (inverse of force_n)."""
        return (force_n - self.offset_n) / self.stiffness_n_per_m

    @property
    def max_force_n(self) -> float:
        """Force at the end of the calibrated range (15.47 N measured at 6 mm)."""
        return self.force_n(self.max_actuation_m)


def fit_fingertip_calibration(actuation_m: ArrayLike, force_n: ArrayLike) -> FingertipCalibration:
    """Least-squares line through (δ, F) measurements, as in §3.3.1."""
    x = np.asarray(actuation_m, dtype=np.float64).ravel()
    y = np.asarray(force_n, dtype=np.float64).ravel()
    if x.shape != y.shape or x.size < 2 or np.ptp(x) <= 0.0:
        raise PlanningError("calibration fit needs >= 2 paired points with distinct δ")
    A = np.stack([x, np.ones_like(x)], axis=1)
    (slope, intercept), *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - (slope * x + intercept)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss_tot if ss_tot > 0.0 else 1.0
    return FingertipCalibration(
        stiffness_n_per_m=float(slope),
        offset_n=float(intercept),
        min_actuation_m=float(x.min()),
        max_actuation_m=float(x.max()),
        r_squared=r2,
    )


def relative_errors_percent(measured: ArrayLike, predicted: ArrayLike) -> np.ndarray:
    """|Fp - Fm| / Fm in percent per point (Table 14's last column)."""
    m = np.asarray(measured, dtype=np.float64)
    p = np.asarray(predicted, dtype=np.float64)
    out: np.ndarray = np.abs(p - m) / np.abs(m) * 100.0
    return out


@dataclass(frozen=True)
class TransmissionParams:
    """Lead screw and four-bar linkage of the gripper drive (Figures 11-13).

    Defaults are assumptions for the simulated gripper (paper 001 does not list them):
    a 2 mm-lead trapezoidal screw, links near the screw axis, a 25 mm drive arm, a
    60 mm effective finger length and a soft TPU hinge.
    """

    lead_m: float = 0.002  # P
    efficiency: float = 0.35  # η, trapezoidal lead screw
    link_angle_rad: float = math.radians(20.0)  # α, support link to screw axis
    drive_angle_rad: float = math.radians(70.0)  # β, link thrust to rotation radius
    drive_arm_m: float = 0.025  # L1
    effective_length_m: float = 0.060  # L_eff, contact point to finger rotation centre
    torsional_stiffness_nm_per_rad: float = 0.08  # K_eq
    n_chains: int = N_FINGERS

    def __post_init__(self) -> None:
        if self.lead_m <= 0 or not 0 < self.efficiency <= 1 or self.effective_length_m <= 0:
            raise PlanningError("transmission needs lead_m > 0, 0 < efficiency <= 1, L_eff > 0")
        if not 0 <= self.link_angle_rad < math.pi / 2:
            raise PlanningError("link_angle_rad must lie in [0, π/2)")


def axial_thrust_n(motor_torque_nm: float, p: TransmissionParams) -> float:
    """Eq. (3): total axial thrust of the lead screw on the crossbeams."""
    return 2.0 * math.pi * p.efficiency * motor_torque_nm / p.lead_m


def link_thrust_n(motor_torque_nm: float, p: TransmissionParams) -> float:
    """Eq. (4): thrust along one support link."""
    return axial_thrust_n(motor_torque_nm, p) / p.n_chains / math.cos(p.link_angle_rad)


def finger_drive_torque_nm(motor_torque_nm: float, p: TransmissionParams) -> float:
    """Eq. (5): torque at the finger base about its rotation centre O."""
    return link_thrust_n(motor_torque_nm, p) * p.drive_arm_m * math.sin(p.drive_angle_rad)


def restoring_torque_nm(deflection_rad: float, p: TransmissionParams) -> float:
    """Eq. (6): elastic restoring torque of the bent finger, K_eq Δφ."""
    return p.torsional_stiffness_nm_per_rad * deflection_rad


def torque_amplification(p: TransmissionParams) -> float:
    """K_trans = π η L1 sin β / (2 P cos α) (for four chains), finger torque per motor torque."""
    return finger_drive_torque_nm(1.0, p)


def finger_deflection_rad(actuation_m: float, p: TransmissionParams) -> float:
    """Δφ of the pseudo-rigid-body finger: fingertip travel over the effective length."""
    return actuation_m / p.effective_length_m


def contact_force_n(motor_torque_nm: float, deflection_rad: float, p: TransmissionParams) -> float:
    """Eq. (7): normal contact force of one finger; <= 0 below the torque threshold."""
    return (
        finger_drive_torque_nm(motor_torque_nm, p) - restoring_torque_nm(deflection_rad, p)
    ) / p.effective_length_m


def motor_torque_for_force_nm(
    force_n: float, deflection_rad: float, p: TransmissionParams
) -> float:
    """Eq. (7) solved for M_d: the motor torque that yields a contact force."""
    return (force_n * p.effective_length_m + restoring_torque_nm(deflection_rad, p)) / (
        torque_amplification(p)
    )


def holding_factor(mu: float, envelope_angle_rad: float = 0.0) -> float:
    """sin θ + μ cos θ of Eq. (8); μ at θ = 0 (friction-only)."""
    return math.sin(envelope_angle_rad) + mu * math.cos(envelope_angle_rad)


def min_motor_torque_nm(
    mass_kg: float,
    mu: float,
    deflection_rad: float,
    p: TransmissionParams,
    *,
    a_max_m_s2: float = A_MAX_M_S2,
    envelope_angle_rad: float = 0.0,
    g_m_s2: float = G_M_S2,
) -> float:
    """Eq. (9): least motor torque that holds mass m at acceleration a_max."""
    h = holding_factor(mu, envelope_angle_rad)
    if h <= 0.0:
        raise PlanningError("sin θ + μ cos θ must be positive")
    need = mass_kg * (g_m_s2 + a_max_m_s2) * p.effective_length_m / (p.n_chains * h)
    return (need + restoring_torque_nm(deflection_rad, p)) / torque_amplification(p)


@dataclass(frozen=True)
class AntiSlipCheck:
    """§2.2.10 friction-only holding check of a four-finger grasp (one Table 17 row)."""

    available_n: float  # 4 μ F_n
    required_n: float  # m (g + a_max)
    margin_n: float  # available - required
    stable: bool


def anti_slip_check(
    mass_kg: float,
    mu: float,
    normal_force_n: float,
    *,
    a_max_m_s2: float = A_MAX_M_S2,
    g_m_s2: float = G_M_S2,
    n_fingers: int = N_FINGERS,
) -> AntiSlipCheck:
    """Compare 4 μ F_n with m (g + a_max)."""
    available = n_fingers * mu * normal_force_n
    required = mass_kg * (g_m_s2 + a_max_m_s2)
    return AntiSlipCheck(available, required, available - required, available >= required)


@dataclass(frozen=True)
class GripForcePlan:
    """Force, actuation and motor torque chosen for one object, or why none works."""

    ok: bool
    reason: GripForceReason
    force_n: float  # per-finger normal force commanded
    actuation_m: float  # δ past first contact
    motor_torque_nm: float  # Eq. (7) inverse at that force
    min_motor_torque_nm: float  # Eq. (9) at that deflection
    slip: AntiSlipCheck


def plan_grip_force(
    mass_kg: float,
    mu: float,
    *,
    safety_factor: float,
    rated_torque_nm: float,
    calibration: FingertipCalibration | None = None,
    transmission: TransmissionParams | None = None,
    a_max_m_s2: float = A_MAX_M_S2,
    g_m_s2: float = G_M_S2,
) -> GripForcePlan:
    """Per-finger force = safety_factor x the slip threshold, checked against finger and motor.

    The force is raised to the calibrated minimum actuation when the object needs less.
    Rejections: the finger cannot reach the force inside its calibrated range
    (force_beyond_finger_range), the motor's rating is below the needed torque
    (torque_over_rating), or the commanded force still fails 4 μ F_n >= m (g + a_max)
    (slip_condition, only possible with safety_factor < 1).
    """
    if mass_kg <= 0 or mu <= 0 or safety_factor <= 0:
        raise PlanningError("mass_kg, mu and safety_factor must be positive")
    cal = calibration or FingertipCalibration()
    tr = transmission or TransmissionParams()
    threshold_n = mass_kg * (g_m_s2 + a_max_m_s2) / (N_FINGERS * mu)
    force = max(safety_factor * threshold_n, cal.force_n(cal.min_actuation_m))
    actuation = cal.actuation_m(force)
    dphi = finger_deflection_rad(actuation, tr)
    torque = motor_torque_for_force_nm(force, dphi, tr)
    t_min = min_motor_torque_nm(mass_kg, mu, dphi, tr, a_max_m_s2=a_max_m_s2, g_m_s2=g_m_s2)
    slip = anti_slip_check(mass_kg, mu, force, a_max_m_s2=a_max_m_s2, g_m_s2=g_m_s2)
    reason = GripForceReason.OK
    if actuation > cal.max_actuation_m + 1e-12:
        reason = GripForceReason.FORCE_RANGE
    elif torque > rated_torque_nm:
        reason = GripForceReason.TORQUE
    elif not slip.stable:
        reason = GripForceReason.SLIP
    return GripForcePlan(
        reason == GripForceReason.OK, reason, force, actuation, torque, t_min, slip
    )
