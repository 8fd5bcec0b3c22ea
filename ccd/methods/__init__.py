"""Registry of co-design methods behind :func:`ccd.solve`.

A method is a function ``run(problem, options) -> Result`` with a frozen options dataclass;
``register_method`` adds one. Built in: ``olccd`` (Eq. 6) and ``rccd`` (Alg. 1).
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ccd.errors import ProblemDefinitionError, unknown_name
from ccd.model.problem import Problem

__all__ = ["register_method", "method_names", "solve", "make_options"]


@dataclass(frozen=True)
class _Method:
    run: Callable[..., Any]
    options: type


_METHODS: dict[str, _Method] = {}


def register_method(name: str, run: Callable[..., Any], options: type) -> None:
    """Register ``run(problem, options) -> Result`` with its options dataclass."""
    _METHODS[name] = _Method(run=run, options=options)


def method_names() -> tuple[str, ...]:
    """Return the registered method names."""
    _load_builtins()
    return tuple(sorted(_METHODS))


def make_options(method: str, **options: Any):
    """Validate keyword options for a method into its options dataclass.

    Raises
    ------
    UnknownNameError
        For an unknown method.
    TypeError
        For an unknown option (the message lists the known ones and the nearest).
    """
    _load_builtins()
    if method not in _METHODS:
        raise unknown_name("method", method, _METHODS)
    cls = _METHODS[method].options
    known = [f.name for f in dataclasses.fields(cls)]
    for key in options:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise TypeError(
                f"unknown option {key!r} for method {method!r}; expected one of "
                f"{', '.join(known)}.{hint}"
            )
    return cls(**options)


def solve(problem: Problem | str, method: str = "rccd", **options: Any):
    """Co-design a plant and its controller.

    Parameters
    ----------
    problem : Problem or str
        A problem, or the name of a registered one (``ccd.problems.names()``).
    method : str
        ``"olccd"`` (open-loop CCD, Eq. 6) or ``"rccd"`` (robust CCD, Alg. 1).
    **options
        Method options (see ``ccd.methods.olccd.OLCCDOptions``,
        ``ccd.methods.rccd.RCCDOptions``). Unknown keywords are a TypeError.

    Returns
    -------
    Result
        Status, design, trajectory (and schedule for rccd). Non-convergence returns a result
        with its status and a warning; ``on_failure="raise"`` raises ``SolverFailure``.
    """
    from ccd import problems as registry

    opts = make_options(method, **options)
    if isinstance(problem, str):
        problem = registry.get(problem)
    if not isinstance(problem, Problem):
        raise ProblemDefinitionError(
            f"problem = {problem!r}; expected a ccd.Problem or a registered name "
            f"({', '.join(registry.names())})."
        )
    return _METHODS[method].run(problem, opts)


def finish(result, on_failure: str, what: str):
    """Return a result; if it holds no feasible design, warn or (``"raise"``) raise."""
    import warnings

    from ccd.errors import SolverFailure
    if not result.status.ok:
        if on_failure == "raise":
            raise SolverFailure(f"{what}: {result.message}")
        warnings.warn(f"{what}: {result.message}", RuntimeWarning, stacklevel=4)
    return result


def _load_builtins() -> None:
    if "olccd" not in _METHODS:
        from ccd.methods import olccd  # noqa: F401
    if "rccd" not in _METHODS:
        try:
            from ccd.methods import rccd  # noqa: F401
        except ImportError:  # rccd arrives with its own module
            pass
