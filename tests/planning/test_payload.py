"""``planning.payload``: the load that left the flange, from two torque reads at one pose."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import PlanningError
from planning.kinematics import AUBO_I5
from planning.payload import GRAVITY_M_S2, flange_jacobian, payload_change

Q_OVER_BIN = (2.2, -0.1, 1.6, 0.2, 1.57, 0.4)


def _holding_torques(q: tuple[float, ...], mass_kg: float, com_m: np.ndarray) -> np.ndarray:
    """What the joints apply to hold ``mass_kg`` at ``com_m`` (base frame, from the
    flange), by the principle of virtual work: the load's potential m g z, differentiated
    numerically (independent of the Jacobian the fit uses)."""
    R0 = AUBO_I5.fk(np.asarray(q))[:3, :3]
    c_flange = R0.T @ com_m  # the load is fixed in the flange frame

    def height(qq: np.ndarray) -> float:
        T = AUBO_I5.fk(qq)
        return float((T[:3, :3] @ c_flange + T[:3, 3])[2])

    tau = np.zeros(6)
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = 1e-6
        tau[i] = (
            mass_kg * GRAVITY_M_S2 * (height(np.add(q, dq)) - height(np.subtract(q, dq))) / 2e-6
        )
    return tau


@pytest.mark.parametrize(
    ("mass_kg", "com_m"),
    [(0.5, (0.0, 0.0, 0.14)), (1.8, (0.06, -0.03, 0.16)), (0.35, (-0.1, 0.08, 0.12))],
)
def test_the_mass_that_left_is_recovered_wherever_it_hung(
    mass_kg: float, com_m: tuple[float, float, float]
) -> None:
    """Torques of the arm alone plus a load, then the arm alone: the fit finds the
    load's mass and where it hung (x, y from the flange), with nothing unexplained."""
    arm_alone = np.array([0.0, 31.0, -12.0, 2.0, 0.3, 0.0])  # whatever the arm needs itself
    loaded = arm_alone + _holding_torques(Q_OVER_BIN, mass_kg, np.asarray(com_m))
    change = payload_change(AUBO_I5, Q_OVER_BIN, loaded, arm_alone)
    assert change.mass_kg == pytest.approx(mass_kg, abs=1e-4)
    assert change.com_xy_m == pytest.approx(com_m[:2], abs=1e-3)
    assert change.residual_nm < 1e-4


def test_a_load_that_joined_weighs_negative() -> None:
    """Reads the other way round (the jaws took a load): the change is negative."""
    base = np.zeros(6)
    loaded = _holding_torques(Q_OVER_BIN, 0.62, np.array([0.0, 0.0, 0.14]))
    assert payload_change(AUBO_I5, Q_OVER_BIN, base, loaded).mass_kg == pytest.approx(
        -0.62, abs=1e-4
    )


def test_noisy_reads_weigh_within_the_noise() -> None:
    """0.05 N m of noise on every joint of each read (the emulator's current noise of
    0.01 A at 4-12 N m/A, averaged over four reads): the weight stays within 0.15 kg."""
    rng = np.random.default_rng(3)
    loaded = _holding_torques(Q_OVER_BIN, 0.5, np.array([0.02, 0.0, 0.14]))
    masses = [
        payload_change(
            AUBO_I5, Q_OVER_BIN, loaded + rng.normal(0, 0.05, 6), rng.normal(0, 0.05, 6)
        ).mass_kg
        for _ in range(200)
    ]
    assert abs(float(np.mean(masses)) - 0.5) < 0.02
    assert max(abs(m - 0.5) for m in masses) < 0.15


def test_a_change_no_single_load_explains_leaves_a_residual() -> None:
    """A torque change on the base joint alone (its axis is vertical: no weight moves
    it) is no hanging load: the residual says so."""
    change = payload_change(AUBO_I5, Q_OVER_BIN, np.array([3.0, 0, 0, 0, 0, 0]), np.zeros(6))
    assert change.residual_nm > 1.0


def test_the_jacobian_moves_the_flange_as_the_forward_kinematics_does() -> None:
    """A small joint step moves the flange by J dq (linear rows)."""
    q = np.asarray(Q_OVER_BIN)
    dq = np.array([1e-4, -2e-4, 1.5e-4, 1e-4, -1e-4, 2e-4])
    J = flange_jacobian(AUBO_I5, q)
    moved = AUBO_I5.fk(q + dq)[:3, 3] - AUBO_I5.fk(q)[:3, 3]
    np.testing.assert_allclose(J[:3] @ dq, moved, atol=1e-7)


@pytest.mark.parametrize(
    ("before", "after"),
    [((0.0,) * 5, (0.0,) * 6), ((0.0,) * 6, (0.0, 0.0, float("nan"), 0.0, 0.0, 0.0))],
)
def test_reads_of_the_wrong_length_or_not_finite_are_refused(
    before: tuple[float, ...], after: tuple[float, ...]
) -> None:
    with pytest.raises(PlanningError, match="payload"):
        payload_change(AUBO_I5, Q_OVER_BIN, before, after)
