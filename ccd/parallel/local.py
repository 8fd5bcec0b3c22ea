"""Local processes for ``ccd.parallel``: :class:`LocalPool`, the default executor.

Its ``map`` keeps ``workers`` processes (one context each) for the pool's life; its
``submit`` starts one process per task (:class:`LocalFuture`) and runs again, up to
``TASK_ATTEMPTS`` times, a task whose process died. ``workers == 1`` runs in this process.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import multiprocessing as mp
import signal
import time
from concurrent import futures as cf
from dataclasses import dataclass

from ccd import signals
from ccd.errors import CCDError
from ccd.parallel.context import Context
from ccd.parallel.interface import _POLL_S, Executor
from ccd.parallel.worker import _build, _setup_process, _task

TASK_ATTEMPTS = 3     # a submitted task whose local process dies is run at most this often

_JOIN_S = 5.0         # s to wait for a killed worker or the pool's thread to end
_LOST_GRACE_S = 10.0  # s a block may still take after one of its workers ended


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
    """Processes on this machine (``ccd.parallel`` docstring). ``workers == 1``: this process.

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
        workers = list(getattr(self._pool, "_pool", []))  # the processes of this block
        t0 = time.perf_counter()
        task = functools.partial(_call_local, fn, self._pool_key)
        if on_error is not None:
            task = functools.partial(_guarded, task)
        pending = self._pool.map_async(task, items, chunksize=1)
        with signals.polled():
            out = self._wait(pending, workers, t0)
        if on_error is None:
            return out
        return [on_error(v.exc, item) if isinstance(v, _Failed) else v
                for v, item in zip(out, items, strict=True)]

    def _wait(self, pending, workers, t0: float) -> list:
        """Return the block's results, looking at workers and stop requests every _POLL_S."""
        lost_at = None
        while True:
            signals.check()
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
        fut.conn = recv
        self._running.append(fut)  # before it starts: _stop finds it whenever a stop comes
        try:
            fut.proc.start()
        except BaseException:
            self._running.remove(fut)
            recv.close()
            raise
        finally:
            send.close()

    def _stop(self, fut: LocalFuture) -> None:
        if fut in self._queue:
            self._queue.remove(fut)
        if fut in self._running:
            self._running.remove(fut)
            if fut.proc is not None and fut.proc.pid is not None and fut.proc.exitcode is None:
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
