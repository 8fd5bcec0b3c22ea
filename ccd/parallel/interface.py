"""The executor interface of ``ccd.parallel`` and the check of an executor choice.

:class:`Executor` is what every backend implements (``map``, ``submit``, ``wait``);
:func:`check_executor` checks a choice (None, ``"local"``, ``"dask"``, a scheduler address,
an executor object) before any work, and :func:`require_dask` imports Dask or names the
extra to install.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Sequence
from concurrent import futures as cf

from ccd.errors import CCDError, ProblemDefinitionError
from ccd.parallel.context import Context

DASK_EXTRA = "pip install 'ccd[dask]'"
MAX_WORKERS = 256     # local processes: a typo guard (10**6 forks)

_POLL_S = 0.5         # s between two looks at the workers while a block runs
_ADDRESS = re.compile(r"^(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def default_workers(workers: int | None) -> int:
    """Worker processes: the given number, or the machine's cores."""
    return workers or os.cpu_count() or 1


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


# ------------------------------------------------------------------ the interface
class Executor:
    """Where ccd's tasks run (``ccd.parallel`` docstring). Subclasses implement the methods below.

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
