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
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import hashlib
import json
import multiprocessing as mp
import os
import re
import signal
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent import futures as cf
from dataclasses import dataclass
from typing import Any

from ccd.errors import CCDError, ProblemDefinitionError

__all__ = ["Executor", "LocalPool", "FuturesExecutor", "DaskExecutor", "Context",
           "ProblemRecipe", "recipe_of", "opened", "open_executor", "check_executor",
           "require_dask", "resolve", "in_worker", "worker_info", "default_workers",
           "DASK_EXTRA", "CACHE_SIZE", "TASK_ATTEMPTS"]

DASK_EXTRA = "pip install 'ccd[dask]'"
CACHE_SIZE = 4        # built context objects kept per worker thread (least recently used out)
TASK_ATTEMPTS = 3     # a submitted task whose local process dies is run at most this often
CONNECT_TIMEOUT_S = 10.0
MAX_WORKERS = 256     # local processes: a typo guard (10**6 forks)

_POLL_S = 0.5         # s between two looks at the workers while a block runs
_JOIN_S = 5.0         # s to wait for a killed worker or the pool's thread to end
_LOST_GRACE_S = 10.0  # s a block may still take after one of its workers ended
_ADDRESS = re.compile(r"^(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def default_workers(workers: int | None) -> int:
    """Worker processes: the given number, or the machine's cores."""
    return workers or os.cpu_count() or 1


# ------------------------------------------------------------------ worker-side state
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


# ------------------------------------------------------------------ contexts, problems
@dataclass(frozen=True)
class ProblemRecipe:
    """How a worker rebuilds a problem: its spec and overrides, or the problem itself.

    Attributes
    ----------
    spec : str
        What the worker passes to ``ccd.problems.get`` (a registered name, ``FILE.py:make``,
        ``module:make``).
    overrides : dict
        The factory's overrides.
    source : str
        The client's ``Problem.source`` (restored on the rebuilt problem).
    digest : str
        :func:`ccd.checkpoint.problem_digest` of the client's problem.
    problem : Problem or None
        The problem itself, when it cannot be rebuilt from its spec (sent by pickling).
    stamp : str
        A plant file's modification time and size (a changed file is another problem).
    """

    spec: str
    overrides: dict
    source: str
    digest: str
    problem: Any = None
    stamp: str = ""

    def build(self):
        """Return the problem (rebuilt, and checked against the client's)."""
        if self.problem is not None:
            return self.problem
        from ccd import problems
        from ccd.checkpoint import problem_digest
        problem = problems.get(self.spec, **self.overrides)
        if problem.source != self.source:
            problem = problem.replace(source=self.source)
        if problem_digest(problem) != self.digest:
            raise ProblemDefinitionError(
                f"problem {self.source or self.spec!r} rebuilt on worker {socket.gethostname()} "
                f"from {self.spec!r} differs from the client's (names, bounds, W, profiles); "
                "the workers need the same plant file and ccd version.")
        return problem

    def token(self) -> str:
        """Return a text that identifies the problem (for a context's key)."""
        if self.problem is not None:
            return f"object:{id(self.problem)}:{uuid.uuid4().hex}"
        return json.dumps([self.spec, self.source, self.digest, self.stamp,
                           sorted((str(k), repr(v)) for k, v in self.overrides.items())])


def _worker_spec(source: str) -> str | None:
    """Return the spec a worker rebuilds ``source`` from, or None (send the problem whole)."""
    from ccd import problems
    if not source:
        return None
    if ":" in source:
        return source
    try:
        _, factory, _ = problems.resolve(source)
    except CCDError:
        return None
    module = getattr(factory, "__module__", "") or ""
    if module == "ccd" or module.startswith("ccd."):
        return source  # a built-in problem: registered in every process that imports ccd
    qual = getattr(factory, "__qualname__", "")
    if not qual or "<" in qual:
        return None
    if module and module != "__main__" and not module.startswith("_ccd_plant_") \
            and not module.startswith("<"):
        mod = sys.modules.get(module)
        if mod is not None and getattr(mod, "__spec__", None) is not None:
            return f"{module}:{qual}"
    if module == "__main__":
        return None  # loading the script on a worker would run it: send the problem whole
    code = getattr(factory, "__code__", None)
    path = getattr(code, "co_filename", "")
    if path and os.path.isfile(path):
        return f"{os.path.abspath(path)}:{qual}"
    return None


def _same_function(a, b) -> bool:
    if a is b:
        return True
    if a is None or b is None:
        return False
    code_a, code_b = getattr(a, "__code__", None), getattr(b, "__code__", None)
    if code_a is None or code_a is not code_b:
        return False
    cells_a, cells_b = a.__closure__ or (), b.__closure__ or ()
    if len(cells_a) != len(cells_b):
        return False
    for ca_, cb_ in zip(cells_a, cells_b, strict=True):
        va, vb = ca_.cell_contents, cb_.cell_contents
        if va is vb:
            continue
        if not isinstance(va, int | float | str | bool | tuple) or va != vb:
            return False
    return True


def recipe_of(problem) -> ProblemRecipe:
    """Return how workers rebuild ``problem`` (module docstring).

    The problem is rebuilt here from its spec and compared (the digest of its arrays and its
    functions); when the rebuilt one differs, or there is no spec, the recipe carries the
    problem itself.
    """
    from ccd import problems
    from ccd.checkpoint import problem_digest
    source = getattr(problem, "source", "") or ""
    overrides = dict(getattr(problem, "build_options", {}) or {})
    digest = problem_digest(problem)
    spec = _worker_spec(source)
    if spec is not None:
        try:
            again = problems.get(spec, **overrides)
        except CCDError:
            again = None
        if again is not None and problem_digest(again) == digest and all(
                _same_function(getattr(problem, f.name), getattr(again, f.name))
                for f in dataclasses.fields(problem) if callable(getattr(problem, f.name))):
            return ProblemRecipe(spec, overrides, source, digest, stamp=_stamp(spec))
    return ProblemRecipe(spec or source, overrides, source, digest, problem)


def _stamp(spec: str) -> str:
    target = spec.rpartition(":")[0]
    if target and (target.endswith(".py") or os.sep in target):
        with contextlib.suppress(OSError):
            st = os.stat(target)
            return f"{st.st_mtime_ns}:{st.st_size}"
    return ""


@dataclass(frozen=True)
class Context:
    """What a task's function receives: ``build(*args)``, built once per worker thread.

    Arguments that are problems travel as :class:`ProblemRecipe` (:meth:`portable`).
    """

    key: str
    build: Callable
    args: tuple

    @classmethod
    def of(cls, build: Callable, args: tuple) -> Context:
        """Return a context keyed by the build function and the arguments' contents."""
        return cls(_key(build, args), build, tuple(args))

    @functools.cached_property
    def portable(self) -> Context:
        """Return the context for other processes: problems as recipes, options ``for_workers``.

        Computed once per context (the problem is rebuilt here once, to compare).
        """
        from ccd.model.problem import Problem
        args = []
        for a in self.args:
            if isinstance(a, Problem):
                a = recipe_of(a)
            elif hasattr(a, "for_workers"):
                a = a.for_workers()
            args.append(a)
        return Context(_key(self.build, tuple(args)), self.build, tuple(args))


def _key(build, args) -> str:
    from ccd.options import Options, as_dict
    parts = [f"{getattr(build, '__module__', '')}.{getattr(build, '__qualname__', build)}"]
    for a in args:
        if isinstance(a, ProblemRecipe):
            parts.append(a.token())
        elif isinstance(a, Options):
            parts.append(type(a).__qualname__ + json.dumps(as_dict(a), sort_keys=True,
                                                           default=repr))
        elif isinstance(a, int | float | str | bool) or a is None:
            parts.append(repr(a))
        else:  # arrays, policies, problems given whole: this context only
            parts.append(f"{type(a).__name__}:{uuid.uuid4().hex}")
    return hashlib.sha256("\x00".join(parts).encode()).hexdigest()[:32]


# ------------------------------------------------------------------ checking the choice
def require_dask(what: str = "this executor"):
    """Import and return ``distributed``, or raise a one-line CCDError naming the extra."""
    try:
        import distributed
    except ImportError:
        raise CCDError(f"{what} needs dask.distributed, which is not installed; install the "
                       f"extra: {DASK_EXTRA}") from None
    return distributed


def _is_client(value) -> bool:
    return any(c.__module__.startswith("distributed") and c.__name__ == "Client"
               for c in type(value).__mro__)


def check_executor(executor, name: str = "executor", workers: int | None = None) -> str:
    """Check an executor choice before any work; return its kind.

    Parameters
    ----------
    executor : None, str, Executor, concurrent.futures.Executor or distributed.Client
        None or ``"local"`` (local processes), ``"dask"`` (a LocalCluster), a scheduler
        address ``"tcp://HOST:PORT"``, or an executor object.
    name : str
        How the value is named in messages (``"option executor"``, ``"--scheduler"``).
    workers : int, optional
        The number of processes asked for beside it (not with an address or an object).

    Returns
    -------
    str
        ``"local"``, ``"dask"``, ``"address"``, ``"client"``, ``"futures"`` or ``"ccd"``.

    Raises
    ------
    ProblemDefinitionError
        For any other value, a malformed address, or ``workers`` where they do not apply.
    CCDError
        When Dask is needed and not installed (the message names the extra).
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or not 1 <= workers <= MAX_WORKERS):
        raise ProblemDefinitionError(f"workers = {workers!r}; expected an int in 1 .. "
                                     f"{MAX_WORKERS}.")
    if executor is None or executor == "local":
        kind = "local"
    elif executor == "dask":
        kind = "dask"
    elif isinstance(executor, str):
        m = _ADDRESS.match(executor)
        if m is None or not 0 < int(m.group(3)) <= 65535:
            raise ProblemDefinitionError(
                f"{name} = {executor!r}; expected 'local', 'dask' or a scheduler address "
                "'tcp://HOST:PORT' (e.g. 'tcp://127.0.0.1:8786').")
        kind = "address"
    elif isinstance(executor, Executor):
        kind = "ccd"
    elif isinstance(executor, cf.Executor):
        kind = "futures"
    elif _is_client(executor):
        kind = "client"
    else:
        raise ProblemDefinitionError(
            f"{name} = {executor!r}; expected None, 'local', 'dask', a scheduler address "
            "'tcp://HOST:PORT', a concurrent.futures.Executor or a dask.distributed.Client.")
    if workers is not None and kind in ("address", "client", "futures", "ccd"):
        raise ProblemDefinitionError(
            f"workers = {workers} with {name} = {_show(executor)}: the executor's own workers "
            "run the tasks; give one of them.")
    if kind in ("dask", "address"):
        require_dask(f"{name} = {executor!r}")
    return kind


def _show(value) -> str:
    return repr(value) if isinstance(value, str) else f"a {type(value).__name__}"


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
    distributed = require_dask()
    if kind == "dask":
        import logging
        quiet = _Quiet()  # the in-process scheduler's INFO lines, for the cluster's life
        n = default_workers(workers)
        try:
            cluster = distributed.LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
        except BaseException:
            quiet.restore()
            raise
        try:
            client = distributed.Client(cluster)
        except BaseException:
            cluster.close()
            quiet.restore()
            raise
        return DaskExecutor(client, owned=True, cluster=cluster, quiet=quiet)
    try:
        client = distributed.Client(executor, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:
        raise CCDError(f"cannot connect to the Dask scheduler at {executor} within "
                       f"{CONNECT_TIMEOUT_S:g} s ({type(exc).__name__}); start one with `dask "
                       "scheduler` (docs/scaling.md) or check the address.") from None
    return DaskExecutor(client, owned=True)


class _Quiet:
    """Raise the ``distributed`` logger to ERROR until :meth:`restore`."""

    def __init__(self) -> None:
        import logging
        self.logger = logging.getLogger("distributed")
        self.level = self.logger.level
        self.logger.setLevel(logging.ERROR)

    def restore(self) -> None:
        self.logger.setLevel(self.level)


@contextlib.contextmanager
def opened(executor=None, *, workers: int | None = None) -> Iterator[Executor]:
    """:func:`open_executor` as a context manager (closes what it opened)."""
    ex = open_executor(executor, workers=workers)
    try:
        yield ex
    finally:
        ex.close()


# ------------------------------------------------------------------ the interface
class Executor:
    """Where ccd's tasks run (module docstring). Subclasses implement the methods below.

    Attributes
    ----------
    kind : str
        ``"local"``, ``"futures"`` or ``"dask"``.
    workers : int
        Tasks that can run at once.
    """

    kind = "abstract"
    workers = 1

    def map(self, fn: Callable, items: Sequence, context: Context | None = None,
            on_error: Callable | None = None) -> list:
        """Run ``fn(obj, item)`` (``fn(item)`` without a context) for every item, in order.

        Interruptible: a KeyboardInterrupt (``ccd.signals``) while waiting cancels what is
        left and propagates. A task that raises raises here, unless ``on_error(exc, item)``
        is given: its return value then stands for the task's (or it raises).
        """
        raise NotImplementedError

    def submit(self, fn: Callable, *args):
        """Start ``fn(*args)``; return a future (``done()``, ``result()``, ``cancel()``)."""
        raise NotImplementedError

    def wait(self, futures: Sequence, timeout: float) -> list:
        """Wait up to ``timeout`` s for one of ``futures`` at least; return the done ones."""
        raise NotImplementedError

    def describe(self) -> str:
        """One line: what runs the tasks."""
        return self.kind

    def close(self) -> None:
        """End what this executor started (never an executor the caller passed in)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Borrowed(Executor):
    """A ccd executor given by the caller: used, never closed here."""

    def __init__(self, inner: Executor) -> None:
        self.inner = inner
        self.kind, self.workers = inner.kind, inner.workers

    def map(self, fn, items, context=None, on_error=None):  # noqa: D102
        return self.inner.map(fn, items, context, on_error)

    def submit(self, fn, *args):  # noqa: D102
        return self.inner.submit(fn, *args)

    def wait(self, futures, timeout):  # noqa: D102
        return self.inner.wait(futures, timeout)

    def describe(self) -> str:  # noqa: D102
        return self.inner.describe()


def _ended(exitcode: int) -> str:
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit status {exitcode}"


def _start_method() -> str:
    return "fork" if "fork" in mp.get_all_start_methods() else "spawn"


_POOL_OBJECT: dict = {}  # in a local pool's worker: context key -> its object


def _init_local(context: Context | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    # SIGTERM ends a worker quietly (the parent's pool.terminate() sends it; so may a batch
    # scheduler, to the whole process group): not the parent's handler, inherited by fork.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _setup_process()
    if context is not None:
        _POOL_OBJECT[context.key] = _build(context)


def _call_local(fn, key, item):
    with _task():
        if key is None:
            return fn(item)
        return fn(_POOL_OBJECT[key], item)


class LocalFuture:
    """A task of :meth:`LocalPool.submit`: one process per attempt."""

    def __init__(self, pool: LocalPool, fn, args) -> None:
        self.pool, self.fn, self.args = pool, fn, args
        self.attempts, self.proc, self.conn = 0, None, None
        self._done, self._value, self._error, self._cancelled = False, None, None, False
        self.ends: list[str] = []  # how earlier attempts' processes ended

    def done(self) -> bool:
        """Whether the task has finished (a value, an error or cancelled)."""
        return self._done

    def cancel(self) -> bool:
        """Stop the task (its process is killed)."""
        if self._done:
            return False
        self.pool._stop(self)
        self._cancelled = self._done = True
        self._error = cf.CancelledError()
        return True

    def cancelled(self) -> bool:  # noqa: D102
        return self._cancelled

    def result(self, timeout=None):
        """Return the task's value (waits for it); raise its error."""
        while not self._done:
            self.pool.wait([self], _POLL_S if timeout is None else timeout)
            if timeout is not None and not self._done:
                raise TimeoutError("task not done")
        if self._error is not None:
            raise self._error
        return self._value

    def exception(self):
        """Return the task's error, or None (waits for the task)."""
        with contextlib.suppress(Exception):
            self.result()
        return self._error

    def _finish(self, ok: bool, value) -> None:
        self._done = True
        if ok:
            self._value = value
        else:
            self._error = value


def _child(conn, fn, args) -> None:
    _setup_process()
    try:
        with _task():
            value = fn(*args)
        payload = (True, value)
    except BaseException as exc:  # sent to the parent, which raises it from result()
        payload = (False, exc)
    try:
        conn.send(payload)
    except Exception as exc:  # an unpicklable value or error: its text
        conn.send((False, CCDError(f"the task's {'value' if payload[0] else 'error'} could "
                                   f"not be sent back: {type(exc).__name__}: {exc}")))
    conn.close()


class LocalPool(Executor):
    """Processes on this machine (module docstring). ``workers == 1``: this process.

    ``map`` keeps its worker processes (one context each) until the context changes or the
    pool is closed; ``submit`` runs each task in a process of its own, at most ``workers``
    at a time, and runs again (up to ``TASK_ATTEMPTS`` times) a task whose process died.
    """

    kind = "local"

    def __init__(self, workers: int) -> None:
        self.workers = int(workers)
        self._pool = None
        self._pool_key = None
        self._longest = 0.0  # s, the longest block so far (the grace for a lost worker)
        self._queue: collections.deque = collections.deque()
        self._running: list[LocalFuture] = []
        self._local_cache: dict = {}

    def describe(self) -> str:  # noqa: D102
        return ("this process" if self.workers == 1
                else f"local pool of {self.workers} processes")

    # -- map: persistent workers, one context
    def _ensure_pool(self, context: Context | None) -> None:
        key = None if context is None else context.key
        if self._pool is not None and self._pool_key == key:
            return
        self._close_pool()
        self._pool = mp.get_context(_start_method()).Pool(
            self.workers, initializer=_init_local, initargs=(context,))
        self._pool_key = key

    def map(self, fn, items, context=None, on_error=None):
        """Evaluate items in order on the workers (:meth:`Executor.map`).

        A worker that dies during the block (killed by a signal of its own, the kernel's
        out-of-memory killer) takes its item with it and the block would never complete:
        once a worker of the block has ended and the block is still not done after a grace
        period, the run stops as if interrupted (``ccd.signals.request``) with the reason.
        """
        items = list(items)
        if self.workers == 1:
            obj = None
            if context is not None:
                if context.key not in self._local_cache:
                    self._local_cache = {context.key: _build(context)}
                obj = self._local_cache[context.key]
            out = []
            for item in items:
                try:
                    out.append(fn(item) if context is None else fn(obj, item))
                except Exception as exc:
                    if on_error is None:
                        raise
                    out.append(on_error(exc, item))
            return out
        self._ensure_pool(context)
        from ccd import signals
        workers = list(getattr(self._pool, "_pool", []))  # the processes of this block
        t0 = time.perf_counter()
        task = functools.partial(_call_local, fn, self._pool_key)
        if on_error is not None:
            task = functools.partial(_guarded, task)
        pending = self._pool.map_async(task, items, chunksize=1)
        lost_at = None
        while True:
            try:
                out = pending.get(timeout=_POLL_S)
                self._longest = max(self._longest, time.perf_counter() - t0)
                break
            except mp.TimeoutError:
                dead = [w for w in workers if w.exitcode is not None]
                if not dead:
                    continue
                lost_at = lost_at or time.perf_counter()
                if time.perf_counter() - lost_at > max(_LOST_GRACE_S, 3 * self._longest):
                    how = _ended(dead[0].exitcode)
                    signals.request(f"worker process {dead[0].pid} ended ({how})")
                    raise KeyboardInterrupt(how) from None
        if on_error is None:
            return out
        return [on_error(v.exc, item) if isinstance(v, _Failed) else v
                for v, item in zip(out, items, strict=True)]

    def _close_pool(self) -> None:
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
        pool, self._pool, self._pool_key = self._pool, None, None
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

    # -- submit: one process per task
    def submit(self, fn, *args):
        """Queue ``fn(*args)``; it starts when a slot is free (while :meth:`wait` runs)."""
        fut = LocalFuture(self, fn, args)
        self._queue.append(fut)
        return fut

    def _start(self, fut: LocalFuture) -> None:
        if self.workers == 1:  # in this process, now
            fut.attempts += 1
            try:
                with _task():
                    fut._finish(True, fut.fn(*fut.args))
            except Exception as exc:
                fut._finish(False, exc)
            return
        ctx = mp.get_context(_start_method())
        recv, send = ctx.Pipe(duplex=False)
        fut.attempts += 1
        fut.proc = ctx.Process(target=_child, args=(send, fut.fn, fut.args), daemon=True)
        fut.proc.start()
        send.close()
        fut.conn = recv
        self._running.append(fut)

    def _stop(self, fut: LocalFuture) -> None:
        if fut in self._queue:
            self._queue.remove(fut)
        if fut in self._running:
            self._running.remove(fut)
            if fut.proc is not None and fut.proc.exitcode is None:
                fut.proc.kill()
                fut.proc.join(_JOIN_S)
            if fut.conn is not None:
                fut.conn.close()

    def wait(self, futures, timeout):
        """Start queued tasks in free slots; wait for one to finish (a died one runs again)."""
        from multiprocessing.connection import wait as mp_wait
        deadline = time.monotonic() + timeout
        while True:
            while self._queue and (len(self._running) < self.workers or self.workers == 1):
                fut = self._queue.popleft()
                self._start(fut)
                if self.workers == 1:
                    break  # one task per call: the caller records it at once
            done = [f for f in futures if f.done()]
            if done:
                return done
            if not self._running:
                if not self._queue:
                    return []
                continue
            left = deadline - time.monotonic()
            ready = mp_wait([f.conn for f in self._running] + [f.proc.sentinel
                                                                for f in self._running],
                            timeout=max(left, 0))
            for fut in list(self._running):
                if fut.conn in ready or fut.proc.sentinel in ready:
                    self._reap(fut)
            done = [f for f in futures if f.done()]
            if done or time.monotonic() >= deadline:
                return done

    def _reap(self, fut: LocalFuture) -> None:
        got = None
        try:
            if fut.conn.poll():
                got = fut.conn.recv()
        except (EOFError, OSError):
            got = None
        if got is None and fut.proc.exitcode is None:
            fut.proc.join(_JOIN_S)  # the pipe closed: the process is ending
            if fut.proc.exitcode is None:
                return
        self._running.remove(fut)
        fut.conn.close()
        fut.proc.join(_JOIN_S)
        if got is not None:
            fut._finish(*got)
            return
        fut.ends.append(f"process {fut.proc.pid} {_ended(fut.proc.exitcode or 0)}")
        if fut.attempts < TASK_ATTEMPTS:
            self._queue.appendleft(fut)  # run it again, first
            return
        fut._finish(False, CCDError(f"the task's worker process ended {fut.attempts} times "
                                    f"({'; '.join(fut.ends)})"))

    def close(self) -> None:  # noqa: D102
        self._close_pool()
        for fut in list(self._running) + list(self._queue):
            fut.cancel()


@dataclass
class _Failed:
    exc: BaseException


def _guarded(task, item):
    try:
        return task(item)
    except Exception as exc:
        return _Failed(exc)


class FuturesExecutor(Executor):
    """A ``concurrent.futures.Executor`` of the caller's (never shut down here)."""

    kind = "futures"

    def __init__(self, inner: cf.Executor) -> None:
        self.inner = inner
        self.workers = int(getattr(inner, "_max_workers", None) or os.cpu_count() or 1)

    def describe(self) -> str:  # noqa: D102
        return f"{type(self.inner).__name__} ({self.workers} workers)"

    def map(self, fn, items, context=None, on_error=None):  # noqa: D102
        ctx = None if context is None else context.portable
        fs = [self.inner.submit(_call, fn, ctx, item) for item in items]
        try:
            pending = set(fs)
            while pending:
                _, pending = cf.wait(pending, timeout=_POLL_S)
        except KeyboardInterrupt:
            for f in fs:
                f.cancel()
            raise
        return _collect(fs, items, on_error)

    def submit(self, fn, *args):  # noqa: D102
        return self.inner.submit(_call_args, fn, args)

    def wait(self, futures, timeout):  # noqa: D102
        done, _ = cf.wait(futures, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return list(done)


def _collect(fs, items, on_error) -> list:
    out = []
    for f, item in zip(fs, items, strict=True):
        try:
            out.append(f.result())
        except Exception as exc:
            if on_error is None:
                raise
            out.append(on_error(exc, item))
    return out


class DaskExecutor(Executor):
    """A ``dask.distributed.Client`` (module docstring); ``owned``: closed by :meth:`close`."""

    kind = "dask"

    def __init__(self, client, owned: bool = False, cluster=None, quiet=None) -> None:
        self.client, self.owned, self.cluster, self._quiet = client, owned, cluster, quiet
        self._distributed = require_dask()

    @property
    def workers(self) -> int:
        """Threads of the cluster's workers (tasks that run at once)."""
        try:
            info = self.client.scheduler_info(n_workers=-1)
        except TypeError:  # older distributed
            info = self.client.scheduler_info()
        except Exception:
            return 1
        return max(sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()), 1)

    def describe(self) -> str:  # noqa: D102
        where = "LocalCluster" if self.cluster is not None else "scheduler"
        return f"dask {where} {self.client.scheduler.address} ({self.workers} worker threads)"

    def map(self, fn, items, context=None, on_error=None):  # noqa: D102
        items = list(items)
        if not items:
            return []
        ctx = None if context is None else context.portable
        tag = uuid.uuid4().hex[:12]
        fs = [self.client.submit(_call, fn, ctx, item, pure=False,
                                 key=f"ccd-{getattr(fn, '__name__', 'task')}-{tag}-{i}")
              for i, item in enumerate(items)]
        try:
            while True:
                try:
                    self._distributed.wait(fs, timeout=_POLL_S)
                    break
                except TimeoutError:
                    continue
        except KeyboardInterrupt:
            self.client.cancel(fs)
            raise
        if all(f.status == "finished" for f in fs):
            return self.client.gather(fs)
        return _collect(fs, items, on_error)

    def submit(self, fn, *args):  # noqa: D102
        name = getattr(fn, "__name__", "task")
        return self.client.submit(_call_args, fn, args, pure=False,
                                  key=f"ccd-{name}-{uuid.uuid4().hex}")

    def wait(self, futures, timeout):  # noqa: D102
        try:
            self._distributed.wait(futures, timeout=timeout, return_when="FIRST_COMPLETED")
        except TimeoutError:
            pass
        return [f for f in futures if f.done()]

    def close(self) -> None:  # noqa: D102
        if not self.owned:
            return
        self.owned = False
        with contextlib.suppress(Exception):
            self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()
        if self._quiet is not None:
            self._quiet.restore()

