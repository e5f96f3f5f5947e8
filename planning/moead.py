"""A vectorised, constrained MOEA/D on pymoo's building blocks.

pymoo's own ``MOEAD`` evaluates one offspring at a time and refuses constrained
problems. This one keeps MOEA/D's structure (Zhang & Li 2007): one subproblem per
reference direction (``pymoo.util.ref_dirs.get_reference_directions``), a neighbourhood
of the T closest directions, mating inside the neighbourhood with probability δ, and at
most ``n_r`` neighbours replaced per child, scored by a pymoo decomposition
(``Tchebicheff`` or ``PBI``) of normalised objectives. Differences:

- a whole generation of children (one per subproblem) is made and evaluated at once,
  so the problem fills F (n, m) and G (n, k) arrays, pymoo-style;
- constraints are handled feasibility-first (Deb's rules inside the replacement step):
  smaller total violation wins, equal violation falls back to the decomposition value.

Variation is DE/rand/1/bin followed by polynomial mutation, both clipped to bounds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pymoo.decomposition.pbi import PBI
from pymoo.decomposition.tchebicheff import Tchebicheff
from pymoo.util.ref_dirs import get_reference_directions

from common.errors import PlanningError

FloatArray = NDArray[np.float64]
Evaluate = Callable[[FloatArray], tuple[FloatArray, FloatArray]]
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class MOEADConfig:
    """MOEA/D settings. ``n_partitions`` fixes the population (Das–Dennis directions)."""

    n_partitions: int = 3  # 6 objectives: 3 → 56 subproblems, 4 → 126
    n_gen: int = 60
    n_neighbors: int = 12
    prob_neighbor_mating: float = 0.9
    max_replacements: int = 2
    decomposition: Literal["tchebicheff", "pbi"] = "tchebicheff"
    pbi_theta: float = 5.0
    de_f: float = 0.5
    de_cr: float = 0.9
    mutation_eta: float = 20.0
    mutation_prob: float | None = None  # None: 1 / n_var
    seed: int = 0


@dataclass(frozen=True)
class MOEADResult:
    """Final population: one solution per subproblem, with objectives and constraints."""

    X: FloatArray  # (n, n_var)
    F: FloatArray  # (n, n_obj)
    G: FloatArray  # (n, n_constr), feasible where <= 0
    CV: FloatArray  # (n,), total violation
    ref_dirs: FloatArray
    n_eval: int

    @property
    def feasible(self) -> NDArray[np.bool_]:
        """Mask of feasible members."""
        return np.asarray(self.CV <= 0.0)


def violation(G: FloatArray) -> FloatArray:
    """Total constraint violation per row of G (constraints satisfied at G <= 0)."""
    if G.size == 0:
        return np.zeros(G.shape[0])
    return np.asarray(np.sum(np.maximum(G, 0.0), axis=1), dtype=np.float64)


def nondominated(F: FloatArray) -> NDArray[np.bool_]:
    """Mask of the rows of F that no other row dominates (minimisation)."""
    n = len(F)
    if n == 0:
        return np.zeros(0, dtype=bool)
    le = np.all(F[:, None, :] <= F[None, :, :], axis=2)
    lt = np.any(F[:, None, :] < F[None, :, :], axis=2)
    dominated = np.any(le & lt, axis=0)
    return np.asarray(~dominated)


def reference_directions(n_obj: int, n_partitions: int) -> FloatArray:
    """Das–Dennis reference directions from pymoo."""
    return np.asarray(
        get_reference_directions("das-dennis", n_obj, n_partitions=n_partitions),
        dtype=np.float64,
    )


def _polynomial_mutation(
    X: FloatArray,
    xl: FloatArray,
    xu: FloatArray,
    *,
    eta: float,
    prob: float,
    rng: np.random.Generator,
) -> FloatArray:
    span = xu - xl
    u = rng.random(X.shape)
    mutate = rng.random(X.shape) < prob
    delta1 = (X - xl) / span
    delta2 = (xu - X) / span
    mut_pow = 1.0 / (eta + 1.0)
    lo = u < 0.5
    xy = np.where(lo, 1.0 - delta1, 1.0 - delta2)
    val = np.where(
        lo,
        2.0 * u + (1.0 - 2.0 * u) * xy ** (eta + 1.0),
        2.0 * (1.0 - u) + 2.0 * (u - 0.5) * xy ** (eta + 1.0),
    )
    dq = np.where(lo, val**mut_pow - 1.0, 1.0 - val**mut_pow)
    Xn = np.where(mutate, X + dq * span, X)
    return np.asarray(np.clip(Xn, xl, xu))


class VectorisedMOEAD:
    """Constrained MOEA/D evaluating whole generations at once."""

    def __init__(self, n_obj: int, config: MOEADConfig | None = None) -> None:
        self.config = config or MOEADConfig()
        self.n_obj = n_obj
        self.ref_dirs = reference_directions(n_obj, self.config.n_partitions)
        n = len(self.ref_dirs)
        if n < 4:
            raise PlanningError(f"MOEA/D needs at least 4 subproblems, got {n}")
        t = min(self.config.n_neighbors, n)
        d = np.linalg.norm(self.ref_dirs[:, None, :] - self.ref_dirs[None, :, :], axis=2)
        self.neighbors = np.argsort(d, axis=1, kind="stable")[:, :t]
        self.decomposition = (
            PBI(theta=self.config.pbi_theta)
            if self.config.decomposition == "pbi"
            else Tchebicheff()
        )

    @property
    def pop_size(self) -> int:
        """Number of subproblems (one solution each)."""
        return len(self.ref_dirs)

    def _decompose(
        self, F: FloatArray, w: FloatArray, z: FloatArray, nad: FloatArray
    ) -> FloatArray:
        Fn = (F - z) / np.maximum(nad - z, 1e-12)
        out = self.decomposition.do(Fn, weights=w, ideal_point=np.zeros(self.n_obj))
        return np.asarray(out, dtype=np.float64).reshape(-1)

    def minimize(
        self,
        evaluate: Evaluate,
        xl: FloatArray,
        xu: FloatArray,
        progress: Progress | None = None,
        X0: FloatArray | None = None,
    ) -> MOEADResult:
        """Run the configured number of generations; ``progress(gen, n_gen)`` after each."""
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        xl = np.asarray(xl, dtype=np.float64)
        xu = np.asarray(xu, dtype=np.float64)
        n, n_var = self.pop_size, len(xl)
        if np.any(xu <= xl):
            raise PlanningError("MOEA/D bounds need xu > xl in every variable")
        X = xl + rng.random((n, n_var)) * (xu - xl) if X0 is None else np.array(X0, dtype=float)
        F, G = evaluate(X)
        CV = violation(G)
        n_eval = n
        z = F.min(axis=0)
        pm = cfg.mutation_prob if cfg.mutation_prob is not None else 1.0 / n_var
        for gen in range(cfg.n_gen):
            # Mating pools: the neighbourhood, or the whole population.
            use_nb = rng.random(n) < cfg.prob_neighbor_mating
            pools = [self.neighbors[i] if use_nb[i] else np.arange(n) for i in range(n)]
            picks = np.array([rng.choice(p, 3, replace=len(p) < 3) for p in pools])
            Xa, Xb, Xc = X[picks[:, 0]], X[picks[:, 1]], X[picks[:, 2]]
            mutant = Xa + cfg.de_f * (Xb - Xc)
            cross = rng.random((n, n_var)) < cfg.de_cr
            cross[np.arange(n), rng.integers(0, n_var, n)] = True
            Xn = np.where(cross, mutant, X)
            # Reflect out-of-bound DE moves back inside, then mutate.
            Xn = np.where(Xn < xl, xl + rng.random((n, n_var)) * (X - xl), Xn)
            Xn = np.where(Xn > xu, xu - rng.random((n, n_var)) * (xu - X), Xn)
            Xn = _polynomial_mutation(Xn, xl, xu, eta=cfg.mutation_eta, prob=pm, rng=rng)
            Fn_, Gn_ = evaluate(Xn)
            CVn_ = violation(Gn_)
            n_eval += n
            feas_all = np.concatenate([CV <= 0, CVn_ <= 0])
            F_all = np.vstack([F, Fn_])
            z = np.minimum(z, Fn_.min(axis=0))
            ref = F_all[feas_all] if feas_all.sum() >= 2 else F_all
            nad = ref.max(axis=0)
            for i in rng.permutation(n):
                nb = pools[i]
                nb = nb[rng.permutation(len(nb))]
                w = self.ref_dirs[nb]
                g_old = self._decompose(F[nb], w, z, nad)
                g_new = self._decompose(np.repeat(Fn_[i : i + 1], len(nb), axis=0), w, z, nad)
                better = (CVn_[i] < CV[nb]) | ((CVn_[i] == CV[nb]) & (g_new < g_old))
                chosen = nb[better][: cfg.max_replacements]
                if len(chosen):
                    X[chosen] = Xn[i]
                    F[chosen] = Fn_[i]
                    G[chosen] = Gn_[i]
                    CV[chosen] = CVn_[i]
            if progress is not None:
                progress(gen + 1, cfg.n_gen)
        return MOEADResult(X=X, F=F, G=G, CV=CV, ref_dirs=self.ref_dirs, n_eval=n_eval)
