"""Tests for the log grasp benchmark (structure and hypervolume normalisation, not speed)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.grasp_logs import bench_grasp_logs, format_grasp_bench, shared_hypervolumes
from planning.log_grasp import LogGraspConfig
from planning.moead import MOEADConfig


def test_shared_hypervolume_orders_dominating_fronts():
    """A front that dominates another gets the larger hypervolume under shared normalisation."""
    good = np.array([[0.0, 1.0], [1.0, 0.0], [0.4, 0.4]])
    bad = good + 0.3
    hv_good, hv_bad = shared_hypervolumes([good, bad])
    assert hv_good > hv_bad > 0
    assert shared_hypervolumes([good, np.zeros((0, 2))])[1] == 0.0


def test_bench_reports_both_optimisers_on_the_same_budget():
    """One tiny benchmark run gives times, budgets and hypervolumes for both optimisers."""
    cfg = LogGraspConfig(moead=MOEADConfig(n_partitions=2, n_gen=3, n_neighbors=5))
    d = bench_grasp_logs(1, 3, config=cfg)
    row = d["logs"][0]
    assert row["n_eval"] == 21 * 4
    assert row["moead_hv"] >= 0
    assert row["nsga2_hv"] >= 0
    assert d["seconds_per_log"] == pytest.approx(d["model_s_mean"] + d["moead_s_mean"])
    text = format_grasp_bench(d)
    assert row["log_id"] in text
    assert "NSGA-II" in text
