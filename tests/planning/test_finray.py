"""Tests of planning.finray against paper 001's Tables 14 and 17 and Eq. (3)-(9)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import PlanningError
from planning.finray import (
    TABLE14_ACTUATION_MM,
    TABLE14_FORCE_N,
    TABLE14_PREDICTED_N,
    FingertipCalibration,
    GripForceReason,
    TransmissionParams,
    anti_slip_check,
    axial_thrust_n,
    contact_force_n,
    finger_drive_torque_nm,
    fit_fingertip_calibration,
    holding_factor,
    link_thrust_n,
    min_motor_torque_nm,
    motor_torque_for_force_nm,
    plan_grip_force,
    relative_errors_percent,
    torque_amplification,
)

# Table 17: tool, m (kg), F_n (N), μ, F_available (N), F_required (N), margin (N).
TABLE17 = [
    ("drill", 1.80, 15.47, 0.46, 28.46, 19.46, 9.00),
    ("hammer", 1.25, 13.62, 0.50, 27.24, 13.51, 13.73),
    ("pliers", 0.62, 10.35, 0.48, 19.87, 6.70, 13.17),
    ("screwdriver", 0.35, 8.05, 0.47, 15.13, 3.78, 11.35),
    ("wrench", 0.50, 9.22, 0.44, 16.23, 5.41, 10.83),
]


def test_table14_fit_reproduces_published_line() -> None:
    """The least-squares line through Table 14 is F = 2.56 N/mm δ + 0.11 N to printed precision."""
    cal = fit_fingertip_calibration(np.asarray(TABLE14_ACTUATION_MM) * 1e-3, TABLE14_FORCE_N)
    assert round(cal.stiffness_n_per_m * 1e-3, 2) == 2.56
    assert round(cal.offset_n, 2) == 0.11
    assert cal.r_squared > 0.999
    assert cal.min_actuation_m == pytest.approx(0.001)
    assert cal.max_actuation_m == pytest.approx(0.006)


def test_default_calibration_matches_paper_endpoints() -> None:
    """The default calibration gives 15.47 N at 6 mm and inverts exactly."""
    cal = FingertipCalibration()
    assert cal.max_force_n == pytest.approx(15.47, abs=1e-9)
    assert cal.actuation_m(cal.force_n(0.0042)) == pytest.approx(0.0042)


def test_table14_relative_errors() -> None:
    """|Fp - Fm| / Fm reproduces Table 14's error column and the 4.07 % mean."""
    err = relative_errors_percent(TABLE14_FORCE_N, TABLE14_PREDICTED_N)
    np.testing.assert_allclose(err, [8.76, 7.14, 4.02, 2.22, 1.16, 1.10], atol=0.005)
    assert round(float(err.mean()), 2) == 4.07


def test_fit_rejects_degenerate_data() -> None:
    """A fit through a single δ value is a broken contract."""
    with pytest.raises(PlanningError):
        fit_fingertip_calibration([0.002, 0.002], [5.0, 5.1])


@pytest.mark.parametrize("row", TABLE17, ids=[r[0] for r in TABLE17])
def test_table17_rows(row: tuple[str, float, float, float, float, float, float]) -> None:
    """4 μ F_n and m (g + a_max) reproduce Table 17; the margin to the table's own rounding."""
    tool, m, fn, mu, avail, req, margin = row
    chk = anti_slip_check(m, mu, fn)
    assert chk.available_n == pytest.approx(avail, abs=0.005), tool
    assert chk.required_n == pytest.approx(req, abs=0.0051), tool
    # The table subtracts already-rounded values, so allow one printed unit.
    assert chk.margin_n == pytest.approx(margin, abs=0.01), tool
    assert chk.stable


def test_anti_slip_fails_when_friction_short() -> None:
    """A 2 kg load on 5 N fingers with μ 0.3 does not hold at 1 m/s²."""
    chk = anti_slip_check(2.0, 0.3, 5.0)
    assert not chk.stable
    assert chk.margin_n < 0


def test_lead_screw_and_linkage_chain() -> None:
    """Eq. (3)-(5) numbers for a 0.1 N·m motor through the default transmission."""
    p = TransmissionParams()
    f_total = axial_thrust_n(0.1, p)
    assert f_total == pytest.approx(2 * math.pi * 0.35 * 0.1 / 0.002)
    assert link_thrust_n(0.1, p) == pytest.approx(f_total / 4 / math.cos(math.radians(20)))
    k_trans = (
        math.pi
        * 0.35
        * 0.025
        * math.sin(math.radians(70))
        / (2 * 0.002 * math.cos(math.radians(20)))
    )
    assert torque_amplification(p) == pytest.approx(k_trans)
    assert finger_drive_torque_nm(0.1, p) == pytest.approx(0.1 * k_trans)


def test_contact_force_threshold_and_inverse() -> None:
    """Eq. (7) gives no clamping force below K_eq Δφ / K_trans and inverts at any force."""
    p = TransmissionParams()
    dphi = 0.1
    threshold = p.torsional_stiffness_nm_per_rad * dphi / torque_amplification(p)
    assert contact_force_n(threshold, dphi, p) == pytest.approx(0.0, abs=1e-12)
    assert contact_force_n(0.5 * threshold, dphi, p) < 0.0
    md = motor_torque_for_force_nm(12.0, dphi, p)
    assert contact_force_n(md, dphi, p) == pytest.approx(12.0)


def test_min_torque_meets_stability_with_equality() -> None:
    """At Eq. (9)'s M_d_min the Eq. (7) force meets Eq. (8) exactly; a larger θ needs less."""
    p = TransmissionParams()
    m, mu, dphi = 1.8, 0.46, 0.08
    md = min_motor_torque_nm(m, mu, dphi, p)
    fc = contact_force_n(md, dphi, p)
    assert 4 * fc * holding_factor(mu) == pytest.approx(m * (9.81 + 1.0))
    theta = math.radians(20.0)
    md_theta = min_motor_torque_nm(m, mu, dphi, p, envelope_angle_rad=theta)
    fc_theta = contact_force_n(md_theta, dphi, p)
    assert 4 * fc_theta * holding_factor(mu, theta) == pytest.approx(m * 10.81)
    assert md_theta < md


def test_plan_grip_force_for_drill() -> None:
    """The drill gets 1.3x its slip threshold, inside the finger range and the motor rating."""
    plan = plan_grip_force(1.80, 0.46, safety_factor=1.3, rated_torque_nm=0.45)
    assert plan.ok, plan.reason
    threshold = 1.80 * 10.81 / (4 * 0.46)
    assert plan.force_n == pytest.approx(1.3 * threshold)
    assert 0.001 <= plan.actuation_m <= 0.006
    assert plan.slip.stable
    assert plan.min_motor_torque_nm < plan.motor_torque_nm <= 0.45


@pytest.mark.parametrize(
    ("factor", "rated", "reason"),
    [
        (1.6, 0.45, GripForceReason.FORCE_RANGE),
        (1.3, 0.05, GripForceReason.TORQUE),
        (0.9, 0.45, GripForceReason.SLIP),
    ],
)
def test_plan_grip_force_rejections(factor: float, rated: float, reason: str) -> None:
    """Too much force for the finger, a weak motor, or a sub-threshold force are rejected."""
    plan = plan_grip_force(1.80, 0.46, safety_factor=factor, rated_torque_nm=rated)
    assert not plan.ok
    assert plan.reason == reason


def test_light_object_raised_to_calibrated_minimum() -> None:
    """A light object gets at least the force of the calibrated minimum actuation (1 mm)."""
    plan = plan_grip_force(0.05, 0.5, safety_factor=1.3, rated_torque_nm=0.45)
    assert plan.ok
    assert plan.actuation_m == pytest.approx(0.001)
