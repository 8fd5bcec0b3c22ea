"""The block loop of a method that calls an outer search: the pool, the bookkeeping.

:class:`BlockEvaluator` is the ``evaluate_block`` a search receives. It runs a block of
decision vectors on a :class:`Pool` (local processes, this process, or an executor of
``ccd.parallel``: Dask, a ``concurrent.futures.Executor``), keeps every evaluation, the best
feasible design so far, the trace of improvements and the closest infeasible design, and turns
Ctrl-C into a clean stop. An exception raised inside an evaluation never ends the run: it is an
infeasible evaluation with its reason, counted (``errors``) and reported once by the method.

Fixed decision variables (lb == ub, e.g. a fixed initial state) leave the search: the search
sees the free coordinates only and :meth:`BlockEvaluator.full` puts the fixed ones back.

Stopping. SIGINT and SIGTERM (``ccd.signals``) stop the run at the block being evaluated: the
wait for the block is interrupted, the block is dropped (an evaluation that a signal may have
cut short is never recorded) and the search is told to stop. The budget is exact: a block
that would exceed it is evaluated up to it, so ``max_evals=30`` makes at most 30 evaluations
(rCCD's binary mode counts the start's own check among them; the design run that records the
best design's schedule re-runs an evaluation already counted; each back-off round of the
calibration has its own budget, ``calibrate_evals``).

Checkpoint and resume (``ccd.checkpoint``): with a journal segment, every evaluation is
recorded in it, and the points the segment already holds (a resumed run) are answered from it,
in order, without being evaluated.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ccd import signals
from ccd.errors import CCDError
from ccd.parallel import Context, Executor, LocalPool

__all__ = ["BlockEvaluator", "Pool", "ERROR_VIOLATION", "safe_evaluate", "default_workers"]

ERROR_VIOLATION = 2.0  # graded violation of an evaluation that raised (worse than any step)


def safe_evaluate(evaluator, z: np.ndarray) -> tuple[float, float, int, str, bool]:
    """(design objective, violation, k_fail, reason, raised) of one evaluation; never raises."""
    try:
        ev = evaluator.evaluate(z)
    except Exception as exc:  # an evaluation's failure is an infeasible point, not a crash
        return np.inf, ERROR_VIOLATION, 0, f"evaluation raised {type(exc).__name__}: {exc}", True
    f = ev.design_objective if np.isfinite(ev.design_objective) else np.inf
    return f, ev.violation, ev.k_fail, ev.reason, False


def _lost(exc: BaseException, z: np.ndarray):
    """Stand for a task that failed outside its evaluation (which never raises).

    Its worker died every time it ran the point (Dask's ``KilledWorker``): an infeasible point
    with the reason. A worker that could not build its evaluator (a ccd error): raised. The
    executor itself went away (the scheduler lost, the client closed): the run stops as if
    interrupted, with its best design so far.
    """
    if isinstance(exc, CCDError):
        raise exc
    name = type(exc).__name__
    if name == "KilledWorker":
        return np.inf, ERROR_VIOLATION, 0, f"evaluation raised {name}: {exc}", True
    signals.request(f"the executor failed: {name}: {str(exc).splitlines()[0] if str(exc) else ''}")
    raise KeyboardInterrupt(name) from exc


class Pool:
    """The evaluations of a search, on an executor (``ccd.parallel``).

    Without ``executor``: ``workers`` local processes (``workers == 1``: this process, with
    ``local``), each building one evaluator ``make_evaluator(*args)`` when the pool starts
    (forked where the platform can: the evaluator's compiled functions are then built once
    per worker from the same inputs). With an ``executor`` (Dask, a
    ``concurrent.futures.Executor``): each worker builds the evaluator on its first point and
    keeps it for the next ones (``ccd.parallel.Context``); the executor is its owner's to
    close.
    """

    def __init__(self, workers: int, make_evaluator, args: tuple, local,
                 executor: Executor | None = None) -> None:
        self.workers, self.local = workers, local
        self._executor, self._own = executor, None
        self._context = Context.of(make_evaluator, args)
        if executor is not None:
            self.workers = executor.workers
            self._context.portable  # noqa: B018  (the problem's recipe, built once, now)
        elif workers > 1:
            self._executor = self._own = LocalPool(workers)
            self._own._ensure_pool(self._context)  # the workers build while the search starts

    def map(self, points: Sequence[np.ndarray]) -> list:
        """Evaluate points (in order); KeyboardInterrupt propagates.

        On the local pool, a worker that dies during the block (killed by a signal of its
        own, the kernel's out-of-memory killer) takes its point with it: once the block is
        still not done a grace period after, the run stops as if interrupted
        (``ccd.signals.request``) with the reason. On Dask, the scheduler runs the point
        again on another worker; a point that killed its workers every time is infeasible.
        """
        if self._executor is None:
            return [safe_evaluate(self.local, z) for z in points]
        return self._executor.map(safe_evaluate, list(points), context=self._context,
                                  on_error=_lost)

    def close(self) -> None:
        """End the local workers, whatever state they are in (an executor given: left open)."""
        if self._own is not None:
            own, self._own, self._executor = self._own, None, None
            own.close()


@dataclass
class BlockEvaluator:
    """The ``evaluate_block`` of a search, with the method's bookkeeping (module docstring).

    Parameters
    ----------
    pool : Pool
    z_fixed : ndarray
        The full decision vector's fixed values (used where ``free`` is False).
    free : ndarray of bool
        Which coordinates the search moves.
    binary : bool
        Report the violation as 0/1 (the paper's constraint, under NOMAD's extreme barrier).
    budget : int
        Evaluations allowed: a block that would exceed it is evaluated up to it (its other
        points come back as None, not evaluated) and the next block stops the search.
    bar : progress bar or None
        Updated after each block (``ccd.progress.bar``).
    journal : ccd.checkpoint.Segment, optional
        Records every evaluation and answers the points it already holds (resume).
    """

    pool: Pool
    z_fixed: np.ndarray
    free: np.ndarray
    binary: bool = False
    bar: object = None
    budget: int = 2**62
    journal: object = None                     # a ccd.checkpoint.Segment, or None
    history: list = field(default_factory=list)
    best: tuple | None = None                  # (z, f)
    best_infeasible: tuple | None = None       # (z, f, h, reason)
    trace: list = field(default_factory=list)  # (evaluations, seconds, best f)
    errors: int = 0
    first_error: str = ""
    interrupted: bool = False
    replayed: int = 0                          # evaluations answered from a checkpoint
    _t0: float = field(default_factory=time.perf_counter)

    def full(self, free_part: np.ndarray) -> np.ndarray:
        """Return the full decision vector from the search's free coordinates."""
        z = self.z_fixed.copy()
        z[self.free] = free_part
        return z

    def __call__(self, points: Sequence[np.ndarray]) -> list | None:
        """Evaluate a block of points (the ``evaluate_block`` of a search).

        Returns one (objective, violation) per point, None for a point past the budget; None
        for the whole block once interrupted or out of budget (the search stops).
        """
        signals.reinstall()  # NOMAD replaces the SIGINT handler while it runs
        remaining = self.budget - len(self.history)
        if self.interrupted or remaining <= 0:
            return None
        if signals.requested():
            self.interrupted = True
            return None
        skipped = max(len(points) - remaining, 0)
        full = [self.full(np.asarray(z, float)) for z in points[:len(points) - skipped]]
        answers = []
        while self.journal is not None and len(answers) < len(full):
            found = self.journal.lookup(full[len(answers)])
            if found is None:
                break
            answers.append(found)
        todo = full[len(answers):]
        try:
            with signals.interruptible():
                results = self.pool.map(todo) if todo else []
        except KeyboardInterrupt:
            results = None
        if results is None or signals.requested():
            # a signal during the block: drop what it may have cut short; keep the replayed
            for z, a in zip(full, answers, strict=False):
                self.record(z, *a[:5], t=a[5])
            self.interrupted = True
            return None
        out = [self.record(z, *a[:5], t=a[5]) for z, a in zip(full, answers, strict=False)]
        if answers:  # the clock goes on from the checkpoint's last time
            self._t0 = time.perf_counter() - answers[-1][5]
        out += [self.record(z, *r) for z, r in zip(todo, results, strict=True)]
        out += [None] * skipped
        if self.bar is not None:
            self.bar.update(len(full))
            best = f"{self.best[1]:.4f}" if self.best else "none"
            self.bar.set_postfix(best=best, feasible=f"{self.n_feasible / len(self.history):.0%}")
        return out

    def record(self, z, f, h, k_fail, reason, raised, t: float | None = None
               ) -> tuple[float, float]:
        """Keep one evaluation (``t``: its time, when replayed); return what the search sees."""
        replay = t is not None
        t = time.perf_counter() - self._t0 if t is None else t
        self.history.append((z, f, h, k_fail, reason))
        self.replayed += replay
        if self.journal is not None:
            self.journal.record(z, f, h, k_fail, reason, raised, t)
        if raised:
            self.errors += 1
            self.first_error = self.first_error or reason
        if h == 0.0 and (self.best is None or f < self.best[1]):
            self.best = (z, f)
            self.trace.append((len(self.history), t, f))
        if h > 0 and (self.best_infeasible is None or h < self.best_infeasible[2]):
            self.best_infeasible = (z, f, h, reason)
        return f, (1.0 if h > 0 else 0.0) if self.binary else h

    @property
    def n_feasible(self) -> int:
        """Feasible evaluations so far."""
        return sum(1 for r in self.history if r[2] == 0.0)


def default_workers(workers: int | None) -> int:
    """Worker processes: the option, or the machine's cores."""
    from ccd.parallel import default_workers as cores
    return cores(workers)
