"""Robustness certificate: a design deployed under many disturbance realisations inside W.

Each realisation is d_k + w_k with w_k in the box W, piecewise constant with random hold
times (1 to ``max_hold`` samples): half of the draws switch between vertices of W (each
disturbance channel independently), half hold uniform values. The same seed gives the same
draws for every design, so designs are compared on identical loads. The rollouts are batched:
one call of the mapped one-step map per mission step for all draws at once (RK4; see
``ccd.model.plant``), and the rCCD schedule's feedback is applied to all draws with numpy.

Every constraint row is checked on every draw (:class:`ConstraintRows`): the states after x_0,
the input bounds (on the law before its clip: a draw violates an input bound when the clip
engages by more than the threshold, i.e. the feedback saturates), the rate limits (on the
applied inputs, u_{-1} = u0), the path rows and the algebraic states (the sampled plant's path
function) and the terminal rows (psi at the mission's end). Each row is named as its group is
(``ccd.control.rows.row_groups``) followed by its side, e.g. ``"T_h upper"``, ``"rate m_r
lower"``, ``"path loop_flow lower"``, ``"terminal e upper"``, and scaled as the robust MPC
scales it: states, inputs, algebraic states and terminal rows by their ranges
(``ccd.control.scaling.signal_ranges``), rates by 2 du_max, path rows by the sum of the input
ranges.

Chunks (``chunk=``, ``executor=``: ``ccd.parallel``, docs/scaling.md). The draws can be split
into chunks run in parallel on local processes or Dask workers. Draw i then comes from its own
generator, ``numpy.random.SeedSequence(seed).spawn(n)[i]``, so the draws, and the report,
depend on the seed and n alone: not on the chunk size, the number of workers or which worker
ran which chunk. This is another sample of the same distribution than the single call's (one
generator for all draws, ``draw_uncertainty``), which stays the default: without ``chunk`` and
``executor`` the report is what it always was for a seed.

Beside robust feasibility the report gives robust performance: the objective
J = J_design(p, x_0) + sum_k L tau + Phi on each draw's run (``ccd.model.cost``), its mean and
worst, and the share of the draws whose J exceeds the nominal run's by more than 1 %.

The draws and the batched rollouts are in ``ccd.analysis.rollouts``, the constraint rows and
the objective of a run in ``ccd.analysis.constraints``, the report in
``ccd.analysis.certificate``; their names are importable from here too.
"""

from __future__ import annotations

import numpy as np

from ccd.analysis.certificate import ObjectiveSpread, RobustnessReport, _report
from ccd.analysis.constraints import (  # noqa: F401
    ROW_KINDS,
    SIDES,
    ConstraintRows,
    RowBlock,
    run_objectives,
    state_excess,
    state_ranges,
)
from ccd.analysis.rollouts import (
    batch_map,
    deployed_policy,
    draw_range,
    draw_uncertainty,
    loads,
    raw_inputs,
    rollout_law,
    rollout_many,
    rollout_policy,
)
from ccd.analysis.simulate import problem_of
from ccd.model.plant import Discretisation, one_step_map
from ccd.model.problem import Problem
from ccd.result import Result

__all__ = ["robustness", "RobustnessReport", "ObjectiveSpread", "ConstraintRows", "RowBlock",
           "ROW_KINDS", "draw_uncertainty", "rollout_many", "rollout_policy", "rollout_law",
           "raw_inputs", "deployed_policy", "batch_map", "state_excess", "state_ranges",
           "loads", "run_objectives", "draw_range", "default_chunk", "MAX_CHUNKED_DRAWS"]


MAX_DRAWS = 100_000  # draws of one call: the rollouts hold n x (n_steps + 1) x n_x floats
# (400 MB for the dual tank's 100 steps at this many); more draws are more calls
MAX_CHUNKED_DRAWS = 1_000_000  # draws in chunks: each chunk's rollouts are held, then dropped
CHUNK = 2000        # draws per chunk at most, by default
MIN_CHUNK = 100     # draws per chunk at least, by default (n / 16 in between)


def robustness(result: Result, n: int = 1000, seed: int = 0, threshold: float = 1e-3,
               problem: Problem | None = None, profile: np.ndarray | None = None,
               executor=None, chunk: int | None = None) -> RobustnessReport:
    """Certify a design over n seeded disturbance realisations inside W.

    Every constraint row is checked on every draw and the objective's distribution over the
    draws is reported (see the module docstring).

    Parameters
    ----------
    result : Result
        OL CCD or rCCD design.
    n : int
        Number of draws (default 1000).
    seed : int
        Seed of the draws (the same seed gives the same draws for every design).
    threshold : float
        Violation (share of a row's scale) above which a draw counts as violating.
    problem : Problem, optional
        Default: rebuilt from the result's registry name and overrides.
    profile : ndarray (n_steps, n_d), optional
        The planned profile the uncertainty is added to (default: the design's own).
    executor : None, str, Executor, concurrent.futures.Executor or distributed.Client
        Run the draws in chunks there (``ccd.parallel``): ``"local"`` (local processes),
        ``"dask"`` (a LocalCluster), ``"tcp://HOST:PORT"`` (a running scheduler), or an
        executor (left open). The chunked draws are seeded per draw (module docstring).
    chunk : int, optional
        Draws per chunk (default: n / 16, between 100 and 2000). Given without an
        executor, the chunks run one after the other in this process (the same report as
        on any executor).

    Returns
    -------
    RobustnessReport
    """
    from ccd.options import check_number
    from ccd.rebuild import check_disturbance
    chunked = executor is not None or chunk is not None
    n = check_number("n", n, int, lo=1, hi=MAX_CHUNKED_DRAWS if chunked else MAX_DRAWS)
    seed = check_number("seed", seed, int, lo=0, hi=2**63 - 1)
    threshold = check_number("threshold", threshold, float, lo=0.0, hi=1.0)
    if chunk is not None:
        chunk = check_number("chunk", chunk, int, lo=1, hi=MAX_DRAWS)
    if executor is not None:
        from ccd.parallel import check_executor
        check_executor(executor, "executor")
    problem = problem_of(result, problem)
    base = np.asarray(result.d, float) if profile is None else check_disturbance(
        problem, profile, "profile")
    if chunked:
        return _chunked(result, problem, base, n, seed, threshold, executor, chunk)
    w, _ = draw_uncertainty(problem, n, seed)
    D = loads(problem, base[None, :, :] + w)
    varies = problem.has_trajectory_cost
    if varies:  # the nominal run rides along in the same batch, last
        D = np.concatenate([D, loads(problem, base)[None]])
    policy = deployed_policy(result)
    x, u, u_raw = rollout_law(problem, policy, result.p, result.x0, D)
    rows = ConstraintRows(problem)
    per_key = rows.per_key(rows.values(x[:n], u[:n], u_raw[:n], D[:n], result.p, result.u0))
    J = run_objectives(problem, x, u, D, result.p, result.x0)
    spread = ObjectiveSpread(nominal=float(J[-1]) if varies else float(J[0]),
                             values=J[:n], varies=varies)
    scaled = {key: per_key[key].max(axis=1) / scale for key, _, scale in rows.keys()}
    return _report(rows, scaled, spread, n, seed, threshold)

# ---------------------------------------------------------------------- chunks
class _Chunks:
    """What a worker keeps to run chunks of draws of one design (``ccd.parallel.Context``)."""

    def __init__(self, problem: Problem, policy, p, x0, u0, base: np.ndarray) -> None:
        self.problem, self.policy, self.base = problem, policy, base
        self.p, self.x0, self.u0 = p, x0, u0
        self.F = one_step_map(problem, Discretisation("rk4"))
        self.rows = ConstraintRows(problem)
        self._maps: dict = {}

    def rollout(self, D: np.ndarray):
        """Deploy the design under the profiles D (n, n_steps, n_d); x, u, the raw law."""
        from ccd.parallel import in_worker
        key = (D.shape[0], in_worker())
        if key not in self._maps:  # one map per chunk size (the last chunk may be shorter)
            if len(self._maps) >= 2:
                self._maps.clear()
            self._maps[key] = batch_map(self.F, D.shape[0])
        return rollout_law(self.problem, self.policy, self.p, self.x0, D, F=self.F,
                           Fm=self._maps[key])


def _chunk(runner: _Chunks, task: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """One chunk (seed, start, stop): each row's scaled worst per draw, and J per draw."""
    seed, start, stop = task
    pr = runner.problem
    D = loads(pr, runner.base[None] + draw_range(pr, seed, start, stop))
    x, u, u_raw = runner.rollout(D)
    rows = runner.rows
    per_key = rows.per_key(rows.values(x, u, u_raw, D, runner.p, runner.u0))
    scaled = np.stack([per_key[key].max(axis=1) / scale for key, _, scale in rows.keys()]) \
        if rows.keys() else np.zeros((0, stop - start))
    return scaled, run_objectives(pr, x, u, D, runner.p, runner.x0)


def default_chunk(n: int) -> int:
    """Draws per chunk for n draws: n / 16, between ``MIN_CHUNK`` and ``CHUNK``."""
    return int(min(CHUNK, max(MIN_CHUNK, -(-n // 16))))


def _chunked(result: Result, problem: Problem, base: np.ndarray, n: int, seed: int,
             threshold: float, executor, chunk: int | None) -> RobustnessReport:
    """:func:`robustness` over chunks of draws seeded per draw (module docstring)."""
    from ccd.parallel import Context, opened
    policy = deployed_policy(result)
    size = chunk or default_chunk(n)
    tasks = [(seed, a, min(a + size, n)) for a in range(0, n, size)]
    args = (problem, policy, np.asarray(result.p, float), np.asarray(result.x0, float),
            np.asarray(result.u0, float), base)
    if executor is None:
        runner = _Chunks(*args)
        parts = [_chunk(runner, t) for t in tasks]
    else:
        with opened(executor) as ex:
            parts = ex.map(_chunk, tasks, context=Context.of(_Chunks, args))
    rows = ConstraintRows(problem)
    stacked = np.concatenate([s for s, _ in parts], axis=1)
    J = np.concatenate([j for _, j in parts])
    varies = problem.has_trajectory_cost
    nominal = float(J[0])
    if varies:  # the nominal run alone, in this process
        D0 = loads(problem, base)[None]
        x, u, _ = rollout_law(problem, policy, result.p, result.x0, D0)
        nominal = float(run_objectives(problem, x, u, D0, result.p, result.x0)[0])
    spread = ObjectiveSpread(nominal=nominal, values=J, varies=varies)
    scaled = {key: stacked[i] for i, (key, _, _) in enumerate(rows.keys())}
    return _report(rows, scaled, spread, n, seed, threshold)
