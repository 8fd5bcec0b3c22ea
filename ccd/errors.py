"""Exception hierarchy of ccd.

Every error raised on purpose by ccd derives from :class:`CCDError`. Messages say what was
wrong, the value received, what was expected and, where it helps, how to fix it.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class CCDError(Exception):
    """Base class of every error ccd raises on purpose."""


class ProblemDefinitionError(CCDError, ValueError):
    """A problem, an option or an input is malformed (names the field and the value)."""


class UnknownNameError(CCDError, KeyError):
    """A name (problem, method, option, profile) is not known; the message lists known ones."""

    def __str__(self) -> str:  # KeyError quotes its argument; we want the plain sentence
        return str(self.args[0]) if self.args else ""


class UnknownOptionError(UnknownNameError, TypeError):
    """An option name is not known (a TypeError too, like an unknown keyword argument)."""


class DesignFileError(CCDError, ValueError):
    """A design file is invalid (the message names the field) or cannot be read (locked)."""


class MissingFileError(CCDError, FileNotFoundError):
    """A file named by the user (a design, a checkpoint) does not exist."""


class ProblemMismatchError(ProblemDefinitionError):
    """A saved design's rebuilt problem differs from what its file stores (names the field)."""


class SolverFailure(CCDError, RuntimeError):
    """A numerical solver did not succeed (raised only with ``on_failure="raise"``)."""


class NotStabilizableError(CCDError, ArithmeticError):
    """A pair (A, B) has an uncontrollable mode on or outside the unit circle."""


def unknown_name(kind: str, name: str, known: Iterable[str]) -> UnknownNameError:
    """Build an :class:`UnknownNameError` listing the known names and the nearest one.

    Parameters
    ----------
    kind : str
        What was looked up ("problem", "method", "option", ...).
    name : str
        The name received.
    known : iterable of str
        The names that exist.

    Returns
    -------
    UnknownNameError
        Ready to raise.
    """
    known = sorted(known)
    close = difflib.get_close_matches(str(name), known, n=1)
    hint = f" Did you mean '{close[0]}'?" if close else ""
    listing = ", ".join(repr(k) for k in known) or "(none)"
    cls = UnknownOptionError if kind == "option" else UnknownNameError
    return cls(f"unknown {kind} {name!r}; expected one of {listing}.{hint}")
