"""Gripper unit conversions: byte scales, motor steps and the Fin Ray calibration of paper 001."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.gripper.units import (
    FINRAY_SCALE,
    PAPER_001_FINRAY,
    AxisScale,
    FinRayCalibration,
    StepperDrive,
)

# Paper 001, Table 14: actuation displacement δ (mm) and measured fingertip force F_m (N).
TABLE_14_DELTA_MM = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
TABLE_14_FM_N = np.array([2.74, 5.18, 7.72, 10.35, 12.93, 15.47])


def test_position_byte_follows_robotiq_open_is_zero() -> None:
    """Byte 0 is the 120 mm opening and 255 the 10 mm one, linear in between."""
    s = FINRAY_SCALE
    assert s.width_m(0) == pytest.approx(0.120)
    assert s.width_m(255) == pytest.approx(0.010)
    assert s.position_byte(0.120) == 0
    assert s.position_byte(0.010) == 255
    assert s.position_byte(0.065) in (127, 128)
    assert s.position_byte(0.5) == 0
    assert s.position_byte(0.0) == 255


def test_position_round_trip_is_within_half_a_count() -> None:
    """Any width in the stroke comes back within half the position resolution."""
    s = FINRAY_SCALE
    for w in np.linspace(0.010, 0.120, 97):
        assert abs(s.width_m(s.position_byte(float(w))) - w) <= s.width_per_count_m / 2 + 1e-12


def test_speed_force_and_current_scales() -> None:
    """Speed, force and current bytes map linearly onto their SI ranges."""
    s = AxisScale(0.01, 0.12, speed_min_m_s=0.01, speed_max_m_s=0.1, force_max_n=20.0)
    assert s.speed_m_s(0) == pytest.approx(0.01)
    assert s.speed_m_s(255) == pytest.approx(0.1)
    assert s.speed_byte(0.055) in (127, 128)
    assert s.speed_byte(1.0) == 255
    assert s.force_n(255) == pytest.approx(20.0)
    assert s.force_byte(10.0) in (127, 128)
    assert s.force_byte(-1.0) == 0
    assert s.current_a(37) == pytest.approx(0.37)  # Robotiq: 10 mA per count
    assert s.current_byte(0.37) == 37
    assert s.current_byte(9.0) == 255
    with pytest.raises(ValueError, match="width_min_m < width_max_m"):
        AxisScale(0.12, 0.01, 0.01, 0.1, 10.0)


def test_stepper_steps_round_trip() -> None:
    """Microsteps from the closed end convert to width through lead and linkage."""
    d = StepperDrive(steps_per_rev=200, microsteps=16, lead_m=0.002, width_per_lead_m=2.0)
    assert d.steps_per_m == pytest.approx(800_000.0)
    assert d.steps(0.010, 0.010) == 0
    assert d.steps(0.011, 0.010) == 800
    assert d.width_m(d.steps(0.0654321, 0.010), 0.010) == pytest.approx(0.0654321, abs=1 / 800_000)


def test_finray_line_is_the_least_squares_fit_of_table_14() -> None:
    """Fitting Table 14 gives K_f = 2.56 N/mm and 0.11 N, the constants of the calibration."""
    slope, offset = np.polyfit(TABLE_14_DELTA_MM, TABLE_14_FM_N, 1)
    assert slope == pytest.approx(2.56, abs=0.005)
    assert offset == pytest.approx(0.11, abs=0.01)
    c = PAPER_001_FINRAY
    assert c.stiffness_n_per_m == pytest.approx(slope * 1e3, rel=2e-3)  # N/mm → N/m
    predicted = np.array([c.force_n(d * 1e-3) for d in TABLE_14_DELTA_MM])
    assert np.max(np.abs(predicted - TABLE_14_FM_N) / TABLE_14_FM_N) < 0.03


def test_finray_force_to_displacement_inverts_the_line() -> None:
    """δ = (F − 0.11 N)/2.56 N/mm: 15.47 N → 6 mm, 2.67 N → 1 mm, in metres."""
    c = PAPER_001_FINRAY
    assert c.displacement_m(15.47) == pytest.approx(6.0e-3, rel=1e-9)
    assert c.displacement_m(2.67) == pytest.approx(1.0e-3, rel=1e-9)
    assert c.displacement_m(10.0) == pytest.approx((10.0 - 0.11) / 2.56 * 1e-3)
    assert c.force_n(c.displacement_m(7.3)) == pytest.approx(7.3)
    assert c.closing_past_contact_m(10.0) == pytest.approx(2 * c.displacement_m(10.0))


def test_finray_edges_and_calibrated_range() -> None:
    """Forces below the offset need no squeeze; only δ in 1–6 mm counts as calibrated."""
    c = FinRayCalibration()
    assert c.displacement_m(0.05) == 0.0
    assert c.force_n(0.0) == 0.0
    assert c.calibrated(10.0)
    assert c.calibrated(15.47)
    assert c.calibrated(2.67)
    assert not c.calibrated(1.0)
    assert not c.calibrated(20.0)
    lo, hi = c.force_range_n
    assert lo == pytest.approx(2.67)
    assert hi == pytest.approx(15.47)
    assert FINRAY_SCALE.force_max_n == pytest.approx(15.47)
