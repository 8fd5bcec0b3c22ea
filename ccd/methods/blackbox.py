"""The block loop of a method that calls an outer search: the process pool, the bookkeeping.

:class:`BlockEvaluator` is the ``evaluate_block`` a search receives. It runs a block of
decision vectors on a process pool (or in this process), keeps every evaluation, the best
feasible design so far, the trace of improvements and the closest infeasible design, and turns
Ctrl-C into a clean stop. An exception raised inside an evaluation never ends the run: it is an
infeasible evaluation with its reason, counted (``errors``) and reported once by the method.

Fixed decision variables (lb == ub, e.g. a fixed initial state) leave the search: the search
sees the free coordinates only and :meth:`BlockEvaluator.full` puts the fixed ones back.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BlockEvaluator", "Pool", "ERROR_VIOLATION", "safe_evaluate", "default_workers"]

ERROR_VIOLATION = 2.0  # graded violation of an evaluation that raised (worse than any step)

_WORKER = None  # this worker process's evaluator, built once by the pool's initializer


def _init_worker(make_evaluator, args) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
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


class Pool:
    """A process pool whose workers each build one evaluator (``make_evaluator(*args)``).

    ``workers == 1`` evaluates in this process. The pool forks where the platform can (the
    evaluator's compiled functions are then built once per worker from the same inputs).
    """

    def __init__(self, workers: int, make_evaluator, args: tuple, local) -> None:
        self.workers, self.local = workers, local
        self._pool = None
        if workers > 1:
            method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
            self._pool = mp.get_context(method).Pool(
                workers, initializer=_init_worker, initargs=(make_evaluator, args))

    def map(self, points: Sequence[np.ndarray]) -> list:
        """Evaluate points (in order); KeyboardInterrupt propagates."""
        if self._pool is None:
            return [safe_evaluate(self.local, z) for z in points]
        return self._pool.map(_evaluate_in_worker, points)

    def close(self) -> None:
        """End the workers."""
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()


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
    bar : tqdm or None
        Progress bar updated after each block.
    """

    pool: Pool
    z_fixed: np.ndarray
    free: np.ndarray
    binary: bool = False
    bar: object = None
    budget: int = 2**62
    history: list = field(default_factory=list)
    best: tuple | None = None                  # (z, f)
    best_infeasible: tuple | None = None       # (z, f, h, reason)
    trace: list = field(default_factory=list)  # (evaluations, seconds, best f)
    errors: int = 0
    first_error: str = ""
    interrupted: bool = False
    _t0: float = field(default_factory=time.perf_counter)

    def full(self, free_part: np.ndarray) -> np.ndarray:
        """The full decision vector from the search's free coordinates."""
        z = self.z_fixed.copy()
        z[self.free] = free_part
        return z

    def __call__(self, points: Sequence[np.ndarray]) -> list | None:
        """Evaluate a block: one (objective, violation) per point, None for a point past the
        budget; None for the whole block once interrupted or out of budget (stop).
        """
        remaining = self.budget - len(self.history)
        if self.interrupted or remaining <= 0:
            return None
        skipped = max(len(points) - remaining, 0)
        full = [self.full(np.asarray(z, float)) for z in points[:len(points) - skipped]]
        try:
            results = self.pool.map(full)
        except KeyboardInterrupt:
            self.interrupted = True
            return None
        out = [self.record(z, *r) for z, r in zip(full, results, strict=True)] + [None] * skipped
        if self.bar is not None:
            self.bar.update(len(full))
            best = f"{self.best[1]:.4f}" if self.best else "none"
            self.bar.set_postfix(best=best, feasible=f"{self.n_feasible / len(self.history):.0%}")
        return out

    def record(self, z, f, h, k_fail, reason, raised) -> tuple[float, float]:
        """Keep one evaluation; return what the search sees."""
        self.history.append((z, f, h, k_fail, reason))
        if raised:
            self.errors += 1
            self.first_error = self.first_error or reason
        if h == 0.0 and (self.best is None or f < self.best[1]):
            self.best = (z, f)
            self.trace.append((len(self.history), time.perf_counter() - self._t0, f))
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
