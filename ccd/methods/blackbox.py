"""The block loop of a method that calls an outer search: the process pool, the bookkeeping.

:class:`BlockEvaluator` is the ``evaluate_block`` a search receives. It runs a block of
decision vectors on a process pool (or in this process), keeps every evaluation, the best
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

import multiprocessing as mp
import os
import signal
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ccd import signals

__all__ = ["BlockEvaluator", "Pool", "ERROR_VIOLATION", "safe_evaluate", "default_workers"]

ERROR_VIOLATION = 2.0  # graded violation of an evaluation that raised (worse than any step)

_WORKER = None  # this worker process's evaluator, built once by the pool's initializer


def _init_worker(make_evaluator, args) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    # SIGTERM ends a worker quietly (the parent's pool.terminate() sends it; so may a batch
    # scheduler, to the whole process group): not the parent's handler, inherited by fork.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # One BLAS thread per worker: OpenBLAS threads on tiny matrices in several processes
    # oversubscribe the cores (measured: 2 workers ran 5x slower per evaluation).
    import scipy.linalg  # noqa: F401  (load every BLAS first: slycot bundles its own)
    import slycot  # noqa: F401
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)
    _WORKER = make_evaluator(*args)


def safe_evaluate(evaluator, z: np.ndarray) -> tuple[float, float, int, str, bool]:
    """(design objective, violation, k_fail, reason, raised) of one evaluation; never raises."""
    try:
        ev = evaluator.evaluate(z)
    except Exception as exc:  # an evaluation's failure is an infeasible point, not a crash
        return np.inf, ERROR_VIOLATION, 0, f"evaluation raised {type(exc).__name__}: {exc}", True
    f = ev.design_objective if np.isfinite(ev.design_objective) else np.inf
    return f, ev.violation, ev.k_fail, ev.reason, False


def _evaluate_in_worker(z: np.ndarray):
    return safe_evaluate(_WORKER, z)


_POLL_S = 0.5         # s between two looks at the workers while a block runs
_JOIN_S = 5.0         # s to wait for a killed worker or the pool's thread to end
_LOST_GRACE_S = 10.0  # s a block may still take after one of its workers ended


def _ended(exitcode: int) -> str:
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit status {exitcode}"


class Pool:
    """A process pool whose workers each build one evaluator (``make_evaluator(*args)``).

    ``workers == 1`` evaluates in this process. The pool forks where the platform can (the
    evaluator's compiled functions are then built once per worker from the same inputs).
    """

    def __init__(self, workers: int, make_evaluator, args: tuple, local) -> None:
        self.workers, self.local = workers, local
        self._pool = None
        self._longest = 0.0  # s, the longest block so far (the grace for a lost worker)
        if workers > 1:
            method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
            self._pool = mp.get_context(method).Pool(
                workers, initializer=_init_worker, initargs=(make_evaluator, args))

    def map(self, points: Sequence[np.ndarray]) -> list:
        """Evaluate points (in order); KeyboardInterrupt propagates.

        A worker that dies during the block (killed by a signal of its own, the kernel's
        out-of-memory killer) takes its point with it and the block would never complete:
        once a worker of the block has ended and the block is still not done after a grace
        period, the run stops as if interrupted (``ccd.signals.request``) with the reason.
        """
        if self._pool is None:
            return [safe_evaluate(self.local, z) for z in points]
        workers = list(getattr(self._pool, "_pool", []))  # the processes of this block
        t0 = time.perf_counter()
        pending = self._pool.map_async(_evaluate_in_worker, points, chunksize=1)
        lost_at = None
        while True:
            try:
                out = pending.get(timeout=_POLL_S)
                self._longest = max(self._longest, time.perf_counter() - t0)
                return out
            except mp.TimeoutError:
                dead = [w for w in workers if w.exitcode is not None]
                if not dead:
                    continue
                lost_at = lost_at or time.perf_counter()
                if time.perf_counter() - lost_at > max(_LOST_GRACE_S, 3 * self._longest):
                    how = _ended(dead[0].exitcode)
                    signals.request(f"worker process {dead[0].pid} ended ({how})")
                    raise KeyboardInterrupt(how) from None

    def close(self) -> None:
        """End the workers, whatever state they are in.

        ``multiprocessing.Pool.terminate`` hangs for ever when a worker died holding one of
        the pool's queue locks (an idle worker waits for its next task holding the task
        queue's lock, so a SIGTERM sent to the whole process group, as ``timeout`` does,
        leaves it held). So the workers are stopped first (no replacement is started), killed
        and reaped, the locks they may have held are released, and only then is the pool
        terminated.
        """
        if self._pool is None:
            return
        pool, self._pool = self._pool, None
        try:
            from multiprocessing.pool import TERMINATE
            pool._worker_handler._state = TERMINATE  # no replacement workers from now on
            pool._change_notifier.put(None)
            pool._worker_handler.join(_JOIN_S)
            for w in list(pool._pool):
                if w.exitcode is None:
                    w.kill()
            for w in list(pool._pool):
                w.join(_JOIN_S)
            for lock in (pool._inqueue._rlock, pool._outqueue._wlock):
                lock.acquire(False)  # taken now if free; else held by a dead worker
                lock.release()       # free either way (no live process can hold it)
        except (AttributeError, ValueError, OSError):  # another Pool implementation
            pass
        pool.terminate()
        pool.join()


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
    return workers or os.cpu_count() or 1
