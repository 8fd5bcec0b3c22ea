"""IPOPT options checked against IPOPT's own before any work.

CasADi hands IPOPT options to IPOPT when a solver is built, which for OL CCD happens after the
transcription; an unknown name or a value out of range then surfaces as a RuntimeError whose
reason IPOPT printed on stdout. :func:`check` builds a one-variable IPOPT solver with the
options instead (a few milliseconds), with stdout captured, and turns what IPOPT says into one
line naming the option, the value and what IPOPT expects; an unknown name gets the nearest of
IPOPT's option names (:func:`names`, read once from IPOPT's documentation).
"""

from __future__ import annotations

import contextlib
import difflib
import functools
import io
import os
import re
import sys
import tempfile
from collections.abc import Iterator, Mapping

from ccd.errors import ProblemDefinitionError, UnknownNameError

__all__ = ["check", "names"]


@contextlib.contextmanager
def _captured_stdout() -> Iterator[list[str]]:
    """Capture IPOPT's printing: CasADi sends it through ``sys.stdout``, C code to fd 1."""
    out: list[str] = []
    text = io.StringIO()
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):  # no usable stdout: Python's capture only
        saved = None
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        if saved is not None:
            os.dup2(tmp.fileno(), 1)
        try:
            with contextlib.redirect_stdout(text):
                yield out
        finally:
            if saved is not None:
                os.dup2(saved, 1)
                os.close(saved)
            tmp.seek(0)
            out.append(text.getvalue() + tmp.read().decode(errors="replace"))


def _build(options: Mapping) -> tuple[str | None, str]:
    """Build a tiny IPOPT solver; return (CasADi's error or None, what IPOPT printed)."""
    import casadi as ca
    x = ca.SX.sym("x")
    with _captured_stdout() as out:
        try:
            ca.nlpsol("ccd_ipopt_check", "ipopt", {"x": x, "f": x**2},
                      {"ipopt": {"sb": "yes", **dict(options)}, "print_time": False})
            error = None
        except RuntimeError as exc:
            error = str(exc).strip().splitlines()[-1] if str(exc).strip() else "RuntimeError"
    return error, out[0] if out else ""


@functools.cache
def _documentation() -> str:
    """IPOPT's printed documentation of every option (empty if it cannot be read)."""
    import casadi as ca
    x = ca.SX.sym("x")
    with _captured_stdout() as out:
        try:
            solver = ca.nlpsol("ccd_ipopt_doc", "ipopt", {"x": x, "f": x**2}, {
                "ipopt": {"sb": "yes", "print_options_documentation": "yes", "max_iter": 0},
                "print_time": False})
            solver(x0=1.0)
        except RuntimeError:
            pass
    return out[0] if out else ""


def names() -> tuple[str, ...]:
    """Return IPOPT's option names (read from its documentation; empty if unreadable)."""
    return tuple(sorted(set(re.findall(r"^([a-z][a-z0-9_]+)\s", _documentation(), re.M))))


def check(options: Mapping, label: str = "option ipopt") -> None:
    """Check IPOPT options by name, type and value (see the module docstring).

    Parameters
    ----------
    options : mapping
        IPOPT option name -> value (a number or a string, as IPOPT takes them).
    label : str
        How the options are named in messages.

    Raises
    ------
    UnknownNameError
        For a name IPOPT does not know (with the nearest one).
    ProblemDefinitionError
        For a value of the wrong type or one IPOPT rejects (with IPOPT's valid range or
        settings).
    """
    if not isinstance(options, Mapping):
        raise ProblemDefinitionError(
            f"{label} = {options!r}; expected a mapping of IPOPT option names to values.")
    for key, value in options.items():
        if not isinstance(key, str):
            raise ProblemDefinitionError(f"{label} key {key!r}; expected an IPOPT option name.")
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise ProblemDefinitionError(
                f"{label}[{key!r}] = {value!r}; expected a number or a string (IPOPT takes "
                "'yes'/'no' for switches).")
    if not options:
        return
    error, printed = _build(options)
    if error is None:
        return
    unknown = re.search(r"No such IPOPT option: (\S+)", error)
    if unknown:
        name = unknown.group(1)
        close = difflib.get_close_matches(name, names(), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise UnknownNameError(
            f"{label}: unknown IPOPT option {name!r}; expected one of IPOPT's "
            f"{len(names())} options (its documentation: print_options_documentation)."
            f"{hint}")
    for key, value in options.items():  # find the one IPOPT (or CasADi) rejects
        one_error, one_printed = _build({key: value})
        if one_error is None:
            continue
        raise ProblemDefinitionError(
            f"{label}[{key!r}] = {value!r}; expected {_expected(key, one_error, one_printed)}.")
    raise ProblemDefinitionError(f"{label} = {dict(options)!r}: IPOPT rejects them together: "
                                 f"{error}")


def _expected(key: str, error: str, printed: str) -> str:
    """Return what IPOPT accepts for ``key``, from its printed documentation of the option."""
    kind = re.search(rf"### {re.escape(key)} \(([^)]+)\)", printed)
    lines = printed.splitlines()
    rng = next((ln.strip() for ln in lines if re.match(r"^\s*\S+ <=? \(.*\) <=? \S+", ln)),
               None)
    if rng is None and "type mismatch" in error:  # IPOPT printed nothing: its documentation
        return _documented(key)
    settings = [m.group(1) for m in re.finditer(r"^\t(\S+) ", printed, re.M)]
    what = kind.group(1).lower() if kind else ("a value of IPOPT's type for it"
                                               if "type mismatch" in error else "a valid value")
    if rng:
        return f"{what} in {rng.replace('(', 'default ').replace(')', '')} (IPOPT)"
    if settings:
        return f"one of {', '.join(repr(s) for s in settings)} (IPOPT)"
    return f"{what} (IPOPT: {error})"


def _documented(key: str) -> str:
    """Return the type and range (or settings) IPOPT documents for ``key``."""
    doc = _documentation()
    entry = re.search(rf"^{re.escape(key)}\s+(.*)\n((?:[ \t]+.*\n)*)", doc, re.M)
    if entry is None:
        return "a value of the option's type (IPOPT: type mismatch)"
    head, body = entry.group(1).strip(), entry.group(2)
    if head.startswith('("'):
        settings = re.findall(r"^\s+- (\S+)", body, re.M)
        return ("a string: one of " + ", ".join(repr(v) for v in settings) + " (IPOPT)"
                if settings else "a string (IPOPT)")
    rng = re.sub(r"\(\s*(\S+)\)", r"default \1", re.sub(r"\s+", " ", head))
    return f"a number in {rng} (IPOPT)"
