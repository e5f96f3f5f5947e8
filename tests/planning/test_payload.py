"""``planning.payload``: the load that left the flange, from two torque reads at one pose."""

from __future__ import annotations

from pathlib import Path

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


def _arm_holding_nm(
    q: np.ndarray, links: list[tuple[float, np.ndarray]], offset: np.ndarray
) -> np.ndarray:
    """What an arm whose links weigh ``links`` (mass, centre in the link's frame) holds at
    ``q``, by virtual work on each link's height (independent of the regressor), plus a
    zero offset per joint."""

    def potential(qq: np.ndarray) -> float:
        F = AUBO_I5.link_frames_batch(qq[None])[0]
        return sum(m * GRAVITY_M_S2 * float((F[i, :3, :3] @ c + F[i, :3, 3])[2])
                   for i, (m, c) in enumerate(links))  # fmt: skip

    tau = np.zeros(6)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = 1e-6
        tau[j] = (potential(q + dq) - potential(q - dq)) / 2e-6
    return tau + offset


def _random_arm(seed: int) -> tuple[list[tuple[float, np.ndarray]], np.ndarray]:
    rng = np.random.default_rng(seed)
    links = [(float(rng.uniform(0.3, 10.0)), rng.uniform(-0.2, 0.2, 3)) for _ in range(6)]
    return links, rng.normal(0.0, 0.3, 6)


def test_the_link_frames_end_at_the_flange() -> None:
    q = np.random.default_rng(3).uniform(-2.0, 2.0, (5, 6))
    np.testing.assert_allclose(AUBO_I5.link_frames_batch(q)[:, -1], AUBO_I5.fk_batch(q), atol=1e-12)


def test_the_empty_arm_learnt_at_a_few_poses_is_known_at_others_and_weighs_a_load() -> None:
    """Reads of an arm of unknown link masses and centres at the tool planner's tare
    poses (over the bed) are explained to 1e-6 N m, and so are the empty arm's torques
    at lift poses it was never read at; there, a 0.62 kg tool hanging off the TCP
    weighs 0.62 kg by ``payload_change`` against the learnt empty arm."""
    from cells.tool_planner import ToolPlanner, ToolPlannerConfig
    from planning.payload import fit_gravity
    from planning.tool_grasp import top_down_tcp

    links, offset = _random_arm(11)
    planner = ToolPlanner(ToolPlannerConfig())
    poses = planner.tare_poses("picker")
    assert len(poses) == 13  # twelve over the bed, then home
    reads = [_arm_holding_nm(np.asarray(q), links, offset) for q in poses]
    model = fit_gravity(AUBO_I5, poses, reads)
    assert model.rms_nm < 1e-6
    rng = np.random.default_rng(12)
    for _ in range(8):  # lifts over the bed, the TCP 0.15-0.30 m up, any turn
        T = top_down_tcp(
            np.array([rng.uniform(0.25, 0.8), rng.uniform(-0.4, 0.4), rng.uniform(0.15, 0.3)]),
            rng.uniform(-np.pi, np.pi),
        )
        ik = AUBO_I5.ik(T @ np.linalg.inv(planner._T_ft), poses[0])
        if not ik.ok:
            continue
        q = ik.best_rad
        assert model.unidentified(AUBO_I5, q) < 1e-6
        empty = _arm_holding_nm(q, links, offset)
        np.testing.assert_allclose(model.torques_nm(AUBO_I5, q), empty, atol=1e-5)
        held = empty + _holding_torques(tuple(q), 0.62, np.array([0.03, -0.02, 0.0]))
        change = payload_change(AUBO_I5, q, held, model.torques_nm(AUBO_I5, q))
        assert change.mass_kg == pytest.approx(0.62, abs=1e-4)


def test_poses_that_tell_too_little_say_so() -> None:
    """Learnt at poses that differ only in the base joint (which gravity does not
    load), the model tells nothing of the shoulder's load elsewhere: ``unidentified``
    says so; where it was read, it says 0."""
    from planning.payload import fit_gravity

    links, offset = _random_arm(5)
    q0 = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
    poses = [q0 + np.array([a, 0, 0, 0, 0, 0]) for a in (-0.5, 0.0, 0.5, 1.0)]
    model = fit_gravity(AUBO_I5, poses, [_arm_holding_nm(q, links, offset) for q in poses])
    assert model.unidentified(AUBO_I5, poses[1]) < 1e-9
    assert model.unidentified(AUBO_I5, q0 + np.array([0, 0.4, -0.3, 0.2, 0.3, 0])) > 0.05


@pytest.mark.parametrize(
    ("q", "tau"),
    [([], []), ([[0.0] * 6], [[0.0] * 5]), ([[0.0] * 6], [[float("nan")] * 6])],
)
def test_gravity_fit_refuses_reads_it_cannot_use(
    q: list[list[float]], tau: list[list[float]]
) -> None:
    from planning.payload import fit_gravity

    with pytest.raises(PlanningError, match="gravity fit"):
        fit_gravity(AUBO_I5, q, tau)


def test_the_learnt_empty_arm_is_kept_for_the_next_start_while_it_still_fits(
    tmp_path: Path,
) -> None:
    """``learn_empty_arm`` keeps its fit in the run directory; the next planner keeps it
    where it explains the read at home (the last tare pose), drops it where the arm
    changed (a heavier gripper), and a file it cannot read is no error, only unread."""
    from cells.tool_planner import ToolPlanner, ToolPlannerConfig

    links, offset = _random_arm(21)
    path = tmp_path / "empty_arm.json"
    first = ToolPlanner(ToolPlannerConfig(), path)
    poses = first.tare_poses("picker")
    assert poses[-1] == ToolPlannerConfig().home_rad
    reads = tuple(tuple(_arm_holding_nm(np.asarray(q), links, offset)) for q in poses)
    assert first.learn_empty_arm("picker", poses, reads).ok
    assert path.exists()
    home, at_home = poses[-1], reads[-1]
    assert ToolPlanner(ToolPlannerConfig(), path).empty_arm_checks("picker", home, at_home)
    heavier = [(m + (1.0 if i == 5 else 0.0), c) for i, (m, c) in enumerate(links)]
    changed = tuple(_arm_holding_nm(np.asarray(home), heavier, offset))
    second = ToolPlanner(ToolPlannerConfig(), path)
    assert not second.empty_arm_checks("picker", home, changed)
    assert second.load_held("picker", home, changed) is None  # dropped
    path.write_text("{not json")
    assert not ToolPlanner(ToolPlannerConfig(), path).empty_arm_checks("picker", home, at_home)
    assert not ToolPlanner(ToolPlannerConfig()).empty_arm_checks("picker", home, at_home)
