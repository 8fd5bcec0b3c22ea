"""The grid of a sweep (``ccd.sweep``): its keys, its variants and the names of its points.

A grid key is a problem override when it is a parameter of the problem's factory
(``problem.NAME`` forces it) and a method option otherwise; ``variants`` are named
method-and-options bundles; :func:`point_name` names each point's design file. Everything is
checked here before any run.
"""

from __future__ import annotations

import inspect
import json
import re
from collections.abc import Mapping, Sequence
from typing import Any

from ccd.errors import CCDError, ProblemDefinitionError, UnknownNameError

# options that belong to the sweep, not to a run (each run is one task and evaluates serially)
RUN_OWNED = ("workers", "executor", "checkpoint", "resume", "progress")
_NAME_OK = re.compile(r"[^A-Za-z0-9._=+-]")


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return format(value, ".12g")
    if isinstance(value, str):
        return value
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def point_name(point: Mapping[str, Any], template: str | None = None) -> str:
    """Return the file stem of a point: ``KEY=VALUE`` pairs joined by ``__`` (or ``template``).

    ``template`` is a ``str.format`` text over the point's values (dots in keys become
    underscores: ``"w{w_scale:g}_N{controller_horizon}"``; ``{variant}`` for the variant).
    Characters other than letters, digits and ``._=+-`` become ``_``.
    """
    if template is not None:
        values = {str(k).replace(".", "_"): v for k, v in point.items()}
        try:
            text = template.format(**values)
        except (KeyError, IndexError, ValueError) as exc:
            raise ProblemDefinitionError(
                f"name = {template!r} does not format the point {dict(point)} "
                f"({type(exc).__name__}: {exc}); expected fields among {sorted(values)}."
            ) from None
    else:
        parts = [_fmt(point["variant"])] if "variant" in point else []
        parts += [f"{k}={_fmt(v)}" for k, v in point.items() if k != "variant"]
        text = "__".join(parts) or "run"
    text = _NAME_OK.sub("_", text).strip(".") or "run"
    return text[:200]


def _factory_params(spec: str) -> tuple[set[str], bool]:
    from ccd import problems
    _, factory, _ = problems.resolve(spec)
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return set(), True
    return set(params), any(p.kind is p.VAR_KEYWORD for p in params.values())


def _is_option(method: str, key: str, value) -> bool:
    from ccd.methods import make_options
    try:
        make_options(method, **{key: value})
    except UnknownNameError:
        return False
    except CCDError:  # a known option with a value it refuses: checked per point below
        return True
    return True


def _grid(grid, spec: str, methods: dict[str, str]) -> list[tuple[str, str, list]]:
    """Return (key, kind "problem"/"option", values) per grid key, checked."""
    if grid is None:
        grid = {}
    if not isinstance(grid, Mapping):
        raise ProblemDefinitionError(f"grid = {grid!r}; expected a mapping KEY -> values.")
    params, accepts_any = _factory_params(spec)
    out = []
    for key, values in grid.items():
        if not isinstance(key, str) or not key:
            raise ProblemDefinitionError(f"grid key {key!r}; expected a name.")
        if isinstance(values, str | bytes) or not isinstance(values, Sequence):
            raise ProblemDefinitionError(
                f"grid {key} = {values!r}; expected a list of values (e.g. [0.5, 1, 2]).")
        values = list(values)
        if not values:
            raise ProblemDefinitionError(f"grid {key} = []; expected one value at least.")
        shown = [json.dumps(v, sort_keys=True, default=repr) for v in values]
        if len(set(shown)) != len(shown):
            raise ProblemDefinitionError(f"grid {key} = {values!r} repeats a value; expected "
                                         "each value once.")
        if key.startswith("problem."):
            name = key[len("problem."):]
            if name not in params and not accepts_any:
                raise ProblemDefinitionError(
                    f"grid key {key!r}: problem {spec!r} has no override {name!r}; expected "
                    f"one of {sorted(params)}.")
            out.append((name, "problem", values))
            continue
        as_option = {m: _is_option(m, key, values[0]) for m in set(methods.values())}
        is_param = key in params
        if is_param and any(as_option.values()):
            raise ProblemDefinitionError(
                f"grid key {key!r} is both an override of problem {spec!r} and an option of "
                f"{sorted(m for m, v in as_option.items() if v)}; write 'problem.{key}' for "
                "the override.")
        if is_param or (accepts_any and not any(as_option.values())):
            out.append((key, "problem", values))
            continue
        missing = sorted(m for m, v in as_option.items() if not v)
        if missing:
            raise UnknownNameError(
                f"grid key {key!r} is neither an override of problem {spec!r} (expected one "
                f"of {sorted(params)}) nor an option of method {', '.join(missing)}.")
        if key in RUN_OWNED:
            raise ProblemDefinitionError(
                f"grid key {key!r} belongs to the sweep, not to a run; expected a problem "
                "override or a method option.")
        out.append((key, "option", values))
    names = [k for k, _, _ in out]
    if len(set(names)) != len(names):
        raise ProblemDefinitionError(f"grid names the override or option of {names} twice; "
                                     "expected each once.")
    return out


def _variants(method: str, variants) -> dict[str, tuple[str, dict]]:
    """Label -> (method, options); one unnamed variant (label "") without ``variants``."""
    if variants is None:
        return {"": (method, {})}
    if not isinstance(variants, Mapping) or not variants:
        raise ProblemDefinitionError(
            f"variants = {variants!r}; expected a mapping LABEL -> {{'method': ..., options}}.")
    out = {}
    for label, spec in variants.items():
        if not isinstance(label, str) or not label or _NAME_OK.search(label):
            raise ProblemDefinitionError(
                f"variant label {label!r}; expected letters, digits and ._=+- only.")
        if not isinstance(spec, Mapping):
            raise ProblemDefinitionError(
                f"variant {label!r} = {spec!r}; expected a mapping of options (with 'method').")
        spec = dict(spec)
        out[label] = (spec.pop("method", method), spec)
    return out
