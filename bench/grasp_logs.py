"""Benchmark of the log grasp optimiser: time per log, and hypervolume against NSGA-II.

Both optimisers get the same problem (``planning.log_grasp.LogGraspProblem``) and the
same number of evaluations. The hypervolume of each final feasible non-dominated set
is computed on objectives normalised with one shared ideal/nadir (the union of both
sets) and one reference point (1.1 in every normalised objective), so the two numbers
are comparable per log. Speed is measured here, never asserted in tests.

Logs come from ``log_factory(seed) -> LogModel``; by default the simulated generator
(``drivers.sim.logs``) is imported lazily, as the synthetic-data tooling does — the
planner itself never imports the simulator.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.problem import Problem
from pymoo.indicators.hv import HV
from pymoo.optimize import minimize

from planning.log_grasp import CONSTRAINT_NAMES, N_OBJ, LogGraspConfig, LogGraspProblem
from planning.log_model import LogModel, build_log_model
from planning.moead import VectorisedMOEAD, nondominated, violation

FloatArray = NDArray[np.float64]
LogFactory = Callable[[int], LogModel]


def simulated_log_model(seed: int) -> LogModel:
    """Generate simulated log ``seed`` and build its model from the scan only."""
    from drivers.sim.logs import generate_log

    g = generate_log(seed)
    return build_log_model(
        g.log_id,
        np.asarray(g.scanned_mesh.vertices),
        g.species,
        g.design_joints,
        volume_m3=float(g.scanned_mesh.volume),
        centroid_m=np.asarray(g.scanned_mesh.center_mass),
    )


class _PymooLogGrasp(Problem):  # type: ignore[misc]
    """The same problem as pymoo sees it (whole-population evaluation)."""

    def __init__(self, problem: LogGraspProblem) -> None:
        super().__init__(
            n_var=3,
            n_obj=N_OBJ,
            n_ieq_constr=len(CONSTRAINT_NAMES),
            xl=problem.xl,
            xu=problem.xu,
        )
        self.inner = problem

    def _evaluate(self, x: FloatArray, out: dict[str, Any], *args: Any, **kwargs: Any) -> None:
        out["F"], out["G"] = self.inner.evaluate(x)


def _feasible_front(F: FloatArray, G: FloatArray) -> FloatArray:
    feas = violation(G) <= 0
    Ff = F[feas]
    return Ff[nondominated(Ff)] if len(Ff) else Ff.reshape(0, F.shape[1])


def shared_hypervolumes(fronts: list[FloatArray]) -> list[float]:
    """Hypervolume of each front, all normalised with the union's ideal and nadir."""
    non_empty = [f for f in fronts if len(f)]
    if not non_empty:
        return [0.0 for _ in fronts]
    union = np.vstack(non_empty)
    lo, hi = union.min(axis=0), union.max(axis=0)
    scale = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    hv = HV(ref_point=np.full(union.shape[1], 1.1))
    return [float(hv((f - lo) / scale)) if len(f) else 0.0 for f in fronts]


def bench_grasp_logs(
    n_logs: int,
    seed: int,
    config: LogGraspConfig | None = None,
    log_factory: LogFactory | None = None,
) -> dict[str, Any]:
    """Optimise ``n_logs`` logs (seeds ``seed``…) with our MOEA/D and with NSGA-II."""
    cfg = config or LogGraspConfig()
    make = log_factory or simulated_log_model
    rows: list[dict[str, Any]] = []
    for i in range(n_logs):
        t0 = time.perf_counter()
        model = make(seed + i)
        t_model = time.perf_counter() - t0
        problem = LogGraspProblem(model, cfg)
        algo = VectorisedMOEAD(N_OBJ, cfg.moead)
        t0 = time.perf_counter()
        res = algo.minimize(problem.evaluate, problem.xl, problem.xu)
        t_moead = time.perf_counter() - t0
        budget = res.n_eval
        t0 = time.perf_counter()
        nsga = minimize(
            _PymooLogGrasp(problem),
            NSGA2(pop_size=algo.pop_size),
            ("n_eval", budget),
            seed=cfg.moead.seed,
            verbose=False,
        )
        t_nsga = time.perf_counter() - t0
        pop = nsga.pop
        F_n = np.asarray(pop.get("F"), dtype=np.float64)
        G_n = np.asarray(pop.get("G"), dtype=np.float64)
        front_m = _feasible_front(res.F, res.G)
        front_n = _feasible_front(F_n, G_n)
        hv_m, hv_n = shared_hypervolumes([front_m, front_n])
        rows.append(
            {
                "log_id": model.log_id,
                "n_joints": len(model.design_joints),
                "n_knots": len(model.knots),
                "model_s": t_model,
                "moead_s": t_moead,
                "nsga2_s": t_nsga,
                "n_eval": budget,
                "moead_front": len(front_m),
                "nsga2_front": len(front_n),
                "moead_hv": hv_m,
                "nsga2_hv": hv_n,
            }
        )

    def mean(key: str) -> float:
        return float(np.mean([r[key] for r in rows])) if rows else 0.0

    return {
        "n_logs": n_logs,
        "seed": seed,
        "pop_size": len(VectorisedMOEAD(N_OBJ, cfg.moead).ref_dirs),
        "n_gen": cfg.moead.n_gen,
        "seconds_per_log": mean("model_s") + mean("moead_s"),
        "model_s_mean": mean("model_s"),
        "moead_s_mean": mean("moead_s"),
        "nsga2_s_mean": mean("nsga2_s"),
        "moead_hv_mean": mean("moead_hv"),
        "nsga2_hv_mean": mean("nsga2_hv"),
        "moead_wins": sum(r["moead_hv"] > r["nsga2_hv"] for r in rows),
        "logs": rows,
    }


def format_grasp_bench(d: dict[str, Any]) -> str:
    """A plain-text table of ``bench_grasp_logs`` output."""
    lines = [
        f"log grasp benchmark: {d['n_logs']} logs from seed {d['seed']}, "
        f"MOEA/D pop {d['pop_size']} x {d['n_gen']} gen, NSGA-II same evaluations",
        f"{'log':<22}{'J':>3}{'K':>3}{'evals':>7}{'moead s':>9}{'nsga2 s':>9}"
        f"{'|PF| m':>8}{'|PF| n':>8}{'HV moead':>10}{'HV nsga2':>10}",
    ]
    for r in d["logs"]:
        lines.append(
            f"{r['log_id']:<22}{r['n_joints']:>3}{r['n_knots']:>3}{r['n_eval']:>7}"
            f"{r['moead_s']:>9.2f}{r['nsga2_s']:>9.2f}{r['moead_front']:>8}{r['nsga2_front']:>8}"
            f"{r['moead_hv']:>10.4f}{r['nsga2_hv']:>10.4f}"
        )
    lines.append(
        f"seconds per log (model + MOEA/D): {d['seconds_per_log']:.2f}  "
        f"(model {d['model_s_mean']:.2f}, MOEA/D {d['moead_s_mean']:.2f}, "
        f"NSGA-II {d['nsga2_s_mean']:.2f})"
    )
    lines.append(
        f"mean HV: MOEA/D {d['moead_hv_mean']:.4f}, NSGA-II {d['nsga2_hv_mean']:.4f}; "
        f"MOEA/D higher on {d['moead_wins']}/{d['n_logs']} logs"
    )
    return "\n".join(lines)
