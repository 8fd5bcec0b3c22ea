"""Robustness certificate: a design deployed under many disturbance realisations inside W.

Each realisation is d_k + w_k with w_k in the box W, piecewise constant with random hold
times (1 to ``max_hold`` samples): half of the draws switch between vertices of W (each
disturbance channel independently), half hold uniform values. The same seed gives the same
draws for every design, so designs are compared on identical loads. The rollouts are batched:
one call of the mapped one-step map per mission step for all draws at once (RK4; see
``ccd.model.plant``), and the rCCD schedule's feedback is applied to all draws with numpy.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ccd.analysis.simulate import problem_of
from ccd.errors import ProblemDefinitionError
from ccd.model.plant import Discretisation, one_step_map
from ccd.model.problem import Problem
from ccd.result import Result

__all__ = ["robustness", "RobustnessReport", "draw_uncertainty", "rollout_many",
           "rollout_policy", "deployed_policy", "batch_map", "state_excess", "state_ranges", "loads"]


def draw_uncertainty(problem: Problem, n: int, seed: int = 0, max_hold: int = 20
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Draw n uncertainty sequences w (n, n_steps, n_d) inside W, and their kinds.

    Returns
    -------
    w : ndarray (n, n_steps, n_d)
    kind : ndarray of str (n,)
        ``"vertex"`` (switching between vertices) or ``"uniform"``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ProblemDefinitionError(f"n = {n!r}; expected an int >= 1 (number of draws).")
    rng = np.random.default_rng(seed)
    n_steps, n_d = problem.n_steps, problem.n_d
    lb, ub = problem.w_lb, problem.w_ub
    kind = np.where(np.arange(n) % 2 == 0, "vertex", "uniform")
    w = np.empty((n, n_steps, n_d))
    for i in range(n):
        for j in range(n_d):
            k = 0
            while k < n_steps:
                hold = int(rng.integers(1, max_hold + 1))
                if kind[i] == "vertex":
                    value = lb[j] if rng.random() < 0.5 else ub[j]
                else:
                    value = rng.uniform(lb[j], ub[j])
                w[i, k:k + hold, j] = value
                k += hold
    return w, kind


def loads(problem: Problem, D: np.ndarray) -> np.ndarray:
    """Profiles clipped to the disturbances' physical ranges (e.g. Q_h >= 0), which win over W."""
    lo = np.array([s.lb for s in problem.disturbances])
    hi = np.array([s.ub for s in problem.disturbances])
    return np.clip(D, lo, hi)


def state_ranges(problem: Problem) -> np.ndarray:
    x_lb, x_ub = problem.lb("states"), problem.ub("states")
    return np.where(np.isfinite(x_ub - x_lb), x_ub - x_lb, 1.0)


def state_excess(problem: Problem, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far rollouts x (n, n_steps + 1, n_x) go below / above the state bounds after x_0.

    In the states' units; -inf where a side is unbounded, +inf where the plant blew up.
    """
    x_lb, x_ub = problem.lb("states"), problem.ub("states")
    bad = ~np.isfinite(x[:, 1:])
    below = np.where(bad, np.inf, x_lb - x[:, 1:])
    above = np.where(bad, np.inf, x[:, 1:] - x_ub)
    return (np.where(np.isfinite(x_lb), below, -np.inf),
            np.where(np.isfinite(x_ub), above, -np.inf))


def batch_map(F, n_draws: int):
    """Map the one-step map over n_draws columns (threads for large batches)."""
    threads = os.cpu_count() or 1
    if threads > 1 and n_draws >= 64:  # small batches: threads cost more than they save
        return F.map(n_draws, "thread", threads)
    return F.map(n_draws)


def rollout_policy(problem: Problem, policy, p, x0, D: np.ndarray, F=None,
                   integrator: str | Discretisation = "rk4", Fm=None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Deploy a policy (``ccd.control.policy``) under many profiles at once.

    Parameters
    ----------
    policy : Policy
        What the design runs online (its ``inputs`` law, applied to all draws at once).
    p, x0 : ndarray
        Design and initial state.
    D : ndarray (n_draws, n_steps, n_d)
        Disturbance profiles.
    Fm : casadi.Function, optional
        A prebuilt ``batch_map(F, n_draws)`` (callers that roll out repeatedly).

    Returns
    -------
    x : ndarray (n_draws, n_steps + 1, n_x)
    u : ndarray (n_draws, n_steps, n_u)
    """
    n_draws = D.shape[0]
    if Fm is None:
        integ = Discretisation(integrator) if isinstance(integrator, str) else integrator
        Fm = batch_map(F or one_step_map(problem, integ), n_draws)
    P = np.repeat(np.asarray(p, float).reshape(-1, 1), n_draws, axis=1)
    x = np.empty((n_draws, problem.n_steps + 1, problem.n_x))
    u = np.empty((n_draws, problem.n_steps, problem.n_u))
    x[:, 0] = x0
    u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
    for k in range(problem.n_steps):
        u[:, k] = policy.inputs(k, x[:, k], u_lb, u_ub)
        x[:, k + 1] = np.array(Fm(x[:, k].T, u[:, k].T, D[:, k].T, P)).T
    return x, u


def rollout_many(problem: Problem, result: Result, D: np.ndarray, F=None,
                 integrator: str | Discretisation = "rk4", Fm=None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Deploy a design's policy under many profiles at once (:func:`rollout_policy`)."""
    return rollout_policy(problem, deployed_policy(result), result.p, result.x0, D, F,
                          integrator, Fm)


def deployed_policy(result: Result):
    """The policy a result deploys.

    Raises
    ------
    ProblemDefinitionError
        When the result holds no deployable policy (a method that found no design).
    """
    if result.policy is None:
        raise ProblemDefinitionError(
            f"the {result.method} result ({result.status.value}: {result.message}) holds no "
            "deployable policy; expected a design with a schedule or an input sequence.")
    return result.policy


@dataclass(frozen=True)
class RobustnessReport:
    """Outcome of :func:`robustness` for one design.

    Attributes
    ----------
    n, seed : int
    threshold : float
        A draw "violates" when some state leaves its bounds by more than this share of the
        bound's range.
    share_violating : float
        Share of draws with a state violation above the threshold.
    worst : float
        Largest scaled state violation over all draws.
    worst_per_draw : ndarray (n,)
        Largest scaled state violation of each draw (<= 0: inside the bounds).
    failures : dict
        Constraint name ("T_h lower", ...) -> number of draws in which it is violated.
    most_failing : str
        The constraint violated in the most draws ("" when none).
    """

    n: int
    seed: int
    threshold: float
    share_violating: float
    worst: float
    worst_per_draw: np.ndarray
    failures: dict
    most_failing: str

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {"n": self.n, "seed": self.seed, "threshold": self.threshold,
                "share_violating": self.share_violating, "violating": int(
                    np.sum(self.worst_per_draw > self.threshold)),
                "worst": self.worst, "failures": self.failures,
                "most_failing": self.most_failing}


def robustness(result: Result, n: int = 1000, seed: int = 0, threshold: float = 1e-3,
               problem: Problem | None = None, profile: np.ndarray | None = None
               ) -> RobustnessReport:
    """Certify a design over n seeded disturbance realisations inside W.

    Parameters
    ----------
    result : Result
        OL CCD or rCCD design.
    n : int
        Number of draws (default 1000).
    seed : int
        Seed of the draws (the same seed gives the same draws for every design).
    threshold : float
        Violation (share of a bound's range) above which a draw counts as violating.
    problem : Problem, optional
        Default: rebuilt from the result's registry name and overrides.
    profile : ndarray (n_steps, n_d), optional
        The planned profile the uncertainty is added to (default: the design's own).

    Returns
    -------
    RobustnessReport
    """
    problem = problem or problem_of(result)
    w, _ = draw_uncertainty(problem, n, seed)
    base = np.asarray(result.d if profile is None else profile, float)
    x, _ = rollout_many(problem, result, loads(problem, base[None, :, :] + w))
    below, above = state_excess(problem, x)
    rng = state_ranges(problem)
    worst_low = below.max(axis=1) / rng    # (n, n_x)
    worst_high = above.max(axis=1) / rng
    per_draw = np.maximum(worst_low.max(axis=1), worst_high.max(axis=1))
    failures = {}
    for j, s in enumerate(problem.states):
        for side, arr in (("lower", worst_low[:, j]), ("upper", worst_high[:, j])):
            count = int(np.sum(arr > threshold))
            if count:
                failures[f"{s.name} {side}"] = count
    most = max(failures, key=failures.get) if failures else ""
    return RobustnessReport(n=n, seed=seed, threshold=threshold,
                            share_violating=float(np.mean(per_draw > threshold)),
                            worst=float(np.max(per_draw)), worst_per_draw=per_draw,
                            failures=failures, most_failing=most)


