"""NOMAD parameters (``search.params``, alias ``nomad``) checked before any work.

NOMAD ignores a parameter name it does not know (a misspelt ``QUAD_MODEL_SEARH true`` changes
nothing, silently), and a value it cannot parse (``MAX_BB_EVAL abc``) makes it throw from
inside its C++ and the process segfault. :func:`check` names an unknown parameter with the
nearest of NOMAD's names (read once from ``PyNomad.help("all")``), and tries the parameters on
a one-variable problem in a forked child process, so that a crash takes the child, not the
run; a parameter the child cannot survive is named with what NOMAD printed. Where the platform
cannot fork, only the names are checked.
"""

from __future__ import annotations

import difflib
import functools
import os
import re
import select
import signal
import time

from ccd.errors import ProblemDefinitionError, UnknownNameError

__all__ = ["check", "names"]

_TRIAL_S = 20.0  # s a trial run may take (NOMAD on one variable and two evaluations: ~10 ms)


@functools.cache
def names() -> tuple[str, ...]:
    """Return NOMAD's parameter names (from its printed help; empty if unreadable)."""
    from ccd.ipopt_options import _captured_stdout
    try:
        import PyNomad
    except ImportError:
        return ()
    with _captured_stdout() as out:
        PyNomad.help("all")
    return tuple(sorted(set(re.findall(r"^([A-Z][A-Z0-9_]+) \{", out[0] if out else "",
                                       re.M))))


def check(params, label: str = "option search.params") -> None:
    """Check NOMAD parameters by name and by a trial run (module docstring).

    Raises
    ------
    UnknownNameError
        For a parameter name NOMAD does not know (with the nearest one).
    ProblemDefinitionError
        For an empty entry, or a value NOMAD cannot run with (with what NOMAD printed).
    """
    known = names()
    for i, entry in enumerate(params):
        words = str(entry).split()
        if not words:
            raise ProblemDefinitionError(f"{label}[{i}] = {entry!r}; expected 'NAME value'.")
        if known and words[0].upper() not in known:
            close = difflib.get_close_matches(words[0].upper(), known, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise UnknownNameError(
                f"{label}[{i}] = {entry!r}: unknown NOMAD parameter {words[0]!r}; expected "
                f"one of NOMAD's {len(known)} parameters (PyNomad.help('all')).{hint}")
    if not params or not hasattr(os, "fork"):
        return
    ok, said = _trial(list(params))
    if ok:
        return
    for i, entry in enumerate(params):  # name the one NOMAD cannot run with
        one_ok, one_said = _trial([entry])
        if not one_ok:
            raise ProblemDefinitionError(
                f"{label}[{i}] = {entry!r}: NOMAD cannot run with it ({one_said}); expected "
                "a value of the parameter's type (PyNomad.help(NAME)).")
    raise ProblemDefinitionError(
        f"{label} = {list(params)!r}: NOMAD cannot run with them together ({said}).")


def _trial(params: list[str]) -> tuple[bool, str]:
    """Run NOMAD on x^2 over [-1, 1] with ``params`` in a forked child: (survived, its words)."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: NOMAD, its output into the pipe, then exit without cleanup
        code = 3
        try:
            os.dup2(write, 1)
            os.dup2(write, 2)
            import PyNomad

            def blackbox(x):
                x.setBBO(str(x.get_coord(0) ** 2).encode())
                return 1
            PyNomad.optimize(blackbox, [0.5], [-1.0], [1.0], [
                "DIMENSION 1", "BB_OUTPUT_TYPE OBJ", "DISPLAY_DEGREE 0", *params,
                "MAX_BB_EVAL 2"])
            code = 0
        except BaseException:  # a child reports by its exit status only
            code = 3
        finally:
            os._exit(code)
    os.close(write)
    deadline, chunks = time.monotonic() + _TRIAL_S, []
    while True:  # read as it comes (a full pipe would block the child), until it closes
        left = deadline - time.monotonic()
        ready = select.select([read], [], [], max(left, 0))[0] if left > 0 else []
        if not ready:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            os.close(read)
            return False, f"no answer in {_TRIAL_S:g} s"
        chunk = os.read(read, 65536)
        if not chunk:
            break
        chunks.append(chunk)
    os.close(read)
    status = os.waitpid(pid, 0)[1]
    said = " ".join(b"".join(chunks).decode(errors="replace").split())
    if os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0 and "exception" not in said.lower():
        return True, ""
    how = (f"it crashed with {signal.Signals(os.WTERMSIG(status)).name}"
           if os.WIFSIGNALED(status) else f"exit status {os.WEXITSTATUS(status)}")
    return False, f"{how}: {said[:200]}" if said else how
