"""The worker side of ``ccd.parallel``: what a process running ccd's tasks keeps.

Each worker thread's cache of built context objects (:func:`resolve`, at most
``CACHE_SIZE``), the flag that makes CasADi maps run serially inside a task
(:func:`in_worker`), the one-BLAS-thread setup of a worker process, and the wrappers every
executor runs its tasks through.
"""

from __future__ import annotations

import collections
import contextlib
import os
import socket
import sys
import threading
from collections.abc import Iterator

from ccd.parallel.context import Context, ProblemRecipe

CACHE_SIZE = 4        # built context objects kept per worker thread (least recently used out)

_LOCAL = threading.local()   # per thread: cache (OrderedDict key -> object), active flag
_SETUP = {"done": False}
_SETUP_LOCK = threading.Lock()


def in_worker() -> bool:
    """Whether this thread is running a ccd task on a worker (CasADi maps then run serially)."""
    return bool(getattr(_LOCAL, "active", 0))


@contextlib.contextmanager
def _task() -> Iterator[None]:
    _LOCAL.active = getattr(_LOCAL, "active", 0) + 1
    try:
        yield
    finally:
        _LOCAL.active -= 1


def _setup_process() -> None:
    """One BLAS thread in this worker process (once per process)."""
    with _SETUP_LOCK:
        if _SETUP["done"]:
            return
        # OpenBLAS threads on tiny matrices in several processes oversubscribe the cores
        # (measured: 2 workers ran 5x slower per evaluation); load every BLAS first (slycot
        # bundles its own) so that threadpoolctl limits them all.
        import scipy.linalg  # noqa: F401
        import slycot  # noqa: F401
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
        _SETUP["done"] = True


def worker_info() -> dict:
    """Where this code runs: ``pid``, ``host`` and, on a Dask worker, its ``address``."""
    info = {"pid": os.getpid(), "host": socket.gethostname()}
    if "distributed" in sys.modules:
        try:
            from distributed import get_worker
            info["address"] = get_worker().address
        except (ValueError, ImportError, AttributeError):
            pass
    return info


def resolve(context: Context):
    """Return this thread's object for ``context``, building it on first use (LRU cache)."""
    cache = getattr(_LOCAL, "cache", None)
    if cache is None:
        cache = _LOCAL.cache = collections.OrderedDict()
    if context.key in cache:
        cache.move_to_end(context.key)
        return cache[context.key]
    obj = _build(context)
    cache[context.key] = obj
    while len(cache) > CACHE_SIZE:
        cache.popitem(last=False)
    return obj


def _build(context: Context):
    return context.build(*[a.build() if isinstance(a, ProblemRecipe) else a
                           for a in context.args])


def _call(fn, context, item):
    """Run ``fn(object of context, item)`` (or ``fn(item)``) as a worker task."""
    _setup_process()
    with _task():
        if context is None:
            return fn(item)
        return fn(resolve(context), item)


def _call_args(fn, args):
    """Run ``fn(*args)`` as a worker task."""
    _setup_process()
    with _task():
        return fn(*args)
