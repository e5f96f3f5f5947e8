"""Tests for the vectorised constrained MOEA/D."""

from __future__ import annotations

import numpy as np
import pytest
from pymoo.problems import get_problem

from common.errors import PlanningError
from planning.moead import MOEADConfig, VectorisedMOEAD, nondominated, violation


def _bnh():
    p = get_problem("bnh")

    def evaluate(X):
        out = p.evaluate(X, return_as_dictionary=True)
        return np.asarray(out["F"], dtype=float), np.asarray(out["G"], dtype=float)

    return p, evaluate


def test_solves_constrained_bnh_close_to_its_front():
    """On the constrained BNH problem every final member is feasible and near the true front."""
    p, evaluate = _bnh()
    algo = VectorisedMOEAD(2, MOEADConfig(n_partitions=29, n_gen=60, n_neighbors=8, seed=3))
    res = algo.minimize(evaluate, p.xl, p.xu)
    assert res.feasible.all()
    pf = p.pareto_front()
    scale = pf.max(axis=0) - pf.min(axis=0)
    d = np.linalg.norm((res.F[:, None, :] - pf[None]) / scale, axis=2).min(axis=1)
    assert np.median(d) < 0.02
    assert res.n_eval == 30 * 61


def test_feasibility_first_escapes_an_infeasible_start():
    """Starting from a fully infeasible population, violation goes to zero."""

    def evaluate(X):
        F = np.column_stack([X[:, 0], 1.0 - X[:, 0] + X[:, 1] ** 2])
        G = np.column_stack([0.8 - X[:, 0] - X[:, 1]])  # needs x0 + x1 >= 0.8
        return F, G

    algo = VectorisedMOEAD(2, MOEADConfig(n_partitions=9, n_gen=30, seed=1))
    X0 = np.full((10, 2), 0.05) + np.linspace(0, 0.05, 10)[:, None]
    res = algo.minimize(evaluate, np.zeros(2), np.ones(2), X0=X0)
    assert violation(evaluate(X0)[1]).min() > 0
    assert res.feasible.all()


def test_same_seed_same_result_and_progress_reported():
    """A fixed seed reproduces the run exactly; progress is called once per generation."""
    p, evaluate = _bnh()
    calls: list[tuple[int, int]] = []
    cfg = MOEADConfig(n_partitions=9, n_gen=5, seed=7)
    a = VectorisedMOEAD(2, cfg).minimize(
        evaluate, p.xl, p.xu, progress=lambda g, n: calls.append((g, n))
    )
    b = VectorisedMOEAD(2, cfg).minimize(evaluate, p.xl, p.xu)
    assert np.array_equal(a.X, b.X)
    assert calls == [(g, 5) for g in range(1, 6)]


def test_pbi_decomposition_runs():
    """The PBI decomposition also converges on BNH to feasible solutions."""
    p, evaluate = _bnh()
    cfg = MOEADConfig(n_partitions=9, n_gen=20, decomposition="pbi", seed=2)
    res = VectorisedMOEAD(2, cfg).minimize(evaluate, p.xl, p.xu)
    assert res.feasible.all()
    assert res.F[:, 0].max() - res.F[:, 0].min() > 10.0  # spread along the front


def test_nondominated_mask():
    """Only rows no other row dominates are kept."""
    F = np.array([[1.0, 2.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0], [3.0, 0.5]])
    assert nondominated(F).tolist() == [True, True, False, True, True]


def test_bad_bounds_and_tiny_population_are_rejected():
    """Inverted bounds or fewer than four subproblems break the contract."""
    with pytest.raises(PlanningError):
        VectorisedMOEAD(2, MOEADConfig(n_partitions=2))
    algo = VectorisedMOEAD(2, MOEADConfig(n_partitions=5, n_gen=1))
    with pytest.raises(PlanningError):
        algo.minimize(lambda X: (X, X[:, :0]), np.ones(2), np.zeros(2))
