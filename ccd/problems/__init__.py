"""Registry of co-design problems, and the loading of user plants.

A problem module defines a factory ``make(**overrides) -> Problem``. ``get(spec, **overrides)``
builds a fresh, validated :class:`~ccd.model.problem.Problem` from any of:

- a registered name (``"dual_tank"``; ``register("my_plant", make)`` adds one);
- a file and the factory in it (``"path/to/plant.py:make"``; a relative path is resolved
  against the current directory);
- an importable module and the factory in it (``"package.module:make"``);
- the name of an entry point of the group ``ccd.problems`` declared by an installed package
  (entry point name = problem name, value = ``"module:factory"``), loaded on first use.

The problem records the resolved spec in ``Problem.source`` (the absolute path for a file), so
a saved design rebuilds its problem with ``get(source, **build_options)``. Adding a plant is one
file: see ``examples/new_plant.py`` and ``docs/adding-a-plant.md``.
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import importlib.util
import inspect
import os
import sys
from collections.abc import Callable
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from types import ModuleType

from ccd.errors import CCDError, ProblemDefinitionError, UnknownOptionError, unknown_name
from ccd.model.problem import Problem

__all__ = ["register", "get", "names", "describe", "resolve", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "ccd.problems"

_REGISTRY: dict[str, Callable[..., Problem]] = {}
# modules loaded from files, by absolute path: ((modification time, size), module)
_FILE_MODULES: dict[str, tuple[tuple[int, int], ModuleType]] = {}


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
    if not callable(factory):
        raise ProblemDefinitionError(
            f"problem {name!r}: factory {factory!r} is not callable; expected make(**overrides)."
        )
    _REGISTRY[name] = factory


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _entry_points() -> dict[str, list[EntryPoint]]:
    """Entry points of the group ``ccd.problems`` on the current ``sys.path``, by name."""
    found: dict[str, list[EntryPoint]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        same = found.setdefault(ep.name, [])
        if all(e.value != ep.value for e in same):
            same.append(ep)
    return found


def _attribute(module: ModuleType, attr: str, spec: str) -> Callable[..., Problem]:
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            defined = sorted(k for k, v in vars(module).items()
                             if inspect.isfunction(v) and not k.startswith("_")
                             and v.__module__ == module.__name__)
            listing = ", ".join(defined) or "none"
            raise ProblemDefinitionError(
                f"problem {spec!r}: {module.__name__} has no factory {attr!r}; "
                f"functions defined: {listing}."
            )
        obj = getattr(obj, part)
    if not callable(obj):
        raise ProblemDefinitionError(
            f"problem {spec!r}: {attr!r} is a {type(obj).__name__}, not a function; expected "
            "a factory make(**overrides) -> Problem."
        )
    return obj


def _split(spec: str) -> tuple[str, str]:
    target, _, attr = spec.rpartition(":")
    if not target or not attr:
        raise ProblemDefinitionError(
            f"problem {spec!r} is not 'FILE.py:FACTORY' or 'module:FACTORY'; expected e.g. "
            "'plant.py:make'."
        )
    return target, attr


def _is_file_spec(target: str) -> bool:
    return target.endswith(".py") or "/" in target or os.sep in target


def _load_file(path: str, spec: str) -> ModuleType:
    """Execute a plant file as a module (once per modification of the file)."""
    try:
        stat = os.stat(path)
    except FileNotFoundError:
        raise ProblemDefinitionError(
            f"problem {spec!r}: no such file {path!r}; expected a Python file defining a "
            "factory."
        ) from None
    stamp = (stat.st_mtime_ns, stat.st_size)
    cached = _FILE_MODULES.get(path)
    if cached is not None and cached[0] == stamp:
        return cached[1]
    digest = hashlib.sha1(path.encode()).hexdigest()[:10]
    stem = "".join(c if c.isalnum() else "_" for c in Path(path).stem)
    mod_name = f"_ccd_plant_{stem}_{digest}"
    module_spec = importlib.util.spec_from_file_location(mod_name, path)
    if module_spec is None or module_spec.loader is None:
        raise ProblemDefinitionError(
            f"problem {spec!r}: {path!r} cannot be loaded as Python; expected a .py file."
        )
    module = importlib.util.module_from_spec(module_spec)
    previous = sys.modules.get(mod_name)
    sys.modules[mod_name] = module  # dataclasses and pickling look modules up by name
    try:
        module_spec.loader.exec_module(module)
    except Exception as exc:
        if previous is None:
            sys.modules.pop(mod_name, None)
        else:
            sys.modules[mod_name] = previous
        raise ProblemDefinitionError(
            f"problem {spec!r}: loading {path} failed with {_first_line(exc)}"
        ) from exc
    _FILE_MODULES[path] = (stamp, module)
    return module


def _import(module_name: str, spec: str) -> ModuleType:
    try:
        return importlib.import_module(module_name)
    except Exception as exc:
        raise ProblemDefinitionError(
            f"problem {spec!r}: importing module {module_name!r} failed with {_first_line(exc)}"
        ) from exc


def resolve(spec: str) -> tuple[str, Callable[..., Problem], bool]:
    """Find the factory a problem spec names, without calling it.

    Parameters
    ----------
    spec : str
        A registered name, an entry-point name, ``"FILE.py:FACTORY"`` or ``"module:FACTORY"``.

    Returns
    -------
    source : str
        The resolved spec recorded in ``Problem.source`` (a file's absolute path).
    factory : callable
        The factory.
    user : bool
        True for a user plant (file, module or entry point), False for a registered name.

    Raises
    ------
    UnknownNameError
        For a plain name that is neither registered nor an entry point.
    ProblemDefinitionError
        For a missing or broken file or module, or a missing factory.
    """
    if not isinstance(spec, str) or not spec:
        raise ProblemDefinitionError(
            f"problem {spec!r}; expected a name, 'FILE.py:FACTORY' or 'module:FACTORY'."
        )
    if ":" not in spec:
        if spec in _REGISTRY:
            return spec, _REGISTRY[spec], False
        eps = _entry_points()
        if spec not in eps:
            if spec.endswith(".py"):
                raise ProblemDefinitionError(
                    f"problem {spec!r} names a file but no factory; expected '{spec}:make'."
                )
            raise unknown_name("problem", spec, set(_REGISTRY) | set(eps))
        declared = eps[spec]
        if len(declared) > 1:
            values = ", ".join(repr(e.value) for e in declared)
            raise ProblemDefinitionError(
                f"problem {spec!r} is declared by several entry points ({values}); expected one."
            )
        ep = declared[0]
        try:
            factory = ep.load()
        except Exception as exc:
            raise ProblemDefinitionError(
                f"problem {spec!r}: loading entry point {ep.value!r} failed with "
                f"{_first_line(exc)}"
            ) from exc
        if not callable(factory):
            raise ProblemDefinitionError(
                f"problem {spec!r}: entry point {ep.value!r} is a {type(factory).__name__}, "
                "not a function; expected a factory make(**overrides) -> Problem."
            )
        return spec, factory, True
    target, attr = _split(spec)
    if _is_file_spec(target):
        path = os.path.abspath(os.path.expanduser(target))
        source = f"{path}:{attr}"
        return source, _attribute(_load_file(path, spec), attr, spec), True
    return spec, _attribute(_import(target, spec), attr, spec), True


def get(spec: str, /, **overrides) -> Problem:
    """Build a problem from its name or its factory's location, with optional overrides.

    Parameters
    ----------
    spec : str
        A registered name (``"dual_tank"``), an entry-point name (group ``ccd.problems``), a
        file and factory (``"path/to/plant.py:make"``) or a module and factory
        (``"package.module:make"``).
    **overrides
        Keyword arguments of the factory.

    Returns
    -------
    Problem
        With ``build_options`` = the overrides and ``source`` = the resolved spec.

    Raises
    ------
    UnknownNameError
        If a plain name is not known (the message lists known names, suggests the nearest).
    ProblemDefinitionError
        If a user plant's file or module cannot be loaded, has no such factory, or the factory
        fails or does not return a Problem.
    UnknownOptionError
        If an override is not a parameter of the problem's factory (also a TypeError).
    """
    source, factory, user = resolve(spec)
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):  # builtins and C callables: let the call decide
        params = {}
    accepts_any = not params or any(p.kind is p.VAR_KEYWORD for p in params.values())
    for key in overrides:
        if key not in params and not accepts_any:
            close = difflib.get_close_matches(str(key), sorted(params), n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise UnknownOptionError(  # a TypeError too, like an unknown keyword
                f"problem {spec!r} has no override {key!r}; expected one of {sorted(params)}."
                f"{hint}"
            )
    if user:
        try:
            problem = factory(**overrides)
        except ProblemDefinitionError as exc:
            raise ProblemDefinitionError(f"problem {spec!r}: {exc}") from exc
        except Exception as exc:
            raise ProblemDefinitionError(
                f"problem {spec!r}: the factory failed with {_first_line(exc)}"
            ) from exc
    else:
        given = ", ".join(f"{k}={v!r}" for k, v in overrides.items()) or "no overrides"
        try:
            problem = factory(**overrides)
        except ProblemDefinitionError as exc:
            if not overrides:
                raise
            raise ProblemDefinitionError(f"problem {spec!r} with {given}: {exc}") from exc
        except CCDError:
            raise
        except Exception as exc:  # e.g. ZeroDivisionError from dt=0: name the overrides
            raise ProblemDefinitionError(
                f"problem {spec!r} with {given}: the factory failed with {_first_line(exc)}; "
                "check the overrides' values."
            ) from exc
    if not isinstance(problem, Problem):
        raise ProblemDefinitionError(
            f"problem {spec!r}: the factory returned a {type(problem).__name__}; expected a "
            "ccd Problem."
        )
    return problem.replace(build_options=dict(overrides), source=source)


def names() -> tuple[str, ...]:
    """Names of the registered problems and of the installed entry points, sorted."""
    return tuple(sorted(set(_REGISTRY) | set(_entry_points())))


def describe(name: str) -> str:
    """First line of a problem's description (builds the problem)."""
    problem = get(name)
    return problem.description.strip().splitlines()[0] if problem.description else ""


# Built-in problems register themselves on import.
from ccd.problems import cooling_loop as _cooling_loop  # noqa: E402, F401
from ccd.problems import dual_tank as _dual_tank  # noqa: E402, F401
from ccd.problems import quadruple_tank as _quadruple_tank  # noqa: E402, F401
from ccd.problems import quarter_car as _quarter_car  # noqa: E402, F401
