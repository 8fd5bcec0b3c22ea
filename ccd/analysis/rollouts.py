"""Draws and batched rollouts of the robustness certificate (``ccd.analysis.robustness``).

The uncertainty draws inside W (:func:`draw_uncertainty`, one generator for all draws;
:func:`draw_range`, one generator per draw, for chunks), the profiles clipped to the
disturbances' physical ranges (:func:`loads`) and the deployment of a policy under many
profiles at once: one call of the mapped one-step map per mission step for all draws
(:func:`batch_map`, :func:`rollout_policy`, :func:`rollout_law`).
"""

from __future__ import annotations

import os

import numpy as np

from ccd.errors import ProblemDefinitionError
from ccd.model.calls import MappedCall
from ccd.model.plant import Discretisation, one_step_map
from ccd.model.problem import Problem
from ccd.result import Result

__all__ = ["draw_uncertainty", "draw_range", "loads", "batch_map", "raw_inputs", "rollout_law",
           "rollout_policy", "rollout_many", "deployed_policy"]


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
    kind = np.where(np.arange(n) % 2 == 0, "vertex", "uniform")
    w = np.empty((n, problem.n_steps, problem.n_d))
    for i in range(n):
        _fill(rng, kind[i] == "vertex", w[i], problem.w_lb, problem.w_ub, max_hold)
    return w, kind


def draw_range(problem: Problem, seed: int, start: int, stop: int, max_hold: int = 20
               ) -> np.ndarray:
    """Draw the chunked draws start .. stop - 1, w (stop - start, n, n_d).

    Seeded per draw (``ccd.analysis.robustness``): draw i comes from
    ``SeedSequence(seed).spawn(n)[i]`` (for any n > i), of the kind ``"vertex"`` for an even
    i and ``"uniform"`` for an odd one, as :func:`draw_uncertainty`.
    """
    w = np.empty((stop - start, problem.n_steps, problem.n_d))
    for i in range(start, stop):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i,)))
        _fill(rng, i % 2 == 0, w[i - start], problem.w_lb, problem.w_ub, max_hold)
    return w


def _fill(rng, vertex: bool, w: np.ndarray, lb: np.ndarray, ub: np.ndarray,
          max_hold: int) -> None:
    """Fill one draw w (n_steps, n_d), channel by channel, with random holds."""
    n_steps, n_d = w.shape
    for j in range(n_d):
        k = 0
        while k < n_steps:
            hold = int(rng.integers(1, max_hold + 1))
            if vertex:
                value = lb[j] if rng.random() < 0.5 else ub[j]
            else:
                value = rng.uniform(lb[j], ub[j])
            w[k:k + hold, j] = value
            k += hold


def loads(problem: Problem, D: np.ndarray) -> np.ndarray:
    """Profiles clipped to the disturbances' physical ranges (e.g. Q_h >= 0), which win over W."""
    lo = np.array([s.lb for s in problem.disturbances])
    hi = np.array([s.ub for s in problem.disturbances])
    return np.clip(D, lo, hi)


def batch_map(F, n_draws: int):
    """Map the one-step map over n_draws columns (threads for large batches).

    Inside a task on a worker (``ccd.parallel.in_worker``) the map is serial: the workers
    are the parallelism there. An SX function is compiled to C first when compiling is on
    by default (``ccd.compile``; cached on disk): the batched rollouts then cost about a
    tenth (docs/performance.md).
    """
    from ccd.compile import compiled, default_compile
    from ccd.parallel import in_worker
    if F.is_a("SXFunction") and default_compile():
        F = compiled(F)
    threads = 1 if in_worker() else os.cpu_count() or 1
    if threads > 1 and n_draws >= 64:  # small batches: threads cost more than they save
        return F.map(n_draws, "thread", threads)
    return F.map(n_draws)


def raw_inputs(policy, k: int, x: np.ndarray) -> np.ndarray:
    """Return the policy's law at step k before the clip to the input bounds.

    ``policy.raw_inputs`` where the policy has it; else its ``inputs`` with infinite bounds
    (the clip then changes nothing).
    """
    raw = getattr(policy, "raw_inputs", None)
    if raw is not None:
        return raw(k, x)
    return policy.inputs(k, x, -np.inf, np.inf)


def rollout_law(problem: Problem, policy, p, x0, D: np.ndarray, F=None,
                integrator: str | Discretisation = "rk4", Fm=None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deploy a policy under many profiles at once; the law before its clip as well.

    Parameters are those of :func:`rollout_policy`.

    Returns
    -------
    x : ndarray (n_draws, n_steps + 1, n_x)
    u : ndarray (n_draws, n_steps, n_u)
        The inputs applied (the deployed law, clipped to the input bounds).
    u_raw : ndarray (n_draws, n_steps, n_u)
        The law before the clip (:func:`raw_inputs`).
    """
    return _rollout(problem, policy, p, x0, D, F, integrator, Fm, raw=True)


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
    return _rollout(problem, policy, p, x0, D, F, integrator, Fm, raw=False)[:2]


def _rollout(problem, policy, p, x0, D, F, integrator, Fm, raw: bool):
    n_draws = D.shape[0]
    if Fm is None:
        integ = Discretisation(integrator) if isinstance(integrator, str) else integrator
        Fm = batch_map(F or one_step_map(problem, integ), n_draws)
    call = MappedCall(Fm)
    P = np.broadcast_to(np.asarray(p, float).reshape(1, -1), (n_draws, problem.n_p))
    x = np.empty((n_draws, problem.n_steps + 1, problem.n_x))
    u = np.empty((n_draws, problem.n_steps, problem.n_u))
    u_raw = np.empty_like(u) if raw else None
    x[:, 0] = x0
    u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
    for k in range(problem.n_steps):
        u[:, k] = policy.inputs(k, x[:, k], u_lb, u_ub)
        if raw:
            u_raw[:, k] = raw_inputs(policy, k, x[:, k])
        x[:, k + 1] = call(x[:, k], u[:, k], D[:, k], P if k == 0 else None)[0]
    return x, u, u_raw


def rollout_many(problem: Problem, result: Result, D: np.ndarray, F=None,
                 integrator: str | Discretisation = "rk4", Fm=None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Deploy a design's policy under many profiles at once (:func:`rollout_policy`)."""
    return rollout_policy(problem, deployed_policy(result), result.p, result.x0, D, F,
                          integrator, Fm)


def deployed_policy(result: Result):
    """Return the policy a result deploys.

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
