"""Results of a co-design method (their HDF5 file format: ``ccd.result_file``).

A :class:`Result` holds plain numpy arrays with names and units, never CasADi objects, so that
it pickles, compares and round-trips through :meth:`Result.save` / :func:`load`.

The file format (:func:`load`, ``FORMAT``) is in ``ccd.result_file``, the atomic writes and the
checks before writing (:func:`atomic_path`, :func:`check_writable`, :func:`check_locked`) in
``ccd.files`` and the typed core of the stats (:data:`CORE_STATS`) in ``ccd.stats``; all of
them are importable from here too.
"""

from __future__ import annotations

import enum
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ccd.control.policy import AffineSchedule, OpenLoop, Policy
from ccd.errors import ProblemDefinitionError
from ccd.files import atomic_path, check_locked, check_writable, write_text_atomic
from ccd.model.problem import Problem
from ccd.result_file import FORMAT, FORMAT_VERSION, READS, _write, load  # noqa: F401
from ccd.stats import CORE_STATS, core_stats, provenance  # noqa: F401

__all__ = ["Status", "ProblemSummary", "Schedule", "Result", "load", "FORMAT", "FORMAT_VERSION",
           "core_stats", "CORE_STATS", "atomic_path", "write_text_atomic", "check_locked",
           "check_writable"]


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
