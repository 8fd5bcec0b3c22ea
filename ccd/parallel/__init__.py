"""One executor interface for ccd's embarrassingly parallel work: local processes or Dask.

rCCD's block evaluations, the robustness certificate's chunks of draws and the runs of a sweep
all go through an :class:`Executor`:

- :class:`LocalPool` (the default): processes on this machine, forked where the platform can.
  Its ``map`` keeps ``workers`` processes for the executor's life, each building its
  evaluator once (today's pool of rCCD, unchanged); its ``submit`` starts one process per task
  (a sweep's runs: a task whose process dies is retried, as Dask does, then reported).
- :class:`FuturesExecutor`: any ``concurrent.futures.Executor`` given by the caller.
- :class:`DaskExecutor`: a ``dask.distributed.Client``; ``executor="dask"`` starts a
  ``LocalCluster`` (one single-threaded worker process per core, on 127.0.0.1) and a scheduler
  address ``"tcp://HOST:PORT"`` connects to a running scheduler (``dask scheduler`` and
  ``dask worker``, docs/scaling.md). Dask is imported only then (``pip install ccd[dask]``).

What a task needs that is expensive to build (an rCCD evaluator: CasADi functions, the QP
solver; a certificate's problem and maps) is a :class:`Context`: a key and a recipe. Each
worker process (each thread of it) builds the context's object once, on its first task, and
reuses it for every later task with the same key (:func:`resolve`; at most
``CACHE_SIZE`` objects are kept per thread). The recipe holds no user function: a problem
travels as a :class:`ProblemRecipe`, its spec and overrides (``Problem.source``,
``Problem.build_options``), rebuilt on the worker with ``ccd.problems.get`` and checked
against the client's (:func:`ccd.checkpoint.problem_digest`); a problem that cannot be
rebuilt so (changed by hand after it was built, defined in ``__main__``) travels whole.

Every worker process runs one BLAS thread (threadpoolctl, as the parent does while it
evaluates) and, inside a task, CasADi maps run serially (:func:`in_worker`): evaluations are
then bitwise the same in any process, and the workers do not oversubscribe the cores.

The package's modules: :mod:`~ccd.parallel.interface` (:class:`Executor`,
:func:`check_executor`), :mod:`~ccd.parallel.local` (:class:`LocalPool`),
:mod:`~ccd.parallel.clients` (:class:`FuturesExecutor`, :class:`DaskExecutor`, the
LocalCluster), :mod:`~ccd.parallel.context` (:class:`Context`, :class:`ProblemRecipe`) and
:mod:`~ccd.parallel.worker` (:func:`resolve`, :func:`in_worker`, :func:`worker_info`); every
name is importable from ``ccd.parallel``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from ccd.parallel.clients import DaskExecutor, FuturesExecutor, connect, start_cluster
from ccd.parallel.context import Context, ProblemRecipe, recipe_of
from ccd.parallel.interface import (
    DASK_EXTRA,
    Executor,
    _Borrowed,
    check_executor,
    default_workers,
    require_dask,
)
from ccd.parallel.interface import (
    MAX_WORKERS as MAX_WORKERS,  # re-exported: the typo guard on workers
)
from ccd.parallel.local import TASK_ATTEMPTS, LocalPool
from ccd.parallel.local import LocalFuture as LocalFuture  # re-exported: what submit returns
from ccd.parallel.worker import CACHE_SIZE, in_worker, resolve, worker_info

__all__ = ["Executor", "LocalPool", "FuturesExecutor", "DaskExecutor", "Context",
           "ProblemRecipe", "recipe_of", "opened", "open_executor", "check_executor",
           "require_dask", "resolve", "in_worker", "worker_info", "default_workers",
           "DASK_EXTRA", "CACHE_SIZE", "TASK_ATTEMPTS"]

CONNECT_TIMEOUT_S = 10.0  # s; looked up here by each open_executor(ADDRESS)


def open_executor(executor=None, *, workers: int | None = None) -> Executor:
    """Return an :class:`Executor` for a choice (:func:`check_executor`); close it after.

    An executor object given by the caller is wrapped, never closed by ccd; a LocalCluster
    (``"dask"``) or a connection (an address) opened here is closed by ``close()``.
    """
    kind = check_executor(executor, workers=workers)
    if kind == "local":
        return LocalPool(default_workers(workers))
    if kind == "ccd":
        return _Borrowed(executor)
    if kind == "futures":
        return FuturesExecutor(executor)
    if kind == "client":
        return DaskExecutor(executor, owned=False)
    if kind == "dask":
        return start_cluster(default_workers(workers))
    return connect(executor, CONNECT_TIMEOUT_S)


@contextlib.contextmanager
def opened(executor=None, *, workers: int | None = None) -> Iterator[Executor]:
    """:func:`open_executor` as a context manager (closes what it opened)."""
    ex = open_executor(executor, workers=workers)
    try:
        yield ex
    finally:
        ex.close()
