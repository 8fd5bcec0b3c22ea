"""Executors of the caller's kind for ``ccd.parallel``: concurrent.futures and Dask.

:class:`FuturesExecutor` wraps any ``concurrent.futures.Executor``; :class:`DaskExecutor` a
``dask.distributed.Client``, given by the caller or opened here: a ``LocalCluster``
(:func:`start_cluster`) or a connection to a running scheduler (:func:`connect`). Dask is
imported only when one is used (``pip install ccd[dask]``).
"""

from __future__ import annotations

import contextlib
import os
import uuid
from concurrent import futures as cf

from ccd import signals
from ccd.errors import CCDError
from ccd.parallel.interface import _POLL_S, Executor, require_dask
from ccd.parallel.worker import _call, _call_args


def start_cluster(workers: int) -> DaskExecutor:
    """Return an owned executor on a new ``LocalCluster`` of ``workers`` processes.

    One single-threaded worker process each, on 127.0.0.1; the ``distributed`` logger is
    quiet for the cluster's life.
    """
    distributed = require_dask()
    import logging
    quiet = _Quiet()  # the in-process scheduler's INFO lines, for the cluster's life
    try:
        cluster = distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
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


def connect(address: str, timeout: float) -> DaskExecutor:
    """Return an owned executor connected to the Dask scheduler at ``address``."""
    distributed = require_dask()
    try:
        client = distributed.Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise CCDError(f"cannot connect to the Dask scheduler at {address} within "
                       f"{timeout:g} s ({type(exc).__name__}); start one with `dask "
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
            with signals.polled():
                while pending:
                    signals.check()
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
    """A ``dask.distributed.Client`` (``ccd.parallel``); ``owned``: closed by :meth:`close`."""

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
            with signals.polled():
                while True:
                    signals.check()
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
