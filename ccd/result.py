"""Results of a co-design method and their HDF5 file format (docs/file-format.md).

A :class:`Result` holds plain numpy arrays with names and units, never CasADi objects, so that
it pickles, compares and round-trips through :meth:`Result.save` / :func:`load`.
"""

from __future__ import annotations

import contextlib
import enum
import json
import math
import os
import platform
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ccd.control.policy import AffineSchedule, OpenLoop, Policy, policy_from_arrays
from ccd.errors import CCDError, DesignFileError, MissingFileError, ProblemDefinitionError
from ccd.model.problem import Problem

__all__ = ["Status", "ProblemSummary", "Schedule", "Result", "load", "FORMAT", "FORMAT_VERSION",
           "core_stats", "CORE_STATS", "atomic_path", "write_text_atomic", "check_locked",
           "check_writable"]

FORMAT = "ccd-design"
FORMAT_VERSION = 2
READS = (1, 2)  # format versions load() reads


class Status(enum.Enum):
    """Outcome of a method."""

    SUCCESS = "success"              # converged (IPOPT optimal; NOMAD mesh converged, feasible)
    BUDGET = "budget"                # feasible design, evaluation/iteration budget spent
    INFEASIBLE = "infeasible"        # no feasible design found
    INTERRUPTED = "interrupted"      # Ctrl-C: best design found so far
    FAILED = "failed"                # solver error

    @property
    def ok(self) -> bool:
        """True when the result holds a feasible design."""
        return self in (Status.SUCCESS, Status.BUDGET, Status.INTERRUPTED)


_SUMMARY_ARRAYS = ("x_lb", "x_ub", "x0_lb", "x0_ub", "u_lb", "u_ub", "du_max", "w_lb", "w_ub",
                   "p_lb", "p_ub", "d_nominal")
_NAME_GROUPS = ("state", "input", "disturbance", "param")


@dataclass(frozen=True)
class ProblemSummary:
    """What a result file records of its problem: names, units, bounds, nominal profile."""

    name: str
    options: dict
    dt: float
    n_steps: int
    constants: dict
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    param_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    disturbance_units: tuple[str, ...]
    param_units: tuple[str, ...]
    path_names: tuple[str, ...]
    x_lb: np.ndarray
    x_ub: np.ndarray
    x0_lb: np.ndarray
    x0_ub: np.ndarray
    u_lb: np.ndarray
    u_ub: np.ndarray
    du_max: np.ndarray
    w_lb: np.ndarray
    w_ub: np.ndarray
    p_lb: np.ndarray
    p_ub: np.ndarray
    d_nominal: np.ndarray
    source: str = ""
    d_lb: np.ndarray | None = None       # declared ranges of the disturbances (None: not stored)
    d_ub: np.ndarray | None = None
    profiles: dict | None = None         # named profiles (n_steps, n_d) (None: not stored)
    algebraic_names: tuple[str, ...] | None = None   # a DAE's algebraic states (None: not stored)
    algebraic_units: tuple[str, ...] | None = None
    z_lb: np.ndarray | None = None
    z_ub: np.ndarray | None = None
    terminal_names: tuple[str, ...] | None = None    # terminal rows (None: not stored)
    terminal_units: tuple[str, ...] | None = None
    terminal_lb: np.ndarray | None = None
    terminal_ub: np.ndarray | None = None

    @classmethod
    def from_problem(cls, problem: Problem, options: dict | None = None) -> ProblemSummary:
        """Summarise a problem (``options``: the registry overrides that rebuild it)."""
        def units(sigs):
            return tuple(s.unit for s in sigs)
        return cls(
            name=problem.name, options=dict(options or {}), dt=problem.dt,
            n_steps=problem.n_steps, constants=dict(problem.constants),
            state_names=problem.names("states"), input_names=problem.names("inputs"),
            disturbance_names=problem.names("disturbances"), param_names=problem.names("params"),
            state_units=units(problem.states), input_units=units(problem.inputs),
            disturbance_units=units(problem.disturbances), param_units=units(problem.params),
            path_names=problem.path_names,
            x_lb=problem.lb("states"), x_ub=problem.ub("states"),
            x0_lb=problem.x0_lb, x0_ub=problem.x0_ub,
            u_lb=problem.lb("inputs"), u_ub=problem.ub("inputs"), du_max=problem.du_max,
            w_lb=np.array(problem.w_lb), w_ub=np.array(problem.w_ub),
            p_lb=problem.lb("params"), p_ub=problem.ub("params"),
            d_nominal=np.array(problem.d_nominal), source=problem.source,
            d_lb=problem.lb("disturbances"), d_ub=problem.ub("disturbances"),
            profiles={str(k): np.array(v, float) for k, v in problem.profiles.items()},
            **_rows(problem, "algebraic", "z"), **_rows(problem, "terminal_rows", "terminal"),
        )


def _rows(problem: Problem, group: str, key: str) -> dict:
    """Names, units and bounds of a problem's algebraic states or terminal rows."""
    sigs = tuple(getattr(problem, group, ()))
    prefix = "algebraic" if key == "z" else key
    return {f"{prefix}_names": tuple(x.name for x in sigs),
            f"{prefix}_units": tuple(x.unit for x in sigs),
            f"{key}_lb": np.array([x.lb for x in sigs], float),
            f"{key}_ub": np.array([x.ub for x in sigs], float)}


Schedule = AffineSchedule  # the name of earlier versions


@dataclass(frozen=True)
class Result:
    """Outcome of ``ccd.solve``.

    Attributes
    ----------
    method : str
        ``"olccd"`` or ``"rccd"`` (or a registered method).
    status : Status
    message : str
    objective : float
        J(p*, x0*) (for the dual tank: M_sys in kg).
    p, x0, u0 : ndarray
        Design parameters, initial state and the input before the first step.
    t, x, u, d : ndarray
        Trajectory the design was computed for: t (n_steps+1), x (n_steps+1, n_x),
        u (n_steps, n_u), d (n_steps, n_d).
    problem : ProblemSummary
    policy : Policy or None
        What the design runs online (``ccd.control.policy``): an affine schedule (rCCD) or the
        open-loop input sequence (OL CCD); None when the method found no deployable design.
    stats : dict
        Solver statistics (JSON-serialisable values); its core keys (:data:`CORE_STATS`) are
        the same for every method.
    provenance : dict
        Versions and time of creation.
    """

    method: str
    status: Status
    message: str
    objective: float
    p: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    d: np.ndarray
    problem: ProblemSummary
    policy: Policy | None = None
    stats: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    def check_fits(self, problem: Problem, option: str) -> None:
        """Check that p, x0 and u0 have the problem's sizes (a start or a fixed design).

        Raises
        ------
        ProblemDefinitionError
            Naming ``option``, the array and the sizes.
        """
        for what, arr, n in (("p", self.p, problem.n_p), ("x0", self.x0, problem.n_x),
                             ("u0", self.u0, problem.n_u)):
            if np.size(arr) != n:
                raise ProblemDefinitionError(
                    f"option {option}: the {self.method} result has {np.size(arr)} values of "
                    f"{what}; expected {n} for problem {problem.name!r}.")

    @property
    def schedule(self) -> AffineSchedule | None:
        """The affine schedule when the policy is one (rCCD), else None."""
        return self.policy if isinstance(self.policy, AffineSchedule) else None

    @property
    def design(self) -> dict[str, float]:
        """Design parameters by name."""
        return dict(zip(self.problem.param_names, map(float, self.p), strict=True))

    @property
    def initial_state(self) -> dict[str, float]:
        """Initial state by name."""
        return dict(zip(self.problem.state_names, map(float, self.x0), strict=True))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the result to an HDF5 file, whole or not at all.

        The file is written under a temporary name in the target folder and renamed into
        place, with the permissions the user's umask gives a new file; on any error (or an
        interruption) the temporary file is removed and the target is untouched.

        Raises
        ------
        ProblemDefinitionError
            If ``path`` is a folder.
        DesignFileError
            If the target is an HDF5 file held open by another writer (it is left alone).
        """
        path = Path(path)
        if path.is_dir():
            raise ProblemDefinitionError(f"save path {str(path)!r} is a folder; expected a file.")
        check_locked(path)
        with atomic_path(path, suffix=".tmp") as tmp, h5py.File(tmp, "w") as f:
            _write(f, self)
        return path


def check_writable(path: str | os.PathLike, option: str) -> None:
    """Raise ProblemDefinitionError unless a file can be written at ``path``, naming ``option``.

    Checked before any work, as saving will do it: the folder is created if needed and a
    temporary file is created in it and removed. An existing file is not touched.
    """
    path = Path(path)
    if path.is_dir():
        raise ProblemDefinitionError(f"{option} = {str(path)!r} is a folder; expected a file.")
    folder = path.parent
    for above in (folder, *folder.parents):  # the nearest existing ancestor must be a folder
        if above.exists():
            if not above.is_dir():
                raise ProblemDefinitionError(
                    f"{option} = {str(path)!r}: {str(above)!r} is a file, not a folder.")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=folder)
    except OSError as exc:
        raise ProblemDefinitionError(
            f"{option} = {str(path)!r}: cannot write a file in {str(folder)!r} "
            f"({exc.strerror or exc}).") from exc
    os.close(fd)
    os.unlink(tmp)


def _umask() -> int:
    """Return the process's umask (read without changing it where the platform allows)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    old = os.umask(0o022)  # elsewhere: read it by setting it, and put it back at once
    os.umask(old)
    return old


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    The file gets the permissions of a new file under the user's umask (0666 & ~umask), not
    the temporary file's 0600. On any exception, KeyboardInterrupt included, the temporary
    file is removed and ``path`` is untouched. The folder is created if needed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_locked(path: str | os.PathLike) -> None:
    """Raise DesignFileError if ``path`` is an HDF5 file another process holds open to write."""
    path = Path(path)
    if not path.is_file():
        return
    try:
        with h5py.File(path, "r"):
            pass
    except BlockingIOError as exc:
        raise DesignFileError(_locked_message(path)) from exc
    except OSError:  # not HDF5 (or unreadable): replacing it is the user's call
        pass


def _locked_message(path: Path) -> str:
    return (f"{str(path)!r} is locked by another writer (an HDF5 program has it open for "
            "writing); wait until it closes the file, or set HDF5_USE_FILE_LOCKING=FALSE to "
            "read it anyway.")


CORE_STATS = {
    "evaluations": "int: evaluations of the method's blackbox (rCCD) or IPOPT iterations",
    "t_total_s": "float: wall time of the solve (s)",
    "stop_reason": "str: the solver's or search's own words on why it stopped",
    "trace": "list of [evaluations, seconds, best objective]: each improvement",
    "options": "dict: the options as run (nested; defaults resolved)",
}


def core_stats(*, evaluations: int, t_total_s: float, stop_reason: str, trace: list,
               options: dict) -> dict:
    """Return the typed core of every result's stats (:data:`CORE_STATS`), checked."""
    out = {"evaluations": int(evaluations), "t_total_s": float(t_total_s),
           "stop_reason": str(stop_reason),
           "trace": [[int(t[0]), float(t[1]), float(t[2])] for t in trace],
           "options": dict(options)}
    return out


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write a text file whole or not at all (a temporary file, renamed into place)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def provenance() -> dict:
    """Versions of ccd and of the solvers, the Python version and the time."""
    from importlib.metadata import PackageNotFoundError, version

    import casadi
    import scipy

    from ccd import __version__
    try:
        nomad = version("PyNomadBBO")
    except PackageNotFoundError:
        nomad = "unavailable"
    import datetime as _dt
    return {
        "ccd_version": __version__, "casadi": casadi.__version__, "numpy": np.__version__,
        "scipy": scipy.__version__, "h5py": h5py.__version__, "nomad": nomad,
        "python": platform.python_version(),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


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


def results_equal(a: Result, b: Result) -> bool:
    """Field-by-field equality with arrays compared exactly (used by round-trip tests)."""
    for fld in fields(Result):
        va, vb = getattr(a, fld.name), getattr(b, fld.name)
        if not _equal(va, vb):
            return False
    return True


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    if isinstance(a, ProblemSummary | AffineSchedule | OpenLoop):
        return type(a) is type(b) and all(
            _equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return set(a) == set(b) and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b
