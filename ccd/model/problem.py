"""Problem description: named, unit-carrying signals, bounds, profiles and a pure plant.

A :class:`Problem` says *what* is to be co-designed; it builds no solver object. Symbols
(used only in math code elsewhere): x states, u inputs, d disturbances, p design parameters,
w the additive disturbance uncertainty with w_lb <= w <= w_ub (Nash, Pangborn, Jain, Eq. 5),
tau the sample time ``dt`` and n_t the number of steps ``n_steps``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np

from ccd.errors import ProblemDefinitionError, unknown_name

__all__ = ["Signal", "Problem"]


@dataclass(frozen=True)
class Signal:
    """A named scalar signal with a unit and bounds.

    Parameters
    ----------
    name : str
        Identifier (a Python-like name, used as HDF5 string and in tables).
    unit : str
        Unit as printed (``"kg"``, ``"kJ/K"``, ``"C"``).
    lb, ub : float
        Bounds. For states: path bounds at every step; for inputs: actuator bounds; for
        design parameters: design bounds; for disturbances: physical range (may be infinite).
    init_lb, init_ub : float, optional
        States only: bounds on the initial value when it is a decision variable
        (defaults to ``lb``/``ub``).
    rate : float, optional
        Inputs only: largest allowed change per sample, ``|u_k - u_{k-1}| <= rate``
        (defaults to infinite).
    description : str
        One line for tables and docs.
    """

    name: str
    unit: str
    lb: float = -math.inf
    ub: float = math.inf
    init_lb: float | None = None
    init_ub: float | None = None
    rate: float = math.inf
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ProblemDefinitionError(
                f"Signal name {self.name!r} is not an identifier; expected letters, digits, '_'."
            )
        for attr in ("lb", "ub", "init_lb", "init_ub", "rate"):
            value = getattr(self, attr)
            if value is None:
                continue
            if not isinstance(value, int | float | np.floating | np.integer) or math.isnan(value):
                raise ProblemDefinitionError(
                    f"Signal {self.name!r}: {attr} = {value!r}; expected a real number, not NaN."
                )
            object.__setattr__(self, attr, float(value))
        if self.lb > self.ub:
            raise ProblemDefinitionError(
                f"Signal {self.name!r}: lb = {self.lb} > ub = {self.ub}; expected lb <= ub."
            )
        init_lb = self.lb if self.init_lb is None else self.init_lb
        init_ub = self.ub if self.init_ub is None else self.init_ub
        if init_lb > init_ub:
            raise ProblemDefinitionError(
                f"Signal {self.name!r}: init_lb = {init_lb} > init_ub = {init_ub}; "
                "expected init_lb <= init_ub."
            )
        object.__setattr__(self, "init_lb", float(init_lb))
        object.__setattr__(self, "init_ub", float(init_ub))
        if self.rate <= 0:
            raise ProblemDefinitionError(
                f"Signal {self.name!r}: rate = {self.rate}; expected a positive rate limit."
            )


def _frozen_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemDefinitionError(f"{name} = {value!r} is not numeric; {exc}") from exc
    if arr.shape != shape:
        raise ProblemDefinitionError(f"{name} has shape {arr.shape}; expected {shape}.")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        idx = tuple(int(i) for i in bad[0])
        raise ProblemDefinitionError(
            f"{name} holds a non-finite value {arr[idx]} at index {idx}; expected finite numbers."
        )
    arr.setflags(write=False)
    return arr


def _as_vector(expr: Any) -> Any:
    """Turn what a user function returned (list, tuple, DM, SX, MX, array) into a column."""
    if isinstance(expr, list | tuple):
        return ca.vertcat(*expr)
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
        ``f(x, u, d, p) -> dx/dt``, pure, accepting numbers and CasADi SX/MX alike, returning
        a list or column of length ``n_x``. Inputs and disturbances are held constant over a
        sample (zero-order hold).
    objective : callable
        ``J(p, x0) -> scalar`` minimised by every method.
    dt : float
        Sample time tau_s (s).
    n_steps : int
        Number of samples n_t in the mission.
    d_nominal : array (n_steps, n_d)
        Planned disturbance profile, one row per sample.
    w_lb, w_ub : array (n_d,)
        Uncertainty box W: the true disturbance is ``d_k + w_k`` with ``w_lb <= w_k <= w_ub``.
    path : callable, optional
        ``g(x, u, d, p) -> column`` of path constraints required ``>= 0`` at every sample.
    path_names : tuple of str
        Names of the path constraint rows (for reports).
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
        On any shape, finiteness, ordering or compatibility error; the message names the
        field and the value received.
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

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        for group in ("states", "inputs", "disturbances", "params"):
            sigs = tuple(getattr(self, group))
            if not all(isinstance(s, Signal) for s in sigs):
                raise ProblemDefinitionError(f"{group} must be a tuple of Signal; got {sigs!r}.")
            object.__setattr__(self, group, sigs)
        if not self.states or not self.inputs:
            raise ProblemDefinitionError("a problem needs at least one state and one input.")
        names = [s.name for g in (self.states, self.inputs, self.disturbances, self.params)
                 for s in g]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ProblemDefinitionError(f"signal names {dup} are used twice; expected unique.")
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0):
            raise ProblemDefinitionError(f"dt = {self.dt!r}; expected a positive number (s).")
        object.__setattr__(self, "dt", float(self.dt))
        if isinstance(self.n_steps, bool) or not isinstance(self.n_steps, int | np.integer) \
                or self.n_steps < 1:
            raise ProblemDefinitionError(f"n_steps = {self.n_steps!r}; expected an int >= 1.")
        object.__setattr__(self, "n_steps", int(self.n_steps))
        n_d = len(self.disturbances)
        object.__setattr__(self, "d_nominal",
                           self._check_profile("d_nominal", self.d_nominal))
        object.__setattr__(self, "w_lb", _frozen_array(self.w_lb, "w_lb", (n_d,)))
        object.__setattr__(self, "w_ub", _frozen_array(self.w_ub, "w_ub", (n_d,)))
        bad = np.flatnonzero(self.w_lb > self.w_ub)
        if bad.size:
            i = int(bad[0])
            raise ProblemDefinitionError(
                f"w_lb[{self.disturbances[i].name}] = {self.w_lb[i]} > "
                f"w_ub[{self.disturbances[i].name}] = {self.w_ub[i]}; expected w_lb <= w_ub."
            )
        profiles = {}
        for key, value in dict(self.profiles).items():
            if key == "nominal":
                raise ProblemDefinitionError(
                    "profiles may not redefine 'nominal'; it is always d_nominal."
                )
            profiles[key] = self._check_profile(f"profiles[{key!r}]", value)
        object.__setattr__(self, "profiles", MappingProxyType(profiles))
        object.__setattr__(self, "constants", MappingProxyType(
            {str(k): float(v) for k, v in dict(self.constants).items()}))
        object.__setattr__(self, "path_names", tuple(self.path_names))
        self._check_functions()

    def _midpoint(self, group: str) -> np.ndarray:
        sigs = self._group(group)
        lo = np.array([s.init_lb if group == "states" else s.lb for s in sigs])
        hi = np.array([s.init_ub if group == "states" else s.ub for s in sigs])
        lo_f = np.where(np.isfinite(lo), lo, np.where(np.isfinite(hi), hi, 0.0))
        hi_f = np.where(np.isfinite(hi), hi, lo_f)
        return 0.5 * (lo_f + hi_f)

    def _check_profile(self, label: str, value: Any) -> np.ndarray:
        arr = _frozen_array(value, label, (self.n_steps, len(self.disturbances)))
        lb = np.array([s.lb for s in self.disturbances])
        ub = np.array([s.ub for s in self.disturbances])
        out = np.argwhere((arr < lb) | (arr > ub))
        if out.size:
            k, j = (int(i) for i in out[0])
            sig = self.disturbances[j]
            raise ProblemDefinitionError(
                f"{label}[{k}, {sig.name}] = {arr[k, j]} {sig.unit} lies outside the declared "
                f"range [{sig.lb}, {sig.ub}]."
            )
        return arr

    def _check_functions(self) -> None:
        x, u, d, p = (ca.SX.sym(s, n) for s, n in
                      (("x", self.n_x), ("u", self.n_u), ("d", self.n_d), ("p", self.n_p)))
        try:
            xdot = _as_vector(self.dynamics(x, u, d, p))
        except Exception as exc:  # a user function failing on SX symbols
            raise ProblemDefinitionError(
                f"dynamics(x, u, d, p) failed on CasADi SX symbols: {exc!r}; it must be pure "
                "and use CasADi-compatible operations (ca.exp, ca.fmax, ...), not numpy/math."
            ) from exc
        if not hasattr(xdot, "shape") or tuple(xdot.shape) != (self.n_x, 1):
            raise ProblemDefinitionError(
                f"dynamics returned shape {getattr(xdot, 'shape', type(xdot))}; "
                f"expected ({self.n_x}, 1), one derivative per state."
            )
        mid = [self._midpoint(g) for g in ("states", "inputs")]
        value = np.array(ca.Function("f", [x, u, d, p], [xdot])(
            mid[0], mid[1], self.d_nominal[0], self._midpoint("params")))
        if not np.all(np.isfinite(value)):
            raise ProblemDefinitionError(
                f"dynamics returned non-finite values {value.ravel().tolist()} at a point inside "
                "the bounds; a math.* or float() call on a CasADi symbol gives NaN silently: "
                "use casadi functions (ca.exp, ca.sqrt, ...)."
            )
        try:
            obj = self.objective(p, x)
        except Exception as exc:
            raise ProblemDefinitionError(
                f"objective(p, x0) failed on CasADi SX symbols: {exc!r}."
            ) from exc
        if getattr(obj, "shape", (1, 1)) != (1, 1):
            raise ProblemDefinitionError(
                f"objective returned shape {obj.shape}; expected a scalar."
            )
        if self.tie_break is not None:
            tb = self.tie_break(p, x)
            if getattr(tb, "shape", (1, 1)) != (1, 1):
                raise ProblemDefinitionError(
                    f"tie_break returned shape {tb.shape}; expected a scalar."
                )
        if not (math.isfinite(self.tie_break_weight) and self.tie_break_weight >= 0):
            raise ProblemDefinitionError(
                f"tie_break_weight = {self.tie_break_weight!r}; expected a finite number >= 0."
            )
        if self.path is not None:
            g = _as_vector(self.path(x, u, d, p))
            if tuple(g.shape) != (len(self.path_names), 1):
                raise ProblemDefinitionError(
                    f"path returned shape {tuple(g.shape)} but path_names has "
                    f"{len(self.path_names)} names; expected ({len(self.path_names)}, 1)."
                )
        elif self.path_names:
            raise ProblemDefinitionError("path_names given without a path function.")

    # ------------------------------------------------------------------ sizes and arrays
    @property
    def n_x(self) -> int:
        """Number of states."""
        return len(self.states)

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
    def t(self) -> np.ndarray:
        """Sample instants 0, dt, ..., n_steps*dt (s)."""
        return self.dt * np.arange(self.n_steps + 1)

    def names(self, group: str) -> tuple[str, ...]:
        """Signal names of a group: ``states``, ``inputs``, ``disturbances`` or ``params``."""
        return tuple(s.name for s in self._group(group))

    def lb(self, group: str) -> np.ndarray:
        """Lower bounds of a group as an array."""
        return np.array([s.lb for s in self._group(group)])

    def ub(self, group: str) -> np.ndarray:
        """Upper bounds of a group as an array."""
        return np.array([s.ub for s in self._group(group)])

    @property
    def x0_lb(self) -> np.ndarray:
        """Lower bounds of the initial state."""
        return np.array([s.init_lb for s in self.states])

    @property
    def x0_ub(self) -> np.ndarray:
        """Upper bounds of the initial state."""
        return np.array([s.init_ub for s in self.states])

    @property
    def du_max(self) -> np.ndarray:
        """Input rate limits per sample."""
        return np.array([s.rate for s in self.inputs])

    def _group(self, group: str) -> tuple[Signal, ...]:
        groups = ("states", "inputs", "disturbances", "params")
        if group not in groups:
            raise unknown_name("signal group", group, groups)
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
        """Return what the optimisers minimise: J plus the weighted tie-break (if any)."""
        obj = self.objective(p, x0)
        if self.tie_break is not None and self.tie_break_weight > 0:
            obj = obj + self.tie_break_weight * self.tie_break(p, x0)
        return obj

    def replace(self, **changes: Any) -> Problem:
        """Return a copy with some fields changed (validated again)."""
        fields = {f.name for f in dataclasses.fields(self)}
        for key in changes:
            if key not in fields:
                raise TypeError(f"Problem has no field {key!r}; fields: {sorted(fields)}.")
        return dataclasses.replace(self, **changes)
