"""Results of a co-design method and their HDF5 file format (docs/file-format.md).

A :class:`Result` holds plain numpy arrays with names and units, never CasADi objects, so that
it pickles, compares and round-trips through :meth:`Result.save` / :func:`load`.
"""

from __future__ import annotations

import enum
import json
import os
import platform
import tempfile
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ccd.control.policy import AffineSchedule, OpenLoop, Policy, policy_from_arrays
from ccd.errors import CCDError, ProblemDefinitionError
from ccd.model.problem import Problem

__all__ = ["Status", "ProblemSummary", "Schedule", "Result", "load", "FORMAT", "FORMAT_VERSION",
           "core_stats", "CORE_STATS"]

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
        )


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
        place; on any error the temporary file is removed and the target is untouched.
        """
        path = Path(path)
        if path.is_dir():
            raise ProblemDefinitionError(f"save path {str(path)!r} is a folder; expected a file.")
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        try:
            with h5py.File(tmp, "w") as f:
                _write(f, self)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path


CORE_STATS = {
    "evaluations": "int: evaluations of the method's blackbox (rCCD) or IPOPT iterations",
    "t_total_s": "float: wall time of the solve (s)",
    "stop_reason": "str: the solver's or search's own words on why it stopped",
    "trace": "list of [evaluations, seconds, best objective]: each improvement",
    "options": "dict: the options as run (nested; defaults resolved)",
}


def core_stats(*, evaluations: int, t_total_s: float, stop_reason: str, trace: list,
               options: dict) -> dict:
    """The typed core of every result's stats (:data:`CORE_STATS`), checked."""
    out = {"evaluations": int(evaluations), "t_total_s": float(t_total_s),
           "stop_reason": str(stop_reason),
           "trace": [[int(t[0]), float(t[1]), float(t[2])] for t in trace],
           "options": dict(options)}
    return out


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write a text file whole or not at all (a temporary file, renamed into place)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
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

    Raises
    ------
    CCDError
        If the file is not a ccd design file, has an unsupported format version, or misses
        or garbles a field (the message names it).
    FileNotFoundError
        If the file does not exist.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such result file: {str(path)!r}")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise CCDError(f"{str(path)!r} is not an HDF5 file: {exc}") from exc
    with f:
        if f.attrs.get("format") != FORMAT:
            raise CCDError(
                f"{str(path)!r} has format {f.attrs.get('format')!r}; expected {FORMAT!r}."
            )
        try:
            version = int(f.attrs.get("format_version", -1))
        except (TypeError, ValueError):
            version = -1
        if version not in READS:
            raise CCDError(f"{str(path)!r} has format_version "
                           f"{f.attrs.get('format_version')!r}; this ccd reads {READS}.")
        try:
            return _read(f, version)
        except CCDError:
            raise
        except (KeyError, ValueError, TypeError, IndexError, json.JSONDecodeError) as exc:
            raise CCDError(f"{str(path)!r} is not a valid ccd design file: "
                           f"{type(exc).__name__}: {exc}") from exc


def _strings(values) -> tuple[str, ...]:
    return tuple(v.decode() if isinstance(v, bytes) else str(v) for v in values)


def _read(f: h5py.File, version: int) -> Result:
    g = f["problem"]
    strs = {f"{grp}_{kind}": _strings(g[f"{grp}_{kind}"][()])
            for grp in _NAME_GROUPS for kind in ("names", "units")}
    const_names = _strings(g.attrs["constants"])
    summary = ProblemSummary(
        name=str(f.attrs["problem"]), options=json.loads(g.attrs["options_json"]),
        dt=float(g.attrs["dt"]), n_steps=int(g.attrs["n_steps"]),
        constants={k: float(g.attrs[k]) for k in const_names},
        path_names=_strings(g["path_names"][()]),
        **strs, **{k: g[k][()] for k in _SUMMARY_ARRAYS},
        source=str(g.attrs.get("source", "")),
    )
    method = str(f.attrs["method"])
    traj = {k: f["trajectory"][k][()] for k in ("t", "x", "u", "d")}
    policy = None
    if version >= 2:
        if "policy" in f:
            g = f["policy"]
            policy = policy_from_arrays(str(g.attrs["kind"]), {k: g[k][()] for k in g})
    elif "schedule" in f:  # version 1: an rCCD schedule, or an open-loop OL CCD design
        policy = AffineSchedule(**{k: f["schedule"][k][()] for k in AffineSchedule.FIELDS})
    elif method == "olccd":
        policy = OpenLoop(np.asarray(traj["u"], float))
    return Result(
        method=method, status=Status(str(f.attrs["status"])),
        message=str(f.attrs["message"]), objective=float(f.attrs["objective"]),
        **{k: f["design"][k][()] for k in ("p", "x0", "u0")}, **traj,
        problem=summary, policy=policy,
        stats=json.loads(f.attrs["stats_json"]),
        provenance=json.loads(f.attrs["provenance_json"]),
    )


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
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b
