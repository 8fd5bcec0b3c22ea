"""One options mechanism: nested frozen dataclasses, each checked before any work starts.

Every option of every method, inner controller, outer search and discretisation is a field of
a frozen dataclass deriving from :class:`Options`. Its default is defined once, there. Fields
are checked on construction against their type annotation (``int`` is not ``bool``, ``float``
is finite, ``Literal`` choices, mappings of names to numbers, tuples of strings) and against
the range given with :func:`option`; a class adds cross-field checks in ``check()``.

Options reach the code through one path: ``ccd.solve(problem, method, **options)`` and the
CLI's ``-o NAME=VALUE`` both call :func:`build`, which accepts

- plain names (``max_evals=500``), resolved through the class's ``ALIASES`` to their nested
  place (``search.max_evals``), so the flat names of earlier versions keep working;
- dotted names (``controller.horizon=12``) into nested option groups;
- for a group that selects a part (an inner controller, a search), a registered name
  (``controller="rmpc"``), a mapping (``controller={"kind": "rmpc", "horizon": 12}``) or an
  options instance.

An unknown or misspelt name is an :class:`~ccd.errors.UnknownNameError` that lists the known
names and suggests the nearest one.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from ccd.errors import ProblemDefinitionError, UnknownNameError, unknown_name

__all__ = ["Options", "option", "build", "as_dict", "option_names", "PartRegistry",
           "check_number"]


def option(default: Any = dataclasses.MISSING, *, lo: float | None = None,
           hi: float | None = None, lo_open: bool = False, default_factory=None) -> Any:
    """Declare an option field with a range (``lo <= value <= hi``; ``lo_open``: ``lo < v``).

    Parameters
    ----------
    default : object
        The default (defined here and nowhere else).
    lo, hi : float, optional
        Inclusive bounds on a number (``lo`` exclusive with ``lo_open``).
    default_factory : callable, optional
        For mutable or composite defaults (as in :func:`dataclasses.field`).
    """
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open}
    if default_factory is not None:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Options:
    """Base of every options dataclass (see the module docstring)."""

    ALIASES: ClassVar[dict[str, str]] = {}

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            checked = _check(f.name, value, hints[f.name], f.metadata)
            if checked is not value:
                object.__setattr__(self, f.name, checked)
        self.check()

    def check(self) -> None:
        """Cross-field checks (override); raise ProblemDefinitionError naming the field."""

    @classmethod
    def of(cls, **values: Any):
        """Build from plain, aliased or dotted names (:func:`build`)."""
        return build(cls, values)


def _label(name: str, value: Any, expected: str) -> ProblemDefinitionError:
    end = "" if expected.endswith(("?", ".")) else "."
    return ProblemDefinitionError(f"option {name} = {value!r}; expected {expected}{end}")


def _number(name: str, value: Any, kind: type, meta: Mapping) -> Any:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _label(name, value, "an int" if kind is int else "a number")
    if kind is int:
        if isinstance(value, float | np.floating):
            if not float(value).is_integer():
                raise _label(name, value, "an int")
        value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise _label(name, value, "a finite number")
    lo, hi = meta.get("lo"), meta.get("hi")
    what = "an int" if kind is int else "a number"
    if lo is not None and (value < lo or (meta.get("lo_open") and value <= lo)):
        raise _label(name, value, f"{what} {'>' if meta.get('lo_open') else '>='} {lo:.12g}")
    if hi is not None and value > hi:
        raise _label(name, value, f"{what} <= {hi:.12g}")
    return value


def check_number(name: str, value: Any, kind: type = float, *, lo: float | None = None,
                 hi: float | None = None, lo_open: bool = False) -> Any:
    """Check one number as an option field is checked (for arguments outside options).

    Parameters
    ----------
    name : str
        How the value is named in the message (``"n"``, ``"threshold"``).
    value : object
        The value received.
    kind : {int, float}
        ``int`` (a bool is not an int; a float with an integer value is accepted) or
        ``float`` (finite).
    lo, hi, lo_open
        Inclusive bounds (``lo`` exclusive with ``lo_open``).

    Returns
    -------
    int or float
        The value, converted.

    Raises
    ------
    ProblemDefinitionError
        ``"<name> = <value>; expected ..."``.
    """
    try:
        return _number(name, value, kind, {"lo": lo, "hi": hi, "lo_open": lo_open})
    except ProblemDefinitionError as exc:
        raise ProblemDefinitionError(str(exc).removeprefix("option ")) from None


def _check(name: str, value: Any, hint: Any, meta: Mapping) -> Any:
    """Check ``value`` against a type annotation; return it (converted where harmless)."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _check(name, value, arg, meta)
            except ProblemDefinitionError as exc:
                errors.append(exc)
        raise errors[0] if len(errors) == 1 else _label(
            name, value, " or ".join(_describe(a) for a in args))
    if origin is Literal:
        if value not in args or isinstance(value, bool) != any(isinstance(a, bool) for a in args):
            close = difflib.get_close_matches(str(value), [str(a) for a in args], n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise _label(name, value, "one of " + ", ".join(repr(a) for a in args) + "." + hint)
        return value
    if hint is bool:
        if not isinstance(value, bool | np.bool_):
            raise _label(name, value, "true or false")
        return bool(value)
    if hint in (int, float):
        return _number(name, value, hint, meta)
    if hint is str:
        if not isinstance(value, str):
            raise _label(name, value, "a string")
        return value
    if origin in (tuple,):
        if isinstance(value, str) or not isinstance(value, list | tuple | np.ndarray):
            raise _label(name, value, "a list of " + _describe(args[0]) + "s")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_check(f"{name}[{i}]", v, args[0], meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise _label(name, value, f"{len(args)} values")
        return tuple(_check(f"{name}[{i}]", v, a, meta)
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (Mapping, dict, typing.Mapping) or hint in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise _label(name, value, "a mapping of names to values")
        key_t, val_t = args if args else (str, Any)
        return {_check(f"{name} key", k, key_t, {}): _check(f"{name}[{k!r}]", v, val_t, meta)
                for k, v in value.items()}
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if not isinstance(value, hint):
            raise _label(name, value, f"{hint.__name__} options")
        return value
    if isinstance(hint, type) and not isinstance(value, hint):
        raise _label(name, value, _describe(hint))
    return value


def _describe(hint: Any) -> str:
    if typing.get_origin(hint) is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(hint))
    return getattr(hint, "__name__", str(hint))


class PartRegistry:
    """Registered parts of one kind (inner controllers, searches): name -> (factory, options).

    Parameters
    ----------
    kind : str
        What the parts are ("inner controller", "search"), for messages.
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._parts: dict[str, tuple[Callable[..., Any], type]] = {}

    def register(self, name: str, factory: Callable[..., Any], options: type, *,
                 replace: bool = False) -> None:
        """Register ``factory`` under ``name`` with its options dataclass.

        ``options`` is a subclass of :class:`Options`; registering a taken name is an error
        unless ``replace``.
        """
        if not isinstance(name, str) or not name.isidentifier():
            raise ProblemDefinitionError(f"{self.kind} name {name!r} is not an identifier.")
        if not (isinstance(options, type) and issubclass(options, Options)):
            raise ProblemDefinitionError(
                f"{self.kind} {name!r}: options must be a subclass of ccd.options.Options.")
        old = self._parts.get(name)
        if old is not None and not replace and old != (factory, options):
            raise ProblemDefinitionError(
                f"{self.kind} {name!r} is already registered; pass replace=True to override it.")
        self._parts[name] = (factory, options)

    def names(self) -> tuple[str, ...]:
        """Return the registered names, sorted."""
        return tuple(sorted(self._parts))

    def factory(self, name: str) -> Callable[..., Any]:
        """Return the factory registered under ``name``."""
        return self._lookup(name)[0]

    def options(self, name: str) -> type:
        """Return the options class registered under ``name``."""
        return self._lookup(name)[1]

    def name_of(self, options: Options) -> str:
        """Return the registered name whose options class ``options`` is an instance of."""
        for name, (_, cls) in self._parts.items():
            if type(options) is cls:
                return name
        raise ProblemDefinitionError(
            f"{type(options).__name__} is not the options class of a registered {self.kind}; "
            f"known: {', '.join(self.names())}.")

    def _lookup(self, name: str):
        if name not in self._parts:
            raise unknown_name(self.kind, name, self._parts)
        return self._parts[name]


def _part_registry(cls: type, name: str) -> PartRegistry | None:
    return getattr(cls, "PARTS", {}).get(name)


def option_names(cls: type, prefix: str = "") -> list[str]:
    """Every dotted option name of ``cls`` (nested groups expanded), for messages and docs."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        out.append(prefix + f.name)
        hint = hints[f.name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            out += option_names(_default_of(cls, f.name).__class__, prefix + f.name + ".")
    return out


def _default_of(cls: type, name: str) -> Any:
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()


def build(cls: type, values: Mapping[str, Any], base: Any = None, prefix: str = "") -> Any:
    """Build ``cls`` options from plain, aliased and dotted names (module docstring).

    Parameters
    ----------
    cls : type
        An :class:`Options` subclass.
    values : mapping
        Option name -> value.
    base : Options, optional
        Start from these options instead of the defaults.

    Raises
    ------
    UnknownNameError
        For an unknown name (with the nearest known one).
    ProblemDefinitionError
        For a value of the wrong type or out of range.
    """
    base = base if base is not None else None
    values = dict(values)
    for alias, target in cls.ALIASES.items():
        if alias in values:
            if target in values:
                raise ProblemDefinitionError(
                    f"option {prefix}{alias} and {prefix}{target} name the same option; "
                    "give one of them.")
            values[target] = values.pop(alias)
    names = {f.name for f in dataclasses.fields(cls)}
    direct: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in values.items():
        head, _, rest = str(key).partition(".")
        if head not in names:
            known = option_names(cls) + list(cls.ALIASES)
            raise unknown_name("option", prefix + str(key), [prefix + k for k in known])
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            direct[head] = value
    hints = typing.get_type_hints(cls)
    for head in {*nested, *(h for h in direct if _is_group(hints[h]))}:
        current = getattr(base, head) if base is not None else _default_of(cls, head)
        direct[head] = _group(cls, head, direct.get(head, current), nested.get(head, {}),
                              current, prefix + head + ".")
    try:
        return dataclasses.replace(base, **direct) if base is not None else cls(**direct)
    except (ProblemDefinitionError, UnknownNameError) as exc:  # name it from the top
        if prefix and str(exc).startswith("option "):
            raise type(exc)("option " + prefix + str(exc)[7:]) from None
        raise


def _is_group(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _group(cls: type, head: str, value: Any, dotted: dict, current: Any, prefix: str) -> Any:
    """Resolve one nested group from a name, a mapping or an instance, then dotted fields."""
    parts = _part_registry(cls, head)
    if isinstance(value, str):
        if parts is None:
            raise ProblemDefinitionError(
                f"option {prefix[:-1]} = {value!r}; expected a mapping of its fields.")
        value = parts.options(value)()
    elif isinstance(value, Mapping):
        fields_ = dict(value)
        kind = fields_.pop("kind", None)
        if kind is not None:
            if parts is None:
                raise ProblemDefinitionError(f"option {prefix[:-1]} takes no 'kind'.")
            start = parts.options(kind)()
        else:
            start = current
        value = build(type(start), fields_, base=start, prefix=prefix)
    elif not isinstance(value, Options):
        raise ProblemDefinitionError(
            f"option {prefix[:-1]} = {value!r}; expected a name, a mapping or an options object.")
    if dotted:
        value = build(type(value), dotted, base=value, prefix=prefix)
    return value


def as_dict(options: Options) -> dict:
    """JSON-ready nested dict of options (groups that select a part carry their ``kind``)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(options):
        value = getattr(options, f.name)
        parts = _part_registry(type(options), f.name)
        if isinstance(value, Options):
            sub = as_dict(value)
            if parts is not None:
                sub = {"kind": parts.name_of(value), **sub}
            out[f.name] = sub
        elif isinstance(value, Mapping):
            out[f.name] = {str(k): _plain(v) for k, v in value.items()}
        else:
            out[f.name] = _plain(value)
    return out


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, int | float | str | bool) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    return repr(value) if not hasattr(value, "method") else f"<{type(value).__name__}>"
