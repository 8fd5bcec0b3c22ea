"""The HDF5 file format of a :class:`~ccd.result.Result` (docs/file-format.md).

:func:`_write` fills an open HDF5 file with a result (:meth:`ccd.result.Result.save` writes
it whole or not at all); :func:`load` reads one back, checking every field as it is read
(:class:`_Reader` names the field in each of its errors).
"""

from __future__ import annotations

import enum
import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np

from ccd.control.policy import AffineSchedule, OpenLoop, policy_from_arrays
from ccd.errors import CCDError, DesignFileError, MissingFileError
from ccd.files import _locked_message

if TYPE_CHECKING:
    from ccd.result import Result

__all__ = ["load", "FORMAT", "FORMAT_VERSION"]

FORMAT = "ccd-design"
FORMAT_VERSION = 2
READS = (1, 2)  # format versions load() reads

_SUMMARY_ARRAYS = ("x_lb", "x_ub", "x0_lb", "x0_ub", "u_lb", "u_ub", "du_max", "w_lb", "w_ub",
                   "p_lb", "p_ub", "d_nominal")
_NAME_GROUPS = ("state", "input", "disturbance", "param")


def _str_array(values) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=h5py.string_dtype())


def _write(f: h5py.File, r: Result) -> None:
    from ccd import __version__
    f.attrs.update({
        "format": FORMAT, "format_version": FORMAT_VERSION, "method": r.method,
        "problem": r.problem.name, "objective": float(r.objective), "status": r.status.value,
        "message": r.message, "ccd_version": __version__,
        "stats_json": json.dumps(r.stats, default=_json_default),
        "options_json": json.dumps(r.stats.get("options", {}), default=_json_default),
        "provenance_json": json.dumps(r.provenance, default=_json_default),
    })
    s = r.problem
    g = f.create_group("problem")
    g.attrs.update({"dt": s.dt, "n_steps": s.n_steps, "options_json": json.dumps(s.options),
                    "source": s.source})
    for key, value in s.constants.items():
        g.attrs[key] = value
    g.attrs["constants"] = _str_array(s.constants)
    for grp in _NAME_GROUPS:
        g.create_dataset(f"{grp}_names", data=_str_array(getattr(s, f"{grp}_names")))
        g.create_dataset(f"{grp}_units", data=_str_array(getattr(s, f"{grp}_units")))
    g.create_dataset("path_names", data=_str_array(s.path_names))
    for key in _SUMMARY_ARRAYS:
        g.create_dataset(key, data=np.asarray(getattr(s, key), float))
    for key in ("d_lb", "d_ub"):
        if getattr(s, key) is not None:
            g.create_dataset(key, data=np.asarray(getattr(s, key), float))
    for key in ("algebraic", "terminal"):
        if getattr(s, f"{key}_names") is not None:
            g.create_dataset(f"{key}_names", data=_str_array(getattr(s, f"{key}_names")))
            g.create_dataset(f"{key}_units", data=_str_array(getattr(s, f"{key}_units")))
    for key in ("z_lb", "z_ub", "terminal_lb", "terminal_ub"):
        if getattr(s, key) is not None:
            g.create_dataset(key, data=np.asarray(getattr(s, key), float))
    if s.profiles is not None:
        names = list(s.profiles)
        g.create_dataset("profile_names", data=_str_array(names))
        shape = (len(names), *np.shape(s.d_nominal))
        g.create_dataset("profiles", data=np.array(
            [np.asarray(s.profiles[n], float) for n in names]).reshape(shape))
    g = f.create_group("design")
    for key in ("p", "x0", "u0"):
        g.create_dataset(key, data=np.asarray(getattr(r, key), float))
    g = f.create_group("trajectory")
    for key in ("t", "x", "u", "d"):
        g.create_dataset(key, data=np.asarray(getattr(r, key), float))
    if r.policy is not None:
        g = f.create_group("policy")
        g.attrs["kind"] = r.policy.kind
        for key, value in r.policy.arrays().items():
            g.create_dataset(key, data=value)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, enum.Enum):
        return obj.value
    return str(obj)


def load(path: str | os.PathLike) -> Result:
    """Read a result written by :meth:`Result.save` (format versions 1 and 2).

    Every field is checked as it is read: its presence, its type, its shape against the
    names the file declares, and finiteness where a design needs it. Loading does not rebuild
    the problem (a file whose plant cannot be found still loads, shows and plots):
    ``ccd.rebuild.problem_for`` does, and checks it against what the file stores.

    Raises
    ------
    MissingFileError
        If the file does not exist (also a FileNotFoundError).
    DesignFileError
        If the file is not a ccd design file, has an unsupported format version, misses or
        garbles a field (the message names it), or is locked by another writer.
    """
    path = Path(path)
    if not path.exists():
        raise MissingFileError(f"no such result file: {str(path)!r}")
    if path.is_dir():
        raise DesignFileError(f"{str(path)!r} is a folder; expected a ccd design file.")
    try:
        f = h5py.File(path, "r")
    except BlockingIOError as exc:
        raise DesignFileError(_locked_message(path)) from exc
    except PermissionError as exc:
        raise DesignFileError(f"{str(path)!r} cannot be read: permission denied.") from exc
    except OSError as exc:
        raise DesignFileError(f"{str(path)!r} is not an HDF5 file: "
                              f"{str(exc).splitlines()[0] if str(exc) else exc!r}") from exc
    with f:
        reader = _Reader(f, path)
        fmt = reader.attr(f, "format", "str", where="format")
        if fmt != FORMAT:
            raise DesignFileError(f"{str(path)!r} has format {fmt!r}; expected {FORMAT!r}.")
        raw = f.attrs.get("format_version", None)
        try:
            version = int(raw) if not isinstance(raw, bool | np.bool_) and float(raw) == int(
                raw) else -1
        except (TypeError, ValueError, OverflowError):
            version = -1
        if version not in READS:
            raise DesignFileError(f"{str(path)!r} has format_version {_show(raw)}; this ccd "
                                  f"reads {READS}.")
        try:
            return reader.result(version)
        except CCDError:
            raise
        except Exception as exc:  # whatever a damaged file makes h5py or numpy raise
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise DesignFileError(f"{str(path)!r}: field {reader.where} cannot be read: "
                                  f"{type(exc).__name__}: {first}") from exc


def _show(value) -> str:
    """Return a value as a message shows it (numpy scalars as plain numbers)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bytes):
        value = value.decode(errors="replace")
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _strings(values) -> tuple[str, ...]:
    return tuple(v.decode() if isinstance(v, bytes) else str(v) for v in values)


class _Reader:
    """Reads and checks one design file's fields, naming each in its errors."""

    def __init__(self, f: h5py.File, path: Path) -> None:
        self.f, self.path, self.where = f, path, "/"

    def fail(self, what: str, expected: str) -> DesignFileError:
        return DesignFileError(f"{str(self.path)!r}: {self.where} {what}; expected {expected}.")

    def attr(self, obj, name: str, kind: str, where: str | None = None, default=...):
        """Read an attribute as ``kind``: "str", "float", "int", "json" (a mapping) or "names"."""
        self.where = where or f"{obj.name.rstrip('/')}@{name}"
        if name not in obj.attrs:
            if default is not ...:
                return default
            raise DesignFileError(f"{str(self.path)!r}: attribute {self.where} is missing.")
        value = obj.attrs[name]
        if isinstance(value, np.ndarray) and kind != "names":
            if value.size != 1:
                raise self.fail(f"is an array of shape {value.shape}", f"one {kind}")
            value = value.reshape(-1)[0]
        if isinstance(value, bytes):
            value = value.decode(errors="replace")
        if kind == "str":
            if not isinstance(value, str | np.str_):
                raise self.fail(f"= {_show(value)}", "a string")
            return str(value)
        if kind in ("float", "int"):
            if isinstance(value, bool | np.bool_) or not isinstance(
                    value, int | float | np.integer | np.floating):
                raise self.fail(f"= {_show(value)}", "a number")
            if kind == "int":
                if not float(value).is_integer():
                    raise self.fail(f"= {_show(value)}", "an integer")
                return int(value)
            return float(value)
        if kind == "json":
            if not isinstance(value, str | np.str_):
                raise self.fail(f"= {_show(value)}", "a JSON text")
            try:
                out = json.loads(str(value))
            except json.JSONDecodeError as exc:
                raise self.fail(f"is not valid JSON ({exc.msg} at character {exc.pos})",
                                "a JSON object") from None
            if not isinstance(out, dict):
                raise self.fail(f"is JSON {type(out).__name__}", "a JSON object")
            return out
        if kind == "names":
            arr = np.atleast_1d(np.asarray(value))
            if arr.ndim != 1 or arr.dtype.kind not in "OSU":
                raise self.fail(f"= {_show(value)}", "a list of names")
            return _strings(arr)
        raise ValueError(kind)

    def node(self, key: str, kind=h5py.Dataset):
        parts = key.split("/")
        for i in range(1, len(parts) + 1):  # name the first missing group on the way
            self.where = "/" + "/".join(parts[:i])
            if self.where[1:] not in self.f:
                raise DesignFileError(f"{str(self.path)!r}: {self.where} is missing.")
            if i < len(parts) and not isinstance(self.f[self.where[1:]], h5py.Group):
                raise self.fail("is not a group", "a group")
        obj = self.f[key]
        if not isinstance(obj, kind):
            expected = "a dataset" if kind is h5py.Dataset else "a group"
            raise self.fail(f"is a {type(obj).__name__}", expected)
        return obj

    def names(self, key: str) -> tuple[str, ...]:
        ds = self.node(key)
        if ds.dtype.kind not in "OSU" or ds.ndim != 1:
            raise self.fail(f"has dtype {ds.dtype} and shape {ds.shape}", "a list of strings")
        return _strings(ds[()])

    def array(self, key: str, shape: tuple, *, finite: bool = False, nan: bool = True):
        """Read a float array of a shape (``finite``: no NaN/inf; ``nan``: NaN allowed)."""
        ds = self.node(key)
        if ds.dtype.kind not in "fiub":
            raise self.fail(f"has dtype {ds.dtype}", "float64 numbers")
        if ds.shape != tuple(shape):
            raise self.fail(f"has shape {ds.shape}", f"shape {tuple(shape)}")
        arr = np.asarray(ds[()], float)
        if finite and not np.all(np.isfinite(arr)):
            raise self.fail("holds a non-finite value", "finite numbers")
        if not nan and np.any(np.isnan(arr)):
            raise self.fail("holds NaN", "numbers (infinite bounds allowed, not NaN)")
        return arr

    def result(self, version: int) -> Result:
        from ccd.result import ProblemSummary, Result, Status  # the types (they save by _write)
        f = self.f
        g = self.node("problem", h5py.Group)
        strs = {f"{grp}_{kind}": self.names(f"problem/{grp}_{kind}")
                for grp in _NAME_GROUPS for kind in ("names", "units")}
        for grp in _NAME_GROUPS:
            if len(strs[f"{grp}_names"]) != len(strs[f"{grp}_units"]):
                self.where = f"/problem/{grp}_units"
                raise self.fail(f"has {len(strs[f'{grp}_units'])} units for "
                                f"{len(strs[f'{grp}_names'])} names", "one unit per name")
        n_x, n_u, n_d, n_p = (len(strs[f"{g_}_names"]) for g_ in _NAME_GROUPS)
        dt = self.attr(g, "dt", "float")
        if not (math.isfinite(dt) and dt > 0):
            raise self.fail(f"= {dt!r}", "a positive sample time (s)")
        n = self.attr(g, "n_steps", "int")
        if n < 1:
            raise self.fail(f"= {n!r}", "an int >= 1")
        const_names = self.attr(g, "constants", "names", default=())
        constants = {k: self.attr(g, k, "float") for k in const_names}
        shapes = {"x_lb": (n_x,), "x_ub": (n_x,), "x0_lb": (n_x,), "x0_ub": (n_x,),
                  "u_lb": (n_u,), "u_ub": (n_u,), "du_max": (n_u,), "w_lb": (n_d,),
                  "w_ub": (n_d,), "p_lb": (n_p,), "p_ub": (n_p,), "d_nominal": (n, n_d)}
        arrays = {k: self.array(f"problem/{k}", shapes[k], nan=False,
                                finite=k in ("w_lb", "w_ub", "d_nominal"))
                  for k in _SUMMARY_ARRAYS}
        extra: dict[str, Any] = {}
        for key in ("d_lb", "d_ub"):
            if key in g:
                extra[key] = self.array(f"problem/{key}", (n_d,), nan=False)
        for key, bound in (("algebraic", "z"), ("terminal", "terminal")):
            if f"{key}_names" in g:
                names = self.names(f"problem/{key}_names")
                extra[f"{key}_names"] = names
                extra[f"{key}_units"] = self.names(f"problem/{key}_units")
                if len(extra[f"{key}_units"]) != len(names):
                    raise self.fail(f"has {len(extra[f'{key}_units'])} units for {len(names)} "
                                    "names", "one unit per name")
                for side in ("lb", "ub"):
                    extra[f"{bound}_{side}"] = self.array(f"problem/{bound}_{side}",
                                                          (len(names),), nan=False)
        if "profile_names" in g:
            names = self.names("problem/profile_names")
            stack = self.array("problem/profiles", (len(names), n, n_d), finite=True)
            extra["profiles"] = dict(zip(names, stack, strict=True))
        summary = ProblemSummary(
            name=self.attr(f, "problem", "str"),
            options=self.attr(g, "options_json", "json", default={}),
            dt=dt, n_steps=n, constants=constants,
            path_names=self.names("problem/path_names"),
            **strs, **arrays, source=self.attr(g, "source", "str", default=""), **extra)
        method = self.attr(f, "method", "str")
        status_text = self.attr(f, "status", "str")
        try:
            status = Status(status_text)
        except ValueError:
            raise self.fail(f"= {status_text!r}", "one of " + ", ".join(
                repr(s.value) for s in Status)) from None
        design = {k: self.array(f"design/{k}", (size,), finite=True)
                  for k, size in (("p", n_p), ("x0", n_x), ("u0", n_u))}
        traj = {"t": self.array("trajectory/t", (n + 1,), finite=True),
                "x": self.array("trajectory/x", (n + 1, n_x)),
                "u": self.array("trajectory/u", (n, n_u)),
                "d": self.array("trajectory/d", (n, n_d), finite=True)}
        policy = self.policy(version, method, status, n, n_x, n_u, traj)
        return Result(
            method=method, status=status, message=self.attr(f, "message", "str"),
            objective=self.attr(f, "objective", "float"), **design, **traj,
            problem=summary, policy=policy,
            stats=self.attr(f, "stats_json", "json"),
            provenance=self.attr(f, "provenance_json", "json", default={}),
        )

    def policy(self, version, method, status, n, n_x, n_u, traj):
        from ccd.result import Status
        shapes = {"c": (n, n_u), "K": (n, n_u, n_x), "x_e": (n, n_x), "u_e": (n, n_u),
                  "u": (n, n_u)}
        group = "policy" if version >= 2 else "schedule"
        if group in self.f:
            g = self.node(group, h5py.Group)
            kind = self.attr(g, "kind", "str") if version >= 2 else AffineSchedule.kind
            from ccd.control.policy import POLICY_KINDS
            if kind not in POLICY_KINDS:
                from ccd.errors import unknown_name
                raise unknown_name(f"policy kind in {str(self.path)!r}:", kind, POLICY_KINDS)
            arrays = {}
            for key in POLICY_KINDS[kind].FIELDS:  # a registered kind's own arrays: any shape
                shape = shapes[key] if key in shapes else self.node(f"{group}/{key}").shape
                arrays[key] = self.array(f"{group}/{key}", shape, finite=True)
            return policy_from_arrays(kind, arrays)
        if version == 1 and method == "olccd":  # version 1: the OL design's own inputs
            self.where = "/trajectory/u"
            if not np.all(np.isfinite(traj["u"])):
                raise self.fail("holds a non-finite value", "the finite inputs of an OL CCD "
                                "design (version 1 deploys them)")
            return OpenLoop(np.asarray(traj["u"], float))
        if status in (Status.SUCCESS, Status.BUDGET):
            self.where = f"/{group}"
            raise self.fail(f"is missing but the status is {status.value!r}",
                            "the policy a feasible design deploys (never a silent fallback)")
        return None

