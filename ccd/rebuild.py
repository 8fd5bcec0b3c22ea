"""The problem a saved design was solved for: rebuilt, and checked against what its file stores.

A design file records its problem (``Result.problem``, a :class:`~ccd.result.ProblemSummary`):
where its factory lives (``source``), the overrides it was built with (``options``) and every
array a judgement depends on: names, units, bounds, the input rates, the uncertainty box W, the
nominal and the named profiles, dt and n_steps. :func:`problem_for` rebuilds the problem with
``ccd.problems.get(source, **options)`` and compares each of them; a design is never simulated
or certified against a problem other than its own without the user saying so:

- a mismatch is a :class:`~ccd.errors.ProblemMismatchError` naming the field, the stored and
  the rebuilt value (e.g. a design solved for ``problem.replace(w_lb=0.1 * w_lb, ...)``: the
  registry's W is not the design's);
- ``problem=`` given explicitly is used as it is (only its dimensions are checked against the
  design's arrays): the user's judgement against the user's problem;
- ``stored=True`` keeps the rebuilt dynamics and takes every array from the file (its bounds,
  W, profiles, dt), for a design whose problem was changed after it was built.

A file whose plant cannot be found still loads, shows and plots its stored trajectory
(:func:`ccd.load`, ``ccd show``, ``ccd plot`` without ``--profile``): only deploying it needs
the dynamics.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ccd.errors import CCDError, ProblemDefinitionError, ProblemMismatchError
from ccd.model.problem import Problem
from ccd.result import ProblemSummary, Result

__all__ = ["problem_for", "mismatches", "check_dimensions", "check_disturbance", "HOW_TO_OVERRIDE"]

HOW_TO_OVERRIDE = ("pass the problem explicitly (problem=..., CLI --problem/--set) or use the "
                   "file's arrays (stored=True, CLI --stored)")

# Compared first (a different plant), then the sizes, then the arrays in declared order.
_FIRST = ("name", "state_names", "input_names", "disturbance_names", "param_names",
          "algebraic_names", "terminal_names", "path_names", "state_units", "input_units",
          "disturbance_units", "param_units", "algebraic_units", "terminal_units", "n_steps",
          "dt", "constants")
_NOT_COMPARED = ("options", "source")  # how the problem is found, not what it is
_REL_TOL = 1e-12  # relative difference below which two stored numbers are one (float rounding)


def problem_for(result: Result, problem: Problem | None = None, *, stored: bool = False
                ) -> Problem:
    """Return the problem to judge ``result`` against (see the module docstring).

    Parameters
    ----------
    result : Result
        A design (loaded from a file or fresh from ``ccd.solve``).
    problem : Problem, optional
        Use this problem as it is (its dimensions are checked against the design's arrays).
    stored : bool
        Rebuild the dynamics and take every array from the file instead of checking them.

    Returns
    -------
    Problem

    Raises
    ------
    ProblemMismatchError
        If the rebuilt problem differs from the stored one (the message names the field), or
        ``problem`` has other dimensions than the design.
    ProblemDefinitionError
        If the problem cannot be rebuilt (its file or module moved, a problem built by hand).
    """
    if problem is not None:  # any object with the design's arrays (p, x0, u0, d, policy)
        if not isinstance(problem, Problem):
            raise ProblemDefinitionError(
                f"problem is a {type(problem).__name__}; expected a ccd Problem or None.")
        check_dimensions(result, problem)
        return problem
    if not isinstance(getattr(result, "problem", None), ProblemSummary):
        raise ProblemDefinitionError(
            f"result is a {type(result).__name__} without a stored problem; expected a ccd "
            "Result (ccd.load(path)) or problem=... given.")
    rebuilt = _rebuild(result.problem)
    if stored:
        rebuilt = _adopt(rebuilt, result.problem)
    found = mismatches(result.problem, ProblemSummary.from_problem(rebuilt))
    if found:
        s = result.problem
        how = (f"rebuilt from {s.source or s.name!r}"
               + (f" with {s.options}" if s.options else ""))
        others = (f" (and {len(found) - 1} more: {', '.join(k for k, _ in found[1:4])}"
                  f"{', ...' if len(found) > 4 else ''})" if len(found) > 1 else "")
        key, detail = found[0]
        if stored:
            raise ProblemMismatchError(
                f"the design's problem differs from {how} in {key}: {detail}{others}; the "
                "file's arrays cannot be taken over a different plant: pass the problem "
                "explicitly (problem=..., CLI --problem/--set).")
        raise ProblemMismatchError(
            f"the design's problem differs from the problem {how} in {key}: {detail}{others}; "
            f"{HOW_TO_OVERRIDE}.")
    check_dimensions(result, rebuilt)
    return rebuilt


def _rebuild(s: ProblemSummary) -> Problem:
    from ccd import problems
    spec = s.source or s.name
    try:
        return problems.get(spec, **dict(s.options))
    except CCDError as exc:
        hand = "" if s.source else " (no source stored: a problem built by hand?)"
        raise ProblemDefinitionError(
            f"the design's problem {s.name!r} cannot be rebuilt from {spec!r}{hand}: {exc} "
            "Pass problem=... (CLI --problem); the stored trajectory can still be shown and "
            "plotted (ccd show, ccd plot without --profile).") from exc
    except TypeError as exc:  # an override the factory no longer takes
        raise ProblemDefinitionError(
            f"the design's problem {s.name!r} cannot be rebuilt from {spec!r} with the stored "
            f"overrides {dict(s.options)}: {exc}") from exc


def _adopt(problem: Problem, s: ProblemSummary) -> Problem:
    """Return the rebuilt dynamics with every array of the file (names, units must agree)."""
    other = [k for k in ("state_names", "input_names", "disturbance_names", "param_names",
                        "state_units", "input_units", "disturbance_units", "param_units")
            if tuple(getattr(s, k)) != tuple(getattr(ProblemSummary.from_problem(problem), k))]
    if other:
        return problem  # reported by the comparison that follows, naming the field

    def signals(sigs, **arrays):
        return tuple(dataclasses.replace(sig, **{k: float(v[i]) for k, v in arrays.items()})
                     for i, sig in enumerate(sigs))
    changes = {
        "states": signals(problem.states, lb=s.x_lb, ub=s.x_ub, init_lb=s.x0_lb,
                          init_ub=s.x0_ub),
        "inputs": signals(problem.inputs, lb=s.u_lb, ub=s.u_ub, rate=s.du_max),
        "params": signals(problem.params, lb=s.p_lb, ub=s.p_ub),
        "w_lb": np.asarray(s.w_lb, float), "w_ub": np.asarray(s.w_ub, float),
        "d_nominal": np.asarray(s.d_nominal, float), "dt": float(s.dt),
        "n_steps": int(s.n_steps),
    }
    if s.d_lb is not None and s.d_ub is not None:
        changes["disturbances"] = signals(problem.disturbances, lb=s.d_lb, ub=s.d_ub)
    for group, names, lb, ub in (("algebraic", s.algebraic_names, s.z_lb, s.z_ub),
                                 ("terminal_rows", s.terminal_names, s.terminal_lb,
                                  s.terminal_ub)):
        sigs = tuple(getattr(problem, group, ()))
        if names is not None and tuple(x.name for x in sigs) == tuple(names) and sigs:
            changes[group] = signals(sigs, lb=lb, ub=ub)
    if s.profiles is not None:
        changes["profiles"] = {k: np.asarray(v, float) for k, v in s.profiles.items()}
    elif s.n_steps != problem.n_steps:
        changes["profiles"] = {}  # the rebuilt profiles have the other mission's length
    try:
        return problem.replace(**changes)
    except ProblemDefinitionError as exc:
        raise ProblemMismatchError(
            f"the file's arrays do not make a valid problem with the rebuilt dynamics: {exc}"
        ) from exc


def mismatches(stored: ProblemSummary, rebuilt: ProblemSummary) -> list[tuple[str, str]]:
    """Every field in which two problem summaries differ, as (field, what differs).

    Fields the stored summary does not hold (None: a file written before they were stored)
    are not compared; ``options`` and ``source`` say how the problem is found, not what it is.
    """
    names = [f.name for f in dataclasses.fields(ProblemSummary) if f.name not in _NOT_COMPARED]
    order = [k for k in _FIRST if k in names] + [k for k in names if k not in _FIRST]
    out = []
    for key in order:
        a, b = getattr(stored, key), getattr(rebuilt, key)
        if a is None:
            continue
        detail = _difference(key, a, b, stored)
        if detail:
            out.append((key, detail))
        if key in ("state_names", "input_names", "disturbance_names", "param_names",
                   "algebraic_names", "terminal_names", "n_steps") and detail:
            break  # a different plant or mission: the arrays cannot be compared
    return out


def _difference(key: str, a, b, s: ProblemSummary) -> str:
    if isinstance(a, dict) or isinstance(b, dict):
        a, b = dict(a or {}), dict(b or {})
        if set(a) != set(b):
            return f"stored names {sorted(a)}, rebuilt {sorted(b)}"
        for k in a:
            d = _difference(f"{key}[{k!r}]", a[k], b[k], s)
            if d:
                return f"[{k!r}] {d}"
        return ""
    if isinstance(a, str):
        return "" if a == b else f"stored {a!r}, rebuilt {b!r}"
    if isinstance(a, tuple | list) and all(isinstance(v, str) for v in a):
        same = isinstance(b, tuple | list) and tuple(a) == tuple(b)
        return "" if same else f"stored {_short(a)}, rebuilt {_short(tuple(b))}"
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return f"stored shape {a.shape}, rebuilt {b.shape}"
    with np.errstate(invalid="ignore"):  # inf - inf: equal infinities are caught by ==
        same = (a == b) | (np.abs(a - b) <= _REL_TOL * np.maximum(np.abs(a), np.abs(b)))
    if np.all(same):
        return ""
    if a.size <= 6:
        return f"stored {_short(a)}, rebuilt {_short(b)}"
    idx = tuple(int(i) for i in np.argwhere(~same)[0])
    label = ", ".join(str(i) for i in idx)
    if a.ndim == 2 and a.shape[1] == len(s.disturbance_names):
        label = f"{idx[0]}, {s.disturbance_names[idx[1]]}"
    return (f"{int(np.sum(~same))} of {a.size} values, first [{label}]: stored {a[idx]:.6g}, "
            f"rebuilt {b[idx]:.6g}")


def _short(v) -> str:
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, tuple | list) and all(isinstance(x, str) for x in v):
        return "(" + ", ".join(v) + ")"
    arr = np.asarray(v, float)
    if arr.ndim == 0:
        return f"{float(arr):.6g}"
    return "[" + ", ".join(f"{x:.6g}" for x in arr.ravel()) + "]"


def check_dimensions(result: Result, problem: Problem) -> None:
    """Raise ProblemMismatchError when a problem cannot run a design's arrays.

    The design's p, x0, u0 and its profile d must have the problem's sizes, and its policy
    must cover the problem's mission.
    """
    checks = (("design parameters (p)", np.size(result.p), problem.n_p, "params"),
              ("states (x0)", np.size(result.x0), problem.n_x, "states"),
              ("inputs (u0)", np.size(result.u0), problem.n_u, "inputs"),
              ("disturbances (d)", np.shape(result.d)[-1] if np.ndim(result.d) == 2 else -1,
               problem.n_d, "disturbances"),
              ("mission steps (d)", np.shape(result.d)[0] if np.ndim(result.d) else -1,
               problem.n_steps, None))
    for what, have, want, group in checks:
        if have != want:
            names = f" ({', '.join(problem.names(group))})" if group else ""
            raise ProblemMismatchError(
                f"the design has {have} {what}; the problem {problem.name!r} has "
                f"{want}{names}: it is another plant or mission.")
    policy = getattr(result, "policy", None)
    if policy is not None and getattr(policy, "n_steps", problem.n_steps) != problem.n_steps:
        raise ProblemMismatchError(
            f"the design's {policy.kind} policy covers {policy.n_steps} steps; the problem "
            f"{problem.name!r} has n_steps = {problem.n_steps}.")


def check_disturbance(problem: Problem, D, label: str = "disturbance") -> np.ndarray:
    """Return a disturbance profile as an array, checked against the problem.

    Its shape is (n_steps, n_d), its values finite and inside the disturbances' declared
    ranges (``Signal.lb``/``ub``: a heat load cannot be negative), as for the problem's own
    profiles.

    Raises
    ------
    ProblemDefinitionError
        Naming ``label``, the first offending entry (step and signal) and what was expected.
    """
    return np.array(problem.check_profile(label, D))
