"""Checks of a problem's fields at construction (``Problem.__post_init__``) and of profiles.

:func:`check_fields` checks and normalises the fields of a :class:`~ccd.model.problem.Problem`
(its signal groups, names, sample time, profiles, W, constants, the DAE's and the terminal
rows' pairs of fields), then its functions (``ccd.model.checks``); :func:`checked_profile` is
``Problem.check_profile``.
"""

from __future__ import annotations

import math
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from ccd.errors import ProblemDefinitionError
from ccd.model.signal import Signal, frozen_array

if TYPE_CHECKING:
    from ccd.model.problem import Problem

__all__ = ["GROUPS", "check_fields", "checked_profile"]

GROUPS = ("states", "algebraic", "inputs", "disturbances", "params", "terminal_rows")


def check_fields(problem: Problem) -> None:
    """Check a new problem's fields, freezing them (``Problem.__post_init__``).

    Raises
    ------
    ProblemDefinitionError
        On the first field that is wrong, naming it and the value received.
    """
    for group in GROUPS:
        sigs = tuple(getattr(problem, group))
        if not all(isinstance(s, Signal) for s in sigs):
            raise ProblemDefinitionError(f"{group} must be a tuple of Signal; got {sigs!r}.")
        object.__setattr__(problem, group, sigs)
    if not problem.states or not problem.inputs:
        raise ProblemDefinitionError("a problem needs at least one state and one input.")
    names = [s.name for g in GROUPS[:5] for s in getattr(problem, g)]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ProblemDefinitionError(f"signal names {dup} are used twice; expected unique.")
    if not (isinstance(problem.dt, int | float) and math.isfinite(problem.dt) and problem.dt > 0):
        raise ProblemDefinitionError(f"dt = {problem.dt!r}; expected a positive number (s).")
    object.__setattr__(problem, "dt", float(problem.dt))
    if isinstance(problem.n_steps, bool) or not isinstance(problem.n_steps, int | np.integer) \
            or problem.n_steps < 1:
        raise ProblemDefinitionError(f"n_steps = {problem.n_steps!r}; expected an int >= 1.")
    object.__setattr__(problem, "n_steps", int(problem.n_steps))
    n_d = len(problem.disturbances)
    object.__setattr__(problem, "d_nominal",
                       problem._check_profile("d_nominal", problem.d_nominal))
    object.__setattr__(problem, "w_lb", frozen_array(problem.w_lb, "w_lb", (n_d,)))
    object.__setattr__(problem, "w_ub", frozen_array(problem.w_ub, "w_ub", (n_d,)))
    bad = np.flatnonzero(problem.w_lb > problem.w_ub)
    if bad.size:
        i = int(bad[0])
        raise ProblemDefinitionError(
            f"w_lb[{problem.disturbances[i].name}] = {problem.w_lb[i]} > "
            f"w_ub[{problem.disturbances[i].name}] = {problem.w_ub[i]}; expected w_lb <= w_ub."
        )
    profiles = {}
    for key, value in dict(problem.profiles).items():
        if key == "nominal":
            raise ProblemDefinitionError(
                "profiles may not redefine 'nominal'; it is always d_nominal."
            )
        profiles[key] = problem._check_profile(f"profiles[{key!r}]", value)
    object.__setattr__(problem, "profiles", MappingProxyType(profiles))
    object.__setattr__(problem, "constants", MappingProxyType(
        {str(k): float(v) for k, v in dict(problem.constants).items()}))
    object.__setattr__(problem, "path_names", tuple(problem.path_names))
    if bool(problem.algebraic) != (problem.alg is not None):
        raise ProblemDefinitionError(
            "algebraic and alg go together: a DAE declares its algebraic states and the "
            f"function of their residuals (got {len(problem.algebraic)} algebraic states and "
            f"alg={'a function' if problem.alg is not None else None}).")
    if bool(problem.terminal_rows) != (problem.terminal is not None):
        raise ProblemDefinitionError(
            "terminal and terminal_rows go together: the function psi(x_N, ...) and one "
            f"Signal (name, unit, bounds) per row (got {len(problem.terminal_rows)} rows).")
    from ccd.model.checks import check_functions
    check_functions(problem)


def checked_profile(problem: Problem, label: str, value: Any) -> np.ndarray:
    """Return a disturbance profile checked (read-only): ``Problem.check_profile``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemDefinitionError(
            f"{label} = {value!r:.80}; expected an array ({problem.n_steps}, {problem.n_d}) of "
            "numbers.") from exc
    if arr.shape != (problem.n_steps, problem.n_d):
        raise ProblemDefinitionError(
            f"{label} has shape {arr.shape}; expected ({problem.n_steps}, {problem.n_d}) "
            f"(n_steps, one column per disturbance: {', '.join(problem.names('disturbances'))}).")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        k, j = (int(i) for i in bad[0])
        raise ProblemDefinitionError(
            f"{label}[{k}, {problem.disturbances[j].name}] = {arr[k, j]}; expected finite "
            f"numbers (index ({k}, {j})).")
    out = np.argwhere((arr < problem.lb("disturbances")) | (arr > problem.ub("disturbances")))
    if out.size:
        k, j = (int(i) for i in out[0])
        sig = problem.disturbances[j]
        raise ProblemDefinitionError(
            f"{label}[{k}, {sig.name}] = {arr[k, j]} {sig.unit} lies outside the declared "
            f"range [{sig.lb}, {sig.ub}] of {sig.name}.")
    arr.setflags(write=False)
    return arr
