"""Progress bars that suit their output.

On a terminal, :func:`bar` is a tqdm bar, redrawn in place. When stderr is not a terminal (a
log file, CI, a batch job), redrawing would write a line per update; :class:`LineProgress`
writes one plain line when another tenth of the total is done or when ``every`` seconds have
passed since the last line with progress, whichever comes first, and a last line at the end.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["bar", "LineProgress", "LINE_EVERY_S"]

LINE_EVERY_S = 10.0  # s between two lines of a log when progress is slow (a tenth not reached)


def bar(total: int, desc: str, unit: str = "it", stream: TextIO | None = None,
        force_lines: bool | None = None, disable: bool = False):
    """Return a progress bar with ``update(n)``, ``set_postfix(**values)`` and ``close()``.

    Parameters
    ----------
    total : int
        Expected number of updates (evaluations, stages).
    desc : str
        Label at the start of each line.
    unit : str
        Unit of an update ("eval").
    stream : file, optional
        Where to write (default ``sys.stderr``).
    force_lines : bool, optional
        True: plain lines whatever the stream; False: tqdm whatever the stream; None (default):
        tqdm on a terminal, lines otherwise.
    disable : bool
        Show nothing (the bar's methods do nothing).
    """
    if disable:
        return _Silent()
    stream = sys.stderr if stream is None else stream
    lines = force_lines if force_lines is not None else not _isatty(stream)
    if lines:
        return LineProgress(total, desc, unit, stream)
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, leave=True, file=stream)


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or not a file
        return False


class LineProgress:
    """One plain line per tenth of the total or per ``every`` seconds (module docstring)."""

    def __init__(self, total: int, desc: str, unit: str = "it", stream: TextIO | None = None,
                 every: float = LINE_EVERY_S) -> None:
        self.total, self.desc, self.unit = max(int(total), 1), desc, unit
        self.stream = sys.stderr if stream is None else stream
        self.every, self.n, self.postfix = every, 0, ""
        self._t0 = self._last_t = time.monotonic()
        self._last_n = 0
        self._closed = False

    def update(self, n: int = 1) -> None:
        """Count ``n`` more; write a line if a tenth more is done or ``every`` s have passed."""
        self.n += int(n)
        now = time.monotonic()
        tenth = self.n * 10 // self.total > self._last_n * 10 // self.total
        if tenth or (now - self._last_t >= self.every and self.n > self._last_n):
            self._write(now)

    def set_postfix(self, **values) -> None:
        """Set the values shown at the end of the next line (``best=2.81, feasible=40%``)."""
        self.postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def set_description(self, desc: str) -> None:
        """Set the label of the next lines."""
        self.desc = desc

    def close(self) -> None:
        """Write the last line (once)."""
        if not self._closed:
            self._closed = True
            if self.n != self._last_n or self.n == 0:
                self._write(time.monotonic())

    def _write(self, now: float) -> None:
        self._last_t, self._last_n = now, self.n
        share = min(self.n / self.total, 1.0)
        text = (f"{self.desc}: {self.n}/{self.total} {self.unit} ({share:.0%}) "
                f"{now - self._t0:.0f} s" + (f", {self.postfix}" if self.postfix else ""))
        try:
            print(text, file=self.stream, flush=True)
        except (BrokenPipeError, ValueError, OSError):  # the log went away: keep running
            pass


class _Silent:
    """A progress bar that shows nothing."""

    def update(self, n: int = 1) -> None:
        """Do nothing."""

    def set_postfix(self, **values) -> None:
        """Do nothing."""

    def set_description(self, desc: str) -> None:
        """Do nothing."""

    def close(self) -> None:
        """Do nothing."""
