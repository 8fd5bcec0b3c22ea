"""Problem description: named signals, bounds, profiles, a pure plant and the objective.

A :class:`Problem` says *what* is to be co-designed; it builds no solver object. Symbols
(used only in math code elsewhere): x states, z algebraic states, u inputs, d disturbances,
p design parameters, w the additive disturbance uncertainty with w_lb <= w <= w_ub (Nash,
Pangborn, Jain, Eq. 5), tau the sample time ``dt`` and n_t the number of steps ``n_steps``.

A plant is an ODE, dx/dt = f(x, u, d, p), or a semi-explicit index-1 DAE,
dx/dt = f(x, z, u, d, p) with 0 = g(x, z, u, d, p) and dg/dz nonsingular. The objective is

    J = J_design(p, x_0) + sum_k L(x_k, z_k, u_k, d_k, p) tau + Phi(x_N, z_N, p),

each trajectory term optional, with terminal rows psi(x_N, z_N, p) inside their bounds. For an
ODE every function simply omits z.

The fields are checked at construction by ``ccd.model.validation`` (the functions by
``ccd.model.checks``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ccd.errors import ProblemDefinitionError, unknown_name
from ccd.model.signal import Signal, frozen_array
from ccd.model.validation import GROUPS, check_fields, checked_profile

__all__ = ["Signal", "Problem"]

_frozen_array = frozen_array  # the name of earlier versions


def _as_vector(expr: Any) -> Any:
    """Turn what a user function returned (list, tuple, DM, SX, MX, array) into a column."""
    if isinstance(expr, list | tuple):
        return ca.vertcat(*expr) if expr else ca.DM(0, 1)
    return expr


@dataclass(frozen=True)
class Problem:
    """A control co-design problem over a fixed mission.

    Parameters
    ----------
    name : str
        Registry name.
    states, inputs, disturbances, params : tuple of Signal
        The plant's signals in the order the functions below use them.
    dynamics : callable
        ODE: ``f(x, u, d, p) -> dx/dt``; DAE (``algebraic`` given): ``f(x, z, u, d, p)``.
        Pure, accepting numbers and CasADi SX/MX alike, returning a list or column of length
        ``n_x``. Inputs and disturbances are held constant over a sample (zero-order hold).
    objective : callable
        ``J_design(p, x0) -> scalar``: the design's cost (hardware, initial fill).
    dt : float
        Sample time tau_s (s).
    n_steps : int
        Number of samples n_t in the mission.
    d_nominal : array (n_steps, n_d)
        Planned disturbance profile, one row per sample.
    w_lb, w_ub : array (n_d,)
        Uncertainty box W: the true disturbance is ``d_k + w_k`` with ``w_lb <= w_k <= w_ub``.
    path : callable, optional
        ``h(x, u, d, p)`` (DAE: ``h(x, z, u, d, p)``) -> column of path rows required ``>= 0``
        at every sample.
    path_names : tuple of str
        Names of the path rows (for reports).
    algebraic : tuple of Signal
        Algebraic states z of a DAE (bounds at every sample; ``guess`` seeds their solution).
    alg : callable, optional
        ``g(x, z, u, d, p) -> column`` of ``n_z`` residuals, 0 on the DAE's solutions.
    stage_cost : callable, optional
        ``L(x, u, d, p)`` (DAE: ``L(x, z, u, d, p)``): the Lagrange term, summed times tau.
    terminal_cost : callable, optional
        ``Phi(x_N, p)`` (DAE: ``Phi(x_N, z_N, p)``): the Mayer term.
    terminal : callable, optional
        ``psi(x_N, p)`` (DAE: ``psi(x_N, z_N, p)``) -> column of terminal rows, each inside the
        bounds of its Signal in ``terminal_rows``.
    terminal_rows : tuple of Signal
        Name, unit and bounds of each terminal row.
    constants : mapping
        Named physical constants (stored in result files), e.g. ``{"c_p": 4.18}``.
    profiles : mapping
        Extra named disturbance profiles (n_steps, n_d) for deployment studies; ``"nominal"``
        is always ``d_nominal``.
    description : str
        One paragraph.
    tie_break : callable, optional
        ``t(p, x0) -> scalar``: a secondary objective that picks one design among designs of
        equal J (the dual tank's J depends on M_f0 + M_r0 only, so their split is degenerate).
        Methods minimise ``J + tie_break_weight * t``; results report J alone.
    tie_break_weight : float
        Weight of the tie-break (small: it must only order designs of equal J).
    build_options : mapping
        The registry overrides this problem was built with (set by ``ccd.problems.get``), so
        that a saved result can rebuild its problem.
    source : str
        Where the factory that built this problem is found (set by ``ccd.problems.get``): a
        registry name (``"dual_tank"``), a file and factory (``"/path/plant.py:make"``) or a
        module and factory (``"package.module:make"``). Empty for a problem built by hand.

    Raises
    ------
    ProblemDefinitionError
        On any shape, finiteness, ordering or compatibility error, or a singular algebraic
        block dg/dz at the check point; the message names the field and the value received.
    """

    name: str
    states: tuple[Signal, ...]
    inputs: tuple[Signal, ...]
    disturbances: tuple[Signal, ...]
    params: tuple[Signal, ...]
    dynamics: Callable[..., Any]
    objective: Callable[..., Any]
    dt: float
    n_steps: int
    d_nominal: np.ndarray
    w_lb: np.ndarray
    w_ub: np.ndarray
    path: Callable[..., Any] | None = None
    path_names: tuple[str, ...] = ()
    constants: Mapping[str, float] = field(default_factory=dict)
    profiles: Mapping[str, np.ndarray] = field(default_factory=dict)
    description: str = ""
    tie_break: Callable[..., Any] | None = None
    tie_break_weight: float = 1e-4
    build_options: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""
    algebraic: tuple[Signal, ...] = ()
    alg: Callable[..., Any] | None = None
    stage_cost: Callable[..., Any] | None = None
    terminal_cost: Callable[..., Any] | None = None
    terminal: Callable[..., Any] | None = None
    terminal_rows: tuple[Signal, ...] = ()

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        check_fields(self)

    def _midpoint(self, group: str) -> np.ndarray:
        sigs = self._group(group)
        lo = np.array([s.init_lb if group == "states" else s.lb for s in sigs])
        hi = np.array([s.init_ub if group == "states" else s.ub for s in sigs])
        lo_f = np.where(np.isfinite(lo), lo, np.where(np.isfinite(hi), hi, 0.0))
        hi_f = np.where(np.isfinite(hi), hi, lo_f)
        return 0.5 * (lo_f + hi_f)

    def check_profile(self, label: str, value: Any) -> np.ndarray:
        """Return a disturbance profile checked (read-only).

        Checked: shape (n_steps, n_d), finite, inside the disturbances' declared ranges.

        Raises
        ------
        ProblemDefinitionError
            Naming ``label``, the first offending entry (step and signal) and what was
            expected.
        """
        return checked_profile(self, label, value)

    _check_profile = check_profile

    # ------------------------------------------------------------------ uniform functions
    # Every consumer calls these: z is an argument whether or not the plant is a DAE.
    def f(self, x, z, u, d, p):
        """dx/dt as a column (the ODE's ``dynamics(x, u, d, p)`` ignores z)."""
        if self.n_z:
            return _as_vector(self.dynamics(x, z, u, d, p))
        return _as_vector(self.dynamics(x, u, d, p))

    def g(self, x, z, u, d, p):
        """Return the algebraic residuals (an empty column for an ODE)."""
        return _as_vector(self.alg(x, z, u, d, p)) if self.n_z else ca.DM(0, 1)

    def h(self, x, z, u, d, p):
        """Return the path rows (an empty column without ``path``)."""
        if self.path is None:
            return ca.DM(0, 1)
        args = (x, z, u, d, p) if self.n_z else (x, u, d, p)
        return _as_vector(self.path(*args))

    def L(self, x, z, u, d, p):
        """Return the stage cost (0 without ``stage_cost``)."""
        if self.stage_cost is None:
            return ca.DM(0)
        return self.stage_cost(*((x, z, u, d, p) if self.n_z else (x, u, d, p)))

    def Phi(self, x, z, p):
        """Return the terminal cost (0 without ``terminal_cost``)."""
        if self.terminal_cost is None:
            return ca.DM(0)
        return self.terminal_cost(*((x, z, p) if self.n_z else (x, p)))

    def psi(self, x, z, p):
        """Return the terminal rows (an empty column without ``terminal``)."""
        if self.terminal is None:
            return ca.DM(0, 1)
        return _as_vector(self.terminal(*((x, z, p) if self.n_z else (x, p))))

    @property
    def has_trajectory_cost(self) -> bool:
        """Whether J has a Lagrange or a Mayer term (it then depends on the run)."""
        return self.stage_cost is not None or self.terminal_cost is not None

    # ------------------------------------------------------------------ sizes and arrays
    @property
    def n_x(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def n_z(self) -> int:
        """Number of algebraic states (0 for an ODE)."""
        return len(self.algebraic)

    @property
    def n_u(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    @property
    def n_d(self) -> int:
        """Number of disturbances."""
        return len(self.disturbances)

    @property
    def n_p(self) -> int:
        """Number of design parameters."""
        return len(self.params)

    @property
    def n_path(self) -> int:
        """Number of path-constraint rows."""
        return len(self.path_names)

    @property
    def n_terminal(self) -> int:
        """Number of terminal rows."""
        return len(self.terminal_rows)

    @property
    def t(self) -> np.ndarray:
        """Sample instants 0, dt, ..., n_steps*dt (s)."""
        return self.dt * np.arange(self.n_steps + 1)

    def names(self, group: str) -> tuple[str, ...]:
        """Signal names of a group (``states``, ``algebraic``, ``inputs``, ...)."""
        return tuple(s.name for s in self._group(group))

    def lb(self, group: str) -> np.ndarray:
        """Lower bounds of a group as an array."""
        return np.array([s.lb for s in self._group(group)], dtype=float)

    def ub(self, group: str) -> np.ndarray:
        """Upper bounds of a group as an array."""
        return np.array([s.ub for s in self._group(group)], dtype=float)

    @property
    def x0_lb(self) -> np.ndarray:
        """Lower bounds of the initial state."""
        return np.array([s.init_lb for s in self.states])

    @property
    def x0_ub(self) -> np.ndarray:
        """Upper bounds of the initial state."""
        return np.array([s.init_ub for s in self.states])

    @property
    def z_guess(self) -> np.ndarray:
        """Where the algebraic equations' solution is sought from."""
        return np.array([s.guess for s in self.algebraic], dtype=float)

    @property
    def du_max(self) -> np.ndarray:
        """Input rate limits per sample."""
        return np.array([s.rate for s in self.inputs])

    def _group(self, group: str) -> tuple[Signal, ...]:
        if group not in GROUPS:
            raise unknown_name("signal group", group, GROUPS)
        return getattr(self, group)

    def profile(self, name: str = "nominal") -> np.ndarray:
        """Return a named disturbance profile (n_steps, n_d); ``"nominal"`` is d_nominal."""
        if name == "nominal":
            return self.d_nominal
        if name not in self.profiles:
            raise unknown_name("profile", name, ["nominal", *self.profiles])
        return self.profiles[name]

    def profile_names(self) -> tuple[str, ...]:
        """Names accepted by :meth:`profile`."""
        return ("nominal", *self.profiles)

    def vector(self, group: str, values: Mapping[str, float] | Any, label: str) -> np.ndarray:
        """Turn a mapping name -> value (or a sequence in signal order) into an array.

        Raises
        ------
        ProblemDefinitionError
            Naming the missing or unknown key, or the wrong length.
        """
        sigs = self._group(group)
        names = [s.name for s in sigs]
        if isinstance(values, Mapping):
            missing = [n for n in names if n not in values]
            if missing:
                raise ProblemDefinitionError(
                    f"{label} is missing {missing[0]!r}; expected keys ({', '.join(names)})."
                )
            extra = [k for k in values if k not in names]
            if extra:
                raise unknown_name(f"{label} key", extra[0], names)
            arr = np.array([values[n] for n in names], dtype=float)
        else:
            arr = np.asarray(values, dtype=float).reshape(-1)
            if arr.size != len(names):
                raise ProblemDefinitionError(
                    f"{label} has {arr.size} values; expected {len(names)} ({', '.join(names)})."
                )
        if not np.all(np.isfinite(arr)):
            raise ProblemDefinitionError(f"{label} = {arr.tolist()} holds a non-finite value.")
        return arr

    def design_objective(self, p: Any, x0: Any) -> Any:
        """Return the design part of what the optimisers minimise.

        That is J_design plus the weighted tie-break (if any); the trajectory terms are added
        by each method along its run.
        """
        return self.objectives(p, x0)[1]

    def objectives(self, p: Any, x0: Any) -> tuple[Any, Any]:
        """Return (J_design, :meth:`design_objective`) from one evaluation of the objective."""
        obj = self.objective(p, x0)
        if self.tie_break is not None and self.tie_break_weight > 0:
            return obj, obj + self.tie_break_weight * self.tie_break(p, x0)
        return obj, obj

    def replace(self, **changes: Any) -> Problem:
        """Return a copy with some fields changed (validated again)."""
        fields = {f.name for f in dataclasses.fields(self)}
        for key in changes:
            if key not in fields:
                raise TypeError(f"Problem has no field {key!r}; fields: {sorted(fields)}.")
        return dataclasses.replace(self, **changes)
