"""SIGINT (Ctrl-C) and SIGTERM (``timeout``, batch schedulers) turned into one clean stop.

Inside :func:`handled`, either signal asks the running method to stop at its next safe point
and return the best design so far, with status ``interrupted``:

- the first signal records the request (:func:`requested`); code inside :func:`interruptible`
  (a block of evaluations) is interrupted at once by a KeyboardInterrupt, code outside it (an
  IPOPT solve, the design run, a file being written) runs on, and the method checks the
  request at its next block. An executor's wait for its workers is interruptible by polling
  instead (:func:`polled`: it calls :func:`check` between two looks at its workers), so that
  the KeyboardInterrupt is raised where the wait can take it, not inside whatever the
  interpreter was running when the signal came (a finalizer run by the garbage collector
  would print it as an ignored exception, with its traceback, and swallow it);
- a second signal raises KeyboardInterrupt wherever the code is (files being written are still
  removed whole: ``ccd.result.atomic_path``); a signal within ``REPEAT_S`` of the first is the
  same request (``timeout`` sends SIGTERM to the command and then to its process group, so
  the command receives it twice at once);
- in a process forked from the one that installed the handler (a worker of the pool, before
  its initializer resets the handlers), a signal ends the process quietly.

NOMAD installs its own SIGINT handler while it runs and leaves it in place; :func:`reinstall`
(called at every block) puts this one back, so that SIGINT and SIGTERM are handled alike at
every phase.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator

__all__ = ["handled", "interruptible", "polled", "check", "requested", "request", "clear",
           "reinstall", "exit_code", "SIGNALS"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)

REPEAT_S = 0.25  # s: a second signal sooner than this after the first is the same request

_state = {"depth": 0, "owner": None, "previous": {}, "received": [], "interruptible": 0,
          "polled": 0, "first_at": None}


def _handler(signum, frame) -> None:
    if os.getpid() != _state["owner"]:  # a forked child that has not reset its handlers yet
        os._exit(128 + signum)
    now = time.monotonic()
    repeat = _state["first_at"] is not None and now - _state["first_at"] < REPEAT_S
    if not repeat:
        _state["received"].append(signal.Signals(signum).name)
        _state["first_at"] = _state["first_at"] or now
    at_once = _state["interruptible"] > 0 and not _state["polled"]
    if at_once or (len(_state["received"]) > 1 and not repeat):
        raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def handled() -> Iterator[None]:
    """Handle SIGINT and SIGTERM as one stop request while inside (nested: no-op).

    Outside the main thread (where Python cannot install handlers) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    outer = _state["depth"] == 0
    if outer:
        _state["owner"] = os.getpid()
        _state["received"], _state["first_at"] = [], None
        _state["previous"] = {s: signal.getsignal(s) for s in SIGNALS}
        for s in SIGNALS:
            signal.signal(s, _handler)
    _state["depth"] += 1
    try:
        yield
    finally:
        _state["depth"] -= 1
        if outer:
            for s, h in _state["previous"].items():
                signal.signal(s, h if h is not None else signal.SIG_DFL)


def reinstall() -> None:
    """Put the handler back (a library such as NOMAD may have replaced SIGINT's)."""
    if _state["depth"] and threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            signal.signal(s, _handler)


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """Let a stop request interrupt the code inside at once (a KeyboardInterrupt).

    Use it inside ``try: ... except KeyboardInterrupt`` so that the interruption is caught.
    A request already received raises at entry.
    """
    _state["interruptible"] += 1
    try:
        if _state["received"] and _state["depth"]:
            raise KeyboardInterrupt(_state["received"][0])
        yield
    finally:
        _state["interruptible"] -= 1


@contextlib.contextmanager
def polled() -> Iterator[None]:
    """Inside :func:`interruptible`, let the code inside take a stop request by :func:`check`.

    For a wait that looks at its workers every fraction of a second: a first signal is only
    recorded, and the wait's next :func:`check` raises the KeyboardInterrupt (a second signal
    still raises at once).
    """
    _state["polled"] += 1
    try:
        yield
    finally:
        _state["polled"] -= 1


def check() -> None:
    """Raise KeyboardInterrupt if a stop request was received inside :func:`interruptible`."""
    if _state["interruptible"] and _state["depth"] and _state["received"]:
        raise KeyboardInterrupt(_state["received"][0])


def requested() -> str | None:
    """Return the name of the first signal received inside :func:`handled` ("SIGTERM"), or None.

    A KeyboardInterrupt that reached ccd without a handler (plain Python) is not recorded here;
    the methods see it directly.
    """
    return _state["received"][0] if _state["received"] else None


def request(name: str = "request") -> None:
    """Record a stop request as if a signal had come (tests, embedding applications)."""
    _state["received"].append(name)


def clear() -> None:
    """Forget the stop requests received (the next run starts afresh)."""
    _state["received"], _state["first_at"] = [], None


def exit_code(name: str | None) -> int:
    """Exit status of a command stopped by a signal: 128 + its number (130 for SIGINT)."""
    try:
        return 128 + int(signal.Signals[name])
    except (KeyError, TypeError):
        return 130
