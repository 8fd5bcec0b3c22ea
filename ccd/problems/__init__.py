"""Registry of co-design problems.

A problem module defines a factory ``make(**overrides) -> Problem`` and registers it::

    from ccd.problems import register
    register("my_plant", make)

``get(name, **overrides)`` builds a fresh, validated :class:`~ccd.model.problem.Problem`. Adding a
plant is one file: see ``examples/new_plant.py`` and ``docs/adding-a-plant.md``.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

from ccd.errors import ProblemDefinitionError, unknown_name
from ccd.model.problem import Problem

__all__ = ["register", "get", "names", "describe"]

_REGISTRY: dict[str, Callable[..., Problem]] = {}


def register(name: str, factory: Callable[..., Problem], *, replace: bool = False) -> None:
    """Register a problem factory under ``name``.

    Parameters
    ----------
    name : str
        Registry key (an identifier).
    factory : callable
        ``factory(**overrides) -> Problem``; keyword-only overrides with defaults.
    replace : bool
        Allow replacing an existing entry (default False: registering twice is an error).

    Raises
    ------
    ProblemDefinitionError
        If the name is taken (and ``replace`` is False) or is not an identifier.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ProblemDefinitionError(f"problem name {name!r} is not an identifier.")
    if name in _REGISTRY and not replace and _REGISTRY[name] is not factory:
        raise ProblemDefinitionError(
            f"problem {name!r} is already registered; pass replace=True to override it."
        )
    _REGISTRY[name] = factory


def get(name: str, **overrides) -> Problem:
    """Build the registered problem ``name`` with optional overrides.

    Raises
    ------
    UnknownNameError
        If ``name`` is not registered (the message lists known names, suggests the nearest).
    TypeError
        If an override is not a parameter of the problem's factory.
    """
    if name not in _REGISTRY:
        raise unknown_name("problem", name, _REGISTRY)
    factory = _REGISTRY[name]
    params = inspect.signature(factory).parameters
    accepts_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
    for key in overrides:
        if key not in params and not accepts_any:
            raise TypeError(
                f"problem {name!r} has no override {key!r}; expected one of {sorted(params)}."
            )
    problem = factory(**overrides)
    return problem.replace(build_options=dict(overrides), source=name)


def names() -> tuple[str, ...]:
    """Names of the registered problems, sorted."""
    return tuple(sorted(_REGISTRY))


def describe(name: str) -> str:
    """First line of a registered problem's description."""
    problem = get(name)
    return problem.description.strip().splitlines()[0] if problem.description else ""


# Built-in problems register themselves on import.
from ccd.problems import dual_tank as _dual_tank  # noqa: E402, F401
