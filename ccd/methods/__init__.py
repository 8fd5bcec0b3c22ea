"""Registry of co-design methods behind :func:`ccd.solve`.

A method is a function ``run(problem, options) -> Result`` with an options dataclass deriving
from :class:`ccd.options.Options`; ``register_method`` adds one. Built in: ``olccd`` (Eq. 6)
and ``rccd`` (Alg. 1).
"""

from __future__ import annotations

import importlib
import os
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ccd.errors import ProblemDefinitionError, unknown_name
from ccd.model.problem import Problem
from ccd.options import Options, build

__all__ = ["register_method", "method_names", "solve", "make_options", "finish", "warn_user"]

BUILTIN = ("olccd", "rccd", "scenario")


@dataclass(frozen=True)
class _Method:
    run: Callable[..., Any]
    options: type


_METHODS: dict[str, _Method] = {}


def register_method(name: str, run: Callable[..., Any], options: type, *,
                    replace: bool = False) -> None:
    """Register ``run(problem, options) -> Result`` with its options dataclass.

    Raises
    ------
    ProblemDefinitionError
        If the name is taken by another method (unless ``replace``), is not an identifier,
        or ``options`` does not derive from ``ccd.options.Options``.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ProblemDefinitionError(f"method name {name!r} is not an identifier.")
    if not (isinstance(options, type) and issubclass(options, Options)):
        raise ProblemDefinitionError(
            f"method {name!r}: options must be a subclass of ccd.options.Options.")
    old = _METHODS.get(name)
    if old is not None and not replace and (old.run, old.options) != (run, options):
        raise ProblemDefinitionError(
            f"method {name!r} is already registered; pass replace=True to override it.")
    _METHODS[name] = _Method(run=run, options=options)


def method_names() -> tuple[str, ...]:
    """Return the registered method names."""
    _load_builtins()
    return tuple(sorted(_METHODS))


def make_options(method: str, **options: Any):
    """Validate keyword options (plain, aliased or dotted names) into the method's options.

    Raises
    ------
    UnknownNameError
        For an unknown method or option (the message lists the known ones and the nearest).
    ProblemDefinitionError
        For a value of the wrong type or out of range.
    """
    _load_builtins()
    if method not in _METHODS:
        raise unknown_name("method", method, _METHODS)
    return build(_METHODS[method].options, options)


def solve(problem: Problem | str, method: str = "rccd", **options: Any):
    """Co-design a plant and its controller.

    Parameters
    ----------
    problem : Problem or str
        A problem, or the name of a registered one (``ccd.problems.names()``).
    method : str
        ``"olccd"`` (open-loop CCD, Eq. 6) or ``"rccd"`` (robust CCD, Alg. 1).
    **options
        Method options, validated before any work starts (by type and range, then against
        the problem with the options' ``check_problem``): plain names (``max_evals=500``),
        dotted names into nested groups (``**{"controller.horizon": 12}``) or a group as a
        whole (``controller={"horizon": 12}``). See ``ccd.methods.olccd.OLCCDOptions``,
        ``ccd.methods.rccd.RCCDOptions``.

    Returns
    -------
    Result
        Status, design, trajectory and deployed policy. Non-convergence returns a result
        with its status and a warning; ``on_failure="raise"`` raises ``SolverFailure``.

    Raises
    ------
    UnknownNameError
        For an unknown method, option, problem or profile (with the nearest name).
    ProblemDefinitionError
        For an option of the wrong type, out of range or not fitting the problem (a horizon
        longer than the mission, a weight naming no signal).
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
    check_problem = getattr(opts, "check_problem", None)
    if check_problem is not None:  # the options' checks that need the problem, before work
        check_problem(problem)
    return _METHODS[method].run(problem, opts)


_CCD_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def warn_user(message: str, category: type[Warning] = RuntimeWarning) -> None:
    """Warn, pointing at the first caller outside the ccd package (the user's line)."""
    frame, level = sys._getframe(1), 2
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(
            _CCD_DIR + os.sep):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level)


def finish(result, on_failure: str, what: str):
    """Return a result; if it holds no feasible design, warn or (``"raise"``) raise."""
    from ccd.errors import SolverFailure
    if not result.status.ok:
        if on_failure == "raise":
            raise SolverFailure(f"{what}: {result.message}")
        warn_user(f"{what}: {result.message}")
    return result


def _load_builtins() -> None:
    # a failing import of a built-in method is an error of its own, never "unknown method"
    for name in BUILTIN:
        if name not in _METHODS:
            importlib.import_module(f"ccd.methods.{name}")
