"""The adversarial check: the linear tube's worst-case loads replayed on the nonlinear plant.

For every bounded state i, side s (upper +1, lower -1) and mission step k, the load sequence
w_j = w_c + s r sign(G_k[i, j]) (j < k; w_c afterwards) drives the linearised deployed loop to
the extreme of the tube of x_k,i (a linear function over a box is largest at that vertex).
Deployed on the nonlinear plant, those sequences show how much the linearisation error adds to
the tube where it matters: at its extremes. The sequences are computed from the design alone
(its policy's deviation maps), independently of :func:`ccd.robustness`'s seeded draws.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccd.analysis.robustness import (
    deployed_policy,
    loads,
    rollout_policy,
    state_excess,
    state_ranges,
)
from ccd.analysis.simulate import problem_of
from ccd.model.plant import Discretisation, Packed, linearization, one_step_map
from ccd.model.problem import Problem
from ccd.result import Result

__all__ = ["adversarial", "AdversarialReport", "tube_generators", "EXCESS_TOL"]

EXCESS_TOL = 1e-9  # share of a bound's range below which an excess is rounding, not a failure


@dataclass(frozen=True)
class AdversarialReport:
    """Outcome of :func:`adversarial` for one design.

    Attributes
    ----------
    n_sequences : int
        Disturbance sequences replayed (two per bounded state and mission step).
    worst : float
        Largest state violation on the nonlinear plant, as a share of the bound's range
        (<= 0: every sequence stays inside the bounds).
    linear_worst : float
        The same for the linearised deployed loop (the tube's own prediction of those
        sequences' extremes): <= 0 for a ``tube="mission"`` design.
    excess : dict
        Bound name ("T_h upper", ...) -> largest violation in the state's units, for the bounds
        that some sequence leaves on the nonlinear plant.
    """

    n_sequences: int
    worst: float
    linear_worst: float
    excess: dict

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {"n_sequences": self.n_sequences, "worst": self.worst,
                "linear_worst": self.linear_worst, "excess": dict(self.excess)}


def tube_generators(problem: Problem, result: Result, F=None) -> list[np.ndarray]:
    """Deviation generators of the deployed linearised loop along the design run.

    ``G[k]`` (n_x, k n_d): e_k = sum_j G[k][:, j n_d:(j+1) n_d] (w_j - w_c) / r, i.e. the
    deviation of x_k caused by a unit-scaled load w_j (j < k) through the policy's deviation
    maps (Phi_j, E_j) (``Policy.deviation_map``: A + B K at an affine schedule's points, A
    along the design run for an open loop).
    """
    lin_fn = Packed(linearization(problem, F or one_step_map(problem)))
    policy = deployed_policy(result)
    r_w = 0.5 * (problem.w_ub - problem.w_lb)
    G = np.zeros((problem.n_x, 0))
    out = [G]
    for k in range(problem.n_steps):
        Phi, E = policy.deviation_map(k, lin_fn, result.x, result.u, result.d[k], result.p)
        G = np.hstack([Phi @ G, E * r_w[None, :]])
        out.append(G)
    return out


def adversarial(result: Result, problem: Problem | None = None,
                integrator: str | Discretisation = "rk4", tol: float = EXCESS_TOL
                ) -> AdversarialReport:
    """Replay the linear tube's worst-case load sequences on the nonlinear plant.

    See the module docstring. ``tol``: an excess below this share of the bound's range is
    rounding and not reported in ``excess`` (a back-off round is never spent on it).
    """
    problem = problem or problem_of(result)
    integ = Discretisation(integrator) if isinstance(integrator, str) else integrator
    F = one_step_map(problem, integ)
    G = tube_generators(problem, result, F)
    n, n_x, n_d = problem.n_steps, problem.n_x, problem.n_d
    w_c = 0.5 * (problem.w_ub + problem.w_lb)
    r_w = 0.5 * (problem.w_ub - problem.w_lb)
    x_lb, x_ub = problem.lb("states"), problem.ub("states")
    rng = state_ranges(problem)
    x_nom = np.asarray(result.x, float)
    seqs, linear = [], -np.inf
    for k in range(1, n + 1):
        half = np.sum(np.abs(G[k]), axis=1)
        for i in range(n_x):
            for side, bound in ((1.0, x_ub[i]), (-1.0, x_lb[i])):
                if not np.isfinite(bound):
                    continue
                w = np.tile(w_c, (n, 1))
                w[:k] += side * np.sign(G[k][i]).reshape(k, n_d) * r_w
                seqs.append(w)
                linear = max(linear, side * (x_nom[k, i] + side * half[i] - bound) / rng[i])
    if not seqs:
        return AdversarialReport(0, -np.inf, -np.inf, {})
    D = loads(problem, np.asarray(result.d, float)[None] + np.array(seqs))
    x, _ = rollout_policy(problem, deployed_policy(result), result.p, result.x0, D, F=F)
    below, above = (v.max(axis=(0, 1)) for v in state_excess(problem, x))
    excess = {f"{s.name} {side}": float(v) for j, s in enumerate(problem.states)
              for side, v in (("lower", below[j]), ("upper", above[j])) if v > tol * rng[j]}
    worst = float(np.max(np.maximum(above, below) / rng))
    return AdversarialReport(len(seqs), worst, float(linear), excess)
