"""One search of rCCD (``ccd.methods.rccd``): from its start to the result it returns.

:func:`_search` runs the outer search over the free decision variables on blocks of
evaluations (with the binary mode's phase one), and :func:`_finish` turns its outcome into a
:class:`~ccd.result.Result`: the best design run once more on the inner loop, its status, its
stats. The run in progress hands its checkpoint journal and executor over ``_JOURNALS`` and
``_EXECUTORS``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import TYPE_CHECKING

import numpy as np

from ccd import progress
from ccd.errors import ProblemDefinitionError
from ccd.methods import warn_user
from ccd.methods.blackbox import BlockEvaluator, Pool, default_workers, safe_evaluate
from ccd.methods.evaluation import Evaluator, decision_bounds
from ccd.model.problem import Problem
from ccd.result import ProblemSummary, Result, Status, core_stats, provenance
from ccd.search import SEARCHES, SearchOutcome

if TYPE_CHECKING:
    from ccd.methods.rccd import RCCDOptions

log = logging.getLogger("ccd")


def _start(problem: Problem, options: RCCDOptions) -> tuple[np.ndarray, str]:
    lb, ub = decision_bounds(problem)
    if isinstance(options.start, Result):
        r = options.start
        return np.clip(np.concatenate([r.p, r.x0, r.u0]), lb, ub), f"{r.method} design given"
    if not isinstance(options.start, str):
        z = np.asarray(options.start, float).reshape(-1)
        if z.size != lb.size or not np.all(np.isfinite(z)):
            raise ProblemDefinitionError(
                f"start has {z.size} values; expected {lb.size} finite numbers (p, x0, u0).")
        return np.clip(z, lb, ub), "given decision vector"
    if options.start == "midpoint":
        return 0.5 * (lb + ub), "midpoint of the bounds"
    from ccd.methods import make_options
    from ccd.methods.olccd import run as run_olccd
    ol = run_olccd(problem, make_options("olccd", discretisation=options.discretisation,
                                         on_failure="warn"))
    if not ol.status.ok:
        return 0.5 * (lb + ub), f"midpoint of the bounds (OL CCD failed: {ol.message})"
    z = np.concatenate([ol.p, ol.x0, ol.u0])
    return np.clip(z, lb, ub), f"OL CCD design (J = {ol.objective:.4f})"


_JOURNALS: list = []  # the checkpoint journal of the run in progress (read by _search)
_EXECUTORS: list = []  # the executor of the run in progress, None for local processes


def _search(problem: Problem, options: RCCDOptions, label: str = "rccd") -> Result:
    """One search (with the binary mode's phase one); ``label`` names its progress bar."""
    from threadpoolctl import threadpool_limits
    t0 = time.perf_counter()
    evaluator = Evaluator(problem, options)
    lb, ub = decision_bounds(problem)
    z0, start_note = _start(problem, options)
    free = lb < ub  # fixed variables (lb == ub) leave the search
    so = options.search
    search = SEARCHES.factory(SEARCHES.name_of(so))(so)
    executor = _EXECUTORS[-1] if _EXECUTORS else None
    workers = executor.workers if executor is not None else default_workers(options.workers)
    stats: dict = {"start": start_note, "workers": workers, "constraint": options.constraint,
                   "free_variables": int(free.sum())}
    # One BLAS thread in this process too, as in the workers: evaluations are then bitwise
    # identical whichever process runs them.
    limits = threadpool_limits(1)
    pool = Pool(workers, Evaluator, (problem, options), evaluator, executor=executor)
    if executor is not None:
        stats["executor"] = executor.describe()
    journal = _JOURNALS[-1] if _JOURNALS else None
    bar = progress.bar(so.max_evals, label, "eval") if options.progress else None
    try:
        binary = options.constraint == "binary"
        phase_evals, budget = 0, so.max_evals
        if binary:
            # the start's own check is an evaluation of the budget (max_evals is exact)
            phase_evals, budget = 1, budget - 1
            stats["start_check_evals"] = 1
        if binary and safe_evaluate(evaluator, z0)[1] > 0:
            # phase one: from the start, minimise the graded violation until it reaches 0
            first = BlockEvaluator(pool, z0, free, budget=max(budget // 3, 1), bar=bar,
                                   journal=journal and journal.segment(f"{label} phase one"))
            outcome = _minimize(search, first, z0, lb, ub, so.seed, stop_if_feasible=True)
            phase_evals += len(first.history)
            stats["phase_one_evals"] = len(first.history)
            if first.best is None:
                return _finish(problem, options, evaluator, outcome, first, t0, stats, 1)
            z0 = first.best[0]
        blocks = BlockEvaluator(pool, z0, free, binary=binary, bar=bar,
                                budget=max(so.max_evals - phase_evals, 1),
                                journal=journal and journal.segment(label))
        outcome = _minimize(search, blocks, z0, lb, ub, so.seed, extreme_barrier=binary)
        return _finish(problem, options, evaluator, outcome, blocks, t0, stats, phase_evals)
    finally:
        limits.restore_original_limits()
        pool.close()
        if bar is not None:
            bar.close()
        if journal is not None:
            journal.flush()


def _minimize(search, blocks: BlockEvaluator, z0, lb, ub, seed, **kind) -> SearchOutcome:
    """Run the search over the free coordinates (or evaluate z0 alone when none is free)."""
    free = blocks.free
    if not free.any():
        blocks([z0[free]])
        return SearchOutcome("no free decision variable: the start evaluated", True,
                             blocks.interrupted)
    outcome = search.minimize(blocks, z0[free], lb[free], ub[free], blocks.budget, seed, **kind)
    if blocks.interrupted and not outcome.interrupted:
        outcome = dataclasses.replace(outcome, interrupted=True)
    return outcome


def _finish(problem, options, evaluator, outcome: SearchOutcome, blocks: BlockEvaluator, t0,
            stats, phase_evals: int = 0) -> Result:
    n_evals = len(blocks.history) + phase_evals
    if blocks.best is not None:
        z = blocks.best[0]
        if outcome.interrupted:
            status, message = Status.INTERRUPTED, "interrupted: best feasible design so far"
        elif outcome.converged:
            status, message = Status.SUCCESS, f"search converged: {outcome.stop_reason}"
        else:
            status, message = Status.BUDGET, f"search stopped: {outcome.stop_reason or 'budget'}"
    else:
        z = blocks.best_infeasible[0] if blocks.best_infeasible else blocks.z_fixed
        why = blocks.best_infeasible[3] if blocks.best_infeasible else "no evaluation"
        status = Status.INTERRUPTED if outcome.interrupted else Status.INFEASIBLE
        message = f"no robustly feasible design found; closest: {why}"
    if blocks.errors:
        message += (f"; {blocks.errors} of {len(blocks.history)} evaluations raised an "
                    f"exception (first: {blocks.first_error})")
        warn_user(f"rccd: {blocks.errors} evaluations raised an exception, counted as "
                  f"infeasible; first: {blocks.first_error}")
    try:
        ev = evaluator.evaluate(z, record=True)
    except Exception as exc:  # reported, never a crash: the design is kept without a run
        ev = None
        message += f"; the design run raised {type(exc).__name__}: {exc}"
    p, x0, u0 = evaluator.split(z)
    n = problem.n_steps
    if ev is None or ev.x is None:  # infeasible best: keep what the design run reached
        x = np.full((n + 1, problem.n_x), np.nan)
        x[0] = x0
        u = np.full((n, problem.n_u), np.nan)
        policy = None
        objective = float(blocks.best_infeasible[1]) if ev is None and blocks.best_infeasible \
            else (ev.objective if ev is not None else np.nan)
    else:
        x, u, policy, objective = ev.x, ev.u, ev.schedule, ev.objective
    t_total = time.perf_counter() - t0
    stats.update(core_stats(
        evaluations=n_evals, t_total_s=t_total, stop_reason=outcome.stop_reason,
        trace=[list(t) for t in blocks.trace], options=options.effective()))
    stats.update({"feasible_share": blocks.n_feasible / max(len(blocks.history), 1),
                  "evaluation_errors": blocks.errors})
    result = Result(
        method="rccd", status=status, message=message, objective=objective, p=p, x0=x0,
        u0=u0, t=problem.t, x=x, u=u, d=np.array(evaluator.D),
        problem=ProblemSummary.from_problem(problem, dict(problem.build_options)),
        policy=policy, stats=stats, provenance=provenance(),
    )
    log.info("rccd: %s, objective %.6g, %d evaluations in %.1f s", message, objective,
             n_evals, t_total)
    return result

