"""Robust min-max MPC of Nash, Pangborn, Jain (Eq. 5), solved exactly as one QP per step.

Symbols (math code only): at mission step k the one-step map F is linearised at
(x_e, u_e, d_e) = (x_k, u_{k-1}, d_k), keeping the affine term g = F(x_e, u_e, d_e) - x_e::

    dx_{i+1} = A dx_i + B du_i + E (dd_i + w_i) + g,      dx_0 = 0 (the step starts at x_e)

with dd_i = d_{k+i} - d_k the previewed disturbance change and w_i in the box W. The policy is
du_i = c_i + K dx_i with K the LQR gain of the controllable subsystem (zeros on uncontrollable
directions), Phi = A + B K. Every predicted state (all of them, the uncontrollable reservoir
mass included: its row of the linearised map is M_f,i+1 = M_f,i - tau m_f,i exactly), input,
input rate (the first against u_{k-1}) and path-constraint row is affine in (C, W)::

    z = Z_c C + z_0 + Z_w W

For a box W = {w_c +- r} "z <= z_max for all W" is exactly Z_c C <= z_max - z_0 - Z_w w_c -
|Z_w| r (the max of a linear function over a box is at a vertex, row by row), and likewise for
lower bounds. The min-max cost sum c_i' R c_i has no w, so the robust problem is the strictly
convex QP  min C'RC  s.t. tightened rows: feasible or not, that is h_k of Alg. 1
(shared/TECHNICAL.md section 3; YALMIP's "explicit maximisation" for box uncertainty).

``tube="mission"`` (beyond the paper) also tightens every row by the deviation e_k that the
deployed schedule can have accumulated before step k: e_{k+1} = Phi_k e_k + E_k w_k, a zonotope
whose generators are carried in the controller state (docs/robust-mpc.md).

The end of the mission is handled by a shrinking horizon: at step k only the
min(N_p, n_steps - k) rows inside the mission are constrained (the preview past the end is held
at the last sample and constrains nothing).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from ccd.control import StepOutcome
from ccd.errors import NotStabilizableError, ProblemDefinitionError, unknown_name
from ccd.linalg import controllable_decomposition, dlqr, lqr_gain_function
from ccd.model.plant import FlatCall, Packed, flat_slices, linearization, linearize, one_step_map
from ccd.model.problem import Problem

__all__ = ["RMPCOptions", "RobustMPC", "RMPCState"]

SOLVERS = ("qpoases", "ipopt")
_RANK_TOL = 1e-9       # relative rank tolerance of the staircase (ccd.linalg)
_RICCATI_TOL = 1e-10   # DARE residual (relative) accepted from the doubling algorithm
TUBES = ("horizon", "mission")


@dataclass(frozen=True)
class RMPCOptions:
    """Options of the robust MPC.

    Parameters
    ----------
    horizon : int
        Prediction horizon N_p (samples); default 10.
    solver : {"qpoases", "ipopt"}
        ``"qpoases"``: the exact QP through CasADi's conic interface (default, fast);
        ``"ipopt"``: the same robust problem built symbolically in CasADi Opti and solved by
        IPOPT (the paper's YALMIP + IPOPT route; a reference, about 20x slower).
    tube : {"horizon", "mission"}
        ``"horizon"``: robust over the N_p-step horizon only (the paper, Eq. 5).
        ``"mission"``: also robust to the deviation accumulated since the mission began.
    bryson : bool
        Scale the LQR and rMPC weights by the signals' ranges (Bryson's rule): Q_ii =
        q_i / range(x_i)^2, R_jj = r_j / range(u_j)^2. With ``False`` the weights are the raw
        multipliers (Q = I, R = I on kg, C and kg/s): on the dual tank that gives gains of
        ~0.5 kg/s per K, which saturate the deployed loop (docs/robust-mpc.md).
    lqr_q, lqr_r, cost_r : mapping name -> float, optional
        Multipliers of the LQR state weights, LQR input weights and the rMPC effort weights
        R of J_u = sum c_i' R c_i (default 1 for every signal).
    check_tol : float
        Largest violation (in units of each row's range) accepted when the returned C is
        checked against the tightened rows; above it the step is infeasible.
    curvature : bool
        ``tube="mission"`` only: add to the tube, every step, a box for the linearisation
        error, 0.5 D'|H_i|D per state i with H_i the Hessian of the one-step map in (x, u, d)
        at the design run and D the tube's half-widths (an estimate: exact for quadratic maps).
        Off by default: on the dual tank the box accumulates in the slow cooler mode and the
        robust problem becomes infeasible within 30 steps (docs/robust-mpc.md).
    backoff : mapping name -> (float, float), optional
        Extra tightening of every predicted row of a state, (lower, upper) in the state's
        units (a single float: both sides). Room the linear tube leaves for the nonlinear
        plant's linearisation error; rCCD's ``calibrate`` option sizes it from the adversarial
        check (docs/robust-mpc.md). Default none.
    compile : bool
        Compile the per-step CasADi functions to C (cached on disk, ``ccd.compile``); the
        first build of a new function takes a few seconds.
    """

    horizon: int = 10
    solver: Literal["qpoases", "ipopt"] = "qpoases"
    tube: Literal["horizon", "mission"] = "horizon"
    bryson: bool = True
    lqr_q: Mapping[str, float] | None = None
    lqr_r: Mapping[str, float] | None = None
    cost_r: Mapping[str, float] | None = None
    check_tol: float = 1e-8
    curvature: bool = False
    backoff: Mapping[str, float | tuple[float, float]] | None = None
    compile: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) \
                or self.horizon < 1:
            raise ProblemDefinitionError(
                f"horizon = {self.horizon!r}; expected an int >= 1 (samples)."
            )
        if self.solver not in SOLVERS:
            raise unknown_name("rMPC solver", self.solver, SOLVERS)
        if self.tube not in TUBES:
            raise unknown_name("tube", self.tube, TUBES)
        if not (self.check_tol > 0):
            raise ProblemDefinitionError(f"check_tol = {self.check_tol!r}; expected > 0.")
        for key, value in dict(self.backoff or {}).items():
            _backoff_pair(key, value)

    def backoff_arrays(self, problem: Problem) -> tuple[np.ndarray, np.ndarray]:
        """Back-offs (lower, upper) per state, in the states' units (zeros when none)."""
        names = problem.names("states")
        lo, hi = np.zeros(len(names)), np.zeros(len(names))
        for key, value in dict(self.backoff or {}).items():
            if key not in names:
                raise unknown_name("backoff state", key, names)
            lo[names.index(key)], hi[names.index(key)] = _backoff_pair(key, value)
        return lo, hi


def _backoff_pair(key: str, value) -> np.ndarray:
    """(lower, upper) back-off from a float or a pair, checked (both >= 0, finite)."""
    try:
        pair = np.broadcast_to(np.asarray(value, float), (2,))
    except (TypeError, ValueError):
        pair = np.zeros(0)
    if pair.size != 2 or not np.all(np.isfinite(pair)) or np.any(pair < 0):
        raise ProblemDefinitionError(
            f"backoff[{key!r}] = {value!r}; expected a float >= 0 or a pair (lower, upper) of "
            "floats >= 0 in the state's units.")
    return pair


@dataclass(frozen=True)
class RMPCState:
    """Explicit controller state: the mission tube (zonotope generators), if any.

    ``G`` (n_x, n_g) and ``G_u`` (n_u, n_g) generate the deviation of the deployed state and of
    the previously applied input from the design run; ``center``/``center_u`` their centres.
    (qpOASES through CasADi's conic interface starts cold, so no warm start is carried.)
    """

    G: np.ndarray | None = None
    G_u: np.ndarray | None = None
    center: np.ndarray | None = None
    center_u: np.ndarray | None = None


def _ranges(lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    rng = ub - lb
    mag = np.maximum(np.where(np.isfinite(lb), abs(lb), 0), np.where(np.isfinite(ub), abs(ub), 0))
    out = np.where(np.isfinite(rng), rng, np.where(mag > 0, mag, 1.0))
    return np.where(out > 0, out, 1.0)


def _weights(problem: Problem, group: str, given: Mapping[str, float] | None, ranges: np.ndarray,
             bryson: bool, label: str) -> np.ndarray:
    names = problem.names(group)
    mult = np.ones(len(names))
    for key, value in dict(given or {}).items():
        if key not in names:
            raise unknown_name(f"{label} signal", key, names)
        if not (np.isfinite(value) and value >= 0):
            raise ProblemDefinitionError(f"{label}[{key!r}] = {value!r}; expected >= 0.")
        mult[names.index(key)] = value
    return mult / ranges**2 if bryson else mult


@dataclass(frozen=True)
class _Rows:
    """Static layout of the constraint rows (kind, signal, horizon index, bounds, scale)."""

    kind: np.ndarray      # 0 state, 1 input, 2 rate, 3 path
    signal: np.ndarray    # index within its group
    step: np.ndarray      # horizon index i (states: i = 1..N, others 0..N-1)
    lb: np.ndarray
    ub: np.ndarray
    scale: np.ndarray
    labels: tuple[str, ...] = field(repr=False, default=())


class RobustMPC:
    """The robust MPC inner controller (see the module docstring).

    Parameters
    ----------
    problem : Problem
    options : RMPCOptions
    F : casadi.Function, optional
        One-step map (default ``one_step_map(problem)``, RK4).
    """

    def __init__(self, problem: Problem, options: RMPCOptions | None = None,
                 F: ca.Function | None = None) -> None:
        self.problem = problem
        self.options = options or RMPCOptions()
        self.F = F if F is not None else one_step_map(problem)
        self.lin = Packed(linearization(problem, self.F), compile=self.options.compile)
        self.F_step = Packed(self.F, compile=self.options.compile)
        self._hess = None
        self._decomposition = None  # the last step's (reused while it holds; see gain)
        self._gain_fns: dict[int, Packed] = {}
        if self.options.tube == "mission" and self.options.curvature:
            self._hess = Packed(_hessians(problem, self.F))
        pr, opt = problem, self.options
        self.N = opt.horizon
        self.x_range = _ranges(pr.lb("states"), pr.ub("states"))
        self.u_range = _ranges(pr.lb("inputs"), pr.ub("inputs"))
        self.Q = np.diag(_weights(pr, "states", opt.lqr_q, self.x_range, opt.bryson, "lqr_q"))
        self.R = np.diag(_weights(pr, "inputs", opt.lqr_r, self.u_range, opt.bryson, "lqr_r"))
        self.R_cost = _weights(pr, "inputs", opt.cost_r, self.u_range, opt.bryson, "cost_r")
        if np.any(np.diag(self.R) <= 0) or np.any(self.R_cost <= 0):
            raise ProblemDefinitionError("lqr_r and cost_r weights must be > 0 (R positive "
                                         "definite).")
        self.w_c = 0.5 * (pr.w_lb + pr.w_ub)
        self.w_r = 0.5 * (pr.w_ub - pr.w_lb)
        self.rows = self._row_layout()
        n_var = self.N * pr.n_u
        self.H = np.diag(np.tile(2.0 * self.R_cost, self.N))
        self._qp = None
        self._nlp = None
        if opt.solver == "qpoases":
            with _quiet_stdout():
                self._qp = ca.conic("rmpc", "qpoases", {
                    "h": ca.Sparsity.dense(n_var, n_var),
                    "a": ca.Sparsity.dense(self.rows.lb.size, n_var)},
                    {"printLevel": "none", "error_on_fail": False, "hessian_type": "posdef",
                     "sparse": False, "nWSR": 20 * (n_var + self.rows.lb.size)})
        self._build()

    # ------------------------------------------------------------------ layout
    def _row_layout(self) -> _Rows:
        pr, N = self.problem, self.N
        b_lo, b_hi = self.options.backoff_arrays(pr)
        x_lb, x_ub = pr.lb("states") + b_lo, pr.ub("states") - b_hi
        u_lb, u_ub = pr.lb("inputs"), pr.ub("inputs")
        du = pr.du_max
        path_scale = max(float(np.sum(self.u_range)), 1e-12)
        kind, sig, step, lb, ub, scale, labels = [], [], [], [], [], [], []

        def add(k, j, i, lo, hi, s, label):
            if np.isfinite(lo) or np.isfinite(hi):
                kind.append(k)
                sig.append(j)
                step.append(i)
                lb.append(lo)
                ub.append(hi)
                scale.append(s)
                labels.append(label)
        for i in range(N):
            for j, s in enumerate(pr.states):
                add(0, j, i + 1, x_lb[j], x_ub[j], self.x_range[j], f"{s.name}[i={i + 1}]")
            for j, s in enumerate(pr.inputs):
                add(1, j, i, u_lb[j], u_ub[j], self.u_range[j], f"{s.name}[i={i}]")
            for j, s in enumerate(pr.inputs):
                add(2, j, i, -du[j], du[j], 2 * du[j] if np.isfinite(du[j]) else 1.0,
                    f"rate {s.name}[i={i}]")
            for j, name in enumerate(pr.path_names):
                add(3, j, i, 0.0, np.inf, path_scale, f"path {name}[i={i}]")
        return _Rows(kind=np.array(kind), signal=np.array(sig), step=np.array(step),
                     lb=np.array(lb, float), ub=np.array(ub, float), scale=np.array(scale),
                     labels=tuple(labels))

    # ------------------------------------------------------------------ protocol
    def initial_state(self, x0: np.ndarray, u0: np.ndarray, p: np.ndarray) -> RMPCState:
        """No tube for tube="horizon"; an empty tube for "mission" (it starts exactly at x0)."""
        pr = self.problem
        if self.options.tube == "mission":
            return RMPCState(G=np.zeros((pr.n_x, 0)), G_u=np.zeros((pr.n_u, 0)),
                             center=np.zeros(pr.n_x), center_u=np.zeros(pr.n_u))
        return RMPCState()

    def gain(self, lin) -> tuple[np.ndarray, int]:
        """Full-state LQR gain on the controllable subsystem (u = c + K dx).

        The decomposition of the previous call is reused while it still decomposes (A, B)
        (its coupling blocks below the staircase's rank threshold); the Riccati equation is
        solved by the doubling algorithm in one compiled CasADi call
        (``ccd.linalg.lqr_gain_function``). When the reused decomposition no longer holds or
        the doubling residual is not small, the staircase runs again, and SLICOT's SB02OD
        (``ccd.linalg.dlqr``) is the last resort.

        Raises
        ------
        NotStabilizableError
            When the controllable subsystem's Riccati equation has no stabilising solution.
        """
        dec = self._decomposition
        if dec is not None:
            K, res, coupling = self._gain_fn(dec.n_controllable)(lin.A, lin.B, dec.T, dec.T_inv)
            if coupling[0, 0] <= _RANK_TOL and res[0, 0] <= _RICCATI_TOL:
                return K, dec.n_controllable
        dec = controllable_decomposition(lin.A, lin.B, self.x_range, self.u_range,
                                         tol=_RANK_TOL)
        nc = dec.n_controllable
        if nc == 0:
            raise NotStabilizableError("no controllable direction at this point")
        self._decomposition = dec
        K, res, _ = self._gain_fn(nc)(lin.A, lin.B, dec.T, dec.T_inv)
        if res[0, 0] <= _RICCATI_TOL:
            return K, nc
        A_cc, _, _, B_c = dec.blocks(lin.A, lin.B)
        T_c = dec.T[:, :nc]
        Q_c = T_c.T @ self.Q @ T_c
        # (A_cc, B_c) is controllable by construction: no second stabilisability check
        K_c, _ = dlqr(A_cc, B_c, 0.5 * (Q_c + Q_c.T), self.R, check=False)
        return -K_c @ dec.T_inv[:nc, :], nc

    def _gain_fn(self, n_c: int) -> Packed:
        """Return the compiled gain function for n_c controllable directions (built once)."""
        fn = self._gain_fns.get(n_c)
        if fn is None:
            pr = self.problem
            fn = Packed(lqr_gain_function(pr.n_x, pr.n_u, n_c, self.Q, self.R, self.x_range,
                                          self.u_range).expand(),
                        compile=self.options.compile)
            self._gain_fns[n_c] = fn
        return fn

    def step(self, k: int, x: np.ndarray, u_prev: np.ndarray, preview: np.ndarray,
             p: np.ndarray, state: RMPCState) -> tuple[StepOutcome, RMPCState]:
        """One receding-horizon step of Alg. 1 (lines 9 to 17).

        Parameters
        ----------
        k : int
            Mission step (0-based).
        x : ndarray (n_x,)
            Current state of the design run (the linearisation point x_e).
        u_prev : ndarray (n_u,)
            Input applied at the previous step (the point u_e and the first rate limit).
        preview : ndarray (N_p, n_d)
            Planned disturbances d_k .. d_{k+N_p-1} (held at the last sample past the end).
        p : ndarray (n_p,)
            Design parameters.
        state : RMPCState

        Returns
        -------
        (StepOutcome, RMPCState)
            Never raises for a numerical failure: it is an infeasible step with its reason.
        """
        pr = self.problem
        x = np.asarray(x, float)
        u_e = np.asarray(u_prev, float)
        d_e = preview[0]
        lin = linearize(self.lin, x, u_e, d_e, p)
        zeros_c = np.zeros(pr.n_u)

        def fail(reason, K=None, **info):
            K = np.zeros((pr.n_u, pr.n_x)) if K is None else K
            return StepOutcome(False, reason, u_e, zeros_c, K, x, u_e, info), state
        if not (np.all(np.isfinite(lin.A)) and np.all(np.isfinite(lin.g))):
            return fail("linearisation is not finite at this point")
        try:
            K, n_c = self.gain(lin)
        except NotStabilizableError as exc:
            return fail(f"LQR: {exc}")
        n_active = min(self.N, pr.n_steps - k)
        out, stats = self._tightened_step(lin, K, preview, x, u_e, d_e, n_active, state)
        if not stats.get("success", False):  # outputs are zeros: diagnose on the slow path
            return fail(self._diagnose(lin, K, preview, x, u_e, d_e, n_active, state,
                                       str(stats.get("return_status", "failed"))),
                        K, n_controllable=n_c)
        gap = out[0]
        if np.max(gap) > self.options.check_tol:
            return fail(self._empty_band(gap), K, n_controllable=n_c)
        if self.options.solver == "qpoases":
            C, viol_rows = out[1], out[2]
            status = str(stats.get("return_status", ""))
        else:
            C, _, status = self._solve_nlp(lin, K, preview, x, u_e, d_e, n_active)
            viol_rows = None
        if C is None or not np.all(np.isfinite(C)):
            return fail(f"{self.options.solver}: {status}", K, n_controllable=n_c)
        if viol_rows is None:
            Zc, z0, Zw, Ze, Zu = self.row_maps(lin, K, preview, x, u_e, d_e)
            lo, hi = self.tightened_bounds(z0, Zw, n_active)
            z = Zc @ C / self.rows.scale
            viol_rows = np.maximum(lo - z, z - hi)
        viol = float(np.max(viol_rows))
        if viol > self.options.check_tol:
            worst = int(np.argmax(viol_rows))
            return fail(f"robust problem infeasible: the {self.options.solver} solution violates "
                        f"{self.rows.labels[worst]} by {viol:.3g} range units", K,
                        n_controllable=n_c, violation=viol)
        c0 = C[: pr.n_u]
        outcome = StepOutcome(True, "", u_e + c0, c0, K, x, u_e,
                              {"status": status, "violation": viol, "n_controllable": n_c,
                               "cost": float(C @ (self.H / 2) @ C), "C": C})
        return outcome, self._next_state(state, lin, K, C, (x, u_e + c0, d_e, p))

    # ------------------------------------------------------------------ prediction
    def parameters(self, lin, K, preview, x_e, u_e, d_e) -> dict:
        """Numeric values of the step's parameters, keyed like :func:`symbolic_rows`'s."""
        pr = self.problem
        if pr.n_path:
            path = {"h": lin.h, "Hx": lin.Hx, "Hu": lin.Hu, "Hd": lin.Hd}
        else:  # one unused placeholder row (symbols cannot have zero rows here)
            path = {"h": np.zeros(1), "Hx": np.zeros((1, pr.n_x)), "Hu": np.zeros((1, pr.n_u)),
                    "Hd": np.zeros((1, pr.n_d))}
        return {"A": lin.A, "B": lin.B, "E": lin.E, "g": lin.g, "K": K,
                "dd": (preview - d_e).T, "x_e": x_e, "u_e": u_e, "u_prev": u_e, **path}

    def row_maps(self, lin, K, preview, x_e, u_e, d_e):
        """Every constraint row as ``z = Zc C + z0 + Zw W + Ze e + Zu e_u`` (unscaled numpy).

        ``C`` stacks c_0 .. c_{N-1}, ``W`` stacks w_0 .. w_{N-1}, ``e`` is a deviation of the
        step's starting state and ``e_u`` one of the previously applied input. For inspection
        and tests; the hot path never leaves CasADi.
        """
        vals = self.parameters(lin, K, preview, x_e, u_e, d_e)
        out = self._maps_fn(*[vals[k] for k in self._param_names])
        return tuple(np.array(v) if v.shape[1] > 1 else np.array(v).ravel() for v in out)

    def _build(self) -> None:
        """Build, once, the CasADi functions of the hot path (see the module docstring)."""
        pr, N = self.problem, self.N
        sym = symbolic_parameters(pr, N)
        self._param_names = list(sym)
        C = ca.MX.sym("C", pr.n_u, N)
        W = ca.MX.sym("W", pr.n_d, N)
        e = ca.MX.sym("e", pr.n_x)
        e_u = ca.MX.sym("e_u", pr.n_u)
        z = symbolic_rows(self, C, W, e, e_u, sym)
        c_vec, w_vec = ca.vec(C), ca.vec(W)
        Zc = ca.jacobian(z, c_vec)
        Zw = ca.jacobian(z, w_vec)
        Ze = ca.jacobian(z, e)
        Zu = ca.jacobian(z, e_u)
        z0 = ca.substitute(z, ca.vertcat(c_vec, w_vec, e, e_u),
                           ca.DM.zeros(c_vec.numel() + w_vec.numel() + pr.n_x + pr.n_u))
        params = [sym[k] for k in self._param_names]
        self._maps_fn = ca.Function("rmpc_maps", params, [Zc, z0, Zw, Ze, Zu])
        self._tube_fn = Packed(ca.Function("rmpc_tube_maps", params, [Ze, Zu]).expand())
        rows = self.rows
        n_active = ca.MX.sym("n_active")
        # the rows' bounds are inputs, not constants: a back-off (or any bound change) reuses
        # the same compiled function
        row_lb = ca.MX.sym("row_lb", rows.lb.size)
        row_ub = ca.MX.sym("row_ub", rows.lb.size)
        t_margin = ca.MX.sym("tube_margin", rows.lb.size)
        t_shift = ca.MX.sym("tube_shift", rows.lb.size)
        s = ca.DM(rows.scale)
        margin = ca.mtimes(ca.fabs(Zw), ca.DM(np.tile(self.w_r, N))) + t_margin
        shift = z0 + ca.mtimes(Zw, ca.DM(np.tile(self.w_c, N))) + t_shift
        last = ca.DM(np.where(rows.kind == 0, 0, -1)) + n_active
        inactive = ca.DM(rows.step) > last
        lba = ca.if_else(inactive, -np.inf, (row_lb - shift + margin) / s)
        uba = ca.if_else(inactive, np.inf, (row_ub - shift - margin) / s)
        A = ca.mtimes(ca.diag(1 / s), Zc)
        inputs = [*params, n_active, row_lb, row_ub, t_margin, t_shift]
        # The row construction expands to SX (cheap per instruction); only the QP call stays
        # an MX node. error_on_fail False: an infeasible QP is a result (h_k = 1), read from
        # the function's stats.
        rows_fn = ca.Function("rmpc_rows", inputs, [A, lba, uba, lba - uba]).expand()
        if self.options.compile:
            from ccd.compile import compiled
            rows_fn = compiled(rows_fn)
        # One flat input and one flat output (each numpy <-> CasADi crossing costs tens of
        # microseconds); built directly rather than through Packed so that stats() of this
        # function report the embedded QP's success and status.
        flat_in = ca.MX.sym("z", sum(v.numel() for v in inputs))
        sym_in, offset = [], 0
        for v in inputs:
            sym_in.append(ca.reshape(flat_in[offset:offset + v.numel()], v.size1(), v.size2()))
            offset += v.numel()
        A_s, lba_s, uba_s, gap_s = rows_fn(*sym_in)
        outs = [gap_s]
        if self._qp is not None:
            # an empty band (lba > uba) is reported through the gap; keep the QP well-posed
            sol = self._qp(h=ca.DM(self.H), g=ca.DM.zeros(self.H.shape[0]), a=A_s, lba=lba_s,
                           uba=ca.fmax(uba_s, lba_s))
            az = ca.mtimes(A_s, sol["x"])
            outs = [gap_s, sol["x"], ca.fmax(lba_s - az, az - uba_s)]
        self._step_out = flat_slices([o.numel() for o in outs])
        self._step_fn = FlatCall(ca.Function("rmpc_step", [flat_in], [ca.vertcat(*outs)],
                                             {"error_on_fail": False}))
        self._step_slices = flat_slices([v.numel() for v in inputs])
        self._banner_shown = False

    def _tightened_step(self, lin, K, preview, x_e, u_e, d_e, n_active, state):
        """Call the hot-path function: (gap per row, C, violation per row)."""
        n_rows = self.rows.lb.size
        t_margin = np.zeros(n_rows)
        t_shift = np.zeros(n_rows)
        vals = self.parameters(lin, K, preview, x_e, u_e, d_e)
        args = [vals[k] for k in self._param_names]
        if state.G is not None and state.G.shape[1]:
            t_margin, t_shift = _tube_terms(*self._tube_fn(*args), state)
        z = self._step_fn.input
        for a, sl in zip((*args, n_active, self.rows.lb, self.rows.ub, t_margin, t_shift),
                         self._step_slices, strict=True):
            z[sl] = np.ravel(a, order="F")
        if self._banner_shown:
            flat = self._step_fn.run()
        else:  # qpOASES prints its licence banner on its first solve in a process
            with _quiet_stdout():
                flat = self._step_fn.run()
            self._banner_shown = True
        stats = self._step_fn.stats() if self._qp is not None else {"success": True}
        return [flat[sl] for sl in self._step_out], stats

    # ------------------------------------------------------------------ solvers
    def _solve_nlp(self, lin, K, preview, x_e, u_e, d_e, n_active):
        from ccd.control.rmpc_nlp import RobustMPCNLP
        if self._nlp is None:
            self._nlp = RobustMPCNLP(self)
        return self._nlp.solve(self.parameters(lin, K, preview, x_e, u_e, d_e), n_active)

    def _empty_band(self, gap: np.ndarray) -> str:
        i = int(np.argmax(gap))
        return (f"tightened bounds of {self.rows.labels[i]} are empty (the margin exceeds the "
                f"band by {gap[i]:.4g} range units): W"
                + (" with the back-off" if self.options.backoff else "")
                + " is too large for this step")

    def _diagnose(self, lin, K, preview, x_e, u_e, d_e, n_active, state, status) -> str:
        """Why the QP failed: an empty tightened band, or infeasibility of the rows jointly."""
        Zc, z0, Zw, Ze, Zu = self.row_maps(lin, K, preview, x_e, u_e, d_e)
        t_margin = t_shift = 0.0
        if state.G is not None and state.G.shape[1]:
            t_margin, t_shift = _tube_terms(Ze, Zu, state)
        lo, hi = self.tightened_bounds(z0, Zw, n_active, t_margin, t_shift)
        if np.max(lo - hi) > self.options.check_tol:
            return self._empty_band(lo - hi)
        return f"robust QP infeasible (qpOASES: {status}); {self._conflict(Zc, lo, hi)}"

    def _conflict(self, Zc, lo, hi) -> str:
        """Rows that must give way: min sum(slack) s.t. lo - s <= A C <= hi + s (an LP)."""
        import scipy.optimize
        A = Zc / self.rows.scale[:, None]
        n_rows, n_c = A.shape
        fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
        # variables [C, s]; rows: -A C - s <= -lo (finite lo), A C - s <= hi (finite hi)
        blocks = [np.hstack([-A[fin_lo], -np.eye(n_rows)[fin_lo]]),
                  np.hstack([A[fin_hi], -np.eye(n_rows)[fin_hi]])]
        rhs = np.concatenate([-lo[fin_lo], hi[fin_hi]])
        cost = np.concatenate([np.zeros(n_c), np.ones(n_rows)])
        res = scipy.optimize.linprog(cost, A_ub=np.vstack(blocks), b_ub=rhs,
                                     bounds=[(None, None)] * n_c + [(0, None)] * n_rows,
                                     method="highs")
        if not res.success:
            return "conflicting rows not identified"
        slack = res.x[n_c:]
        worst = np.argsort(slack)[::-1][:3]
        parts = [f"{self.rows.labels[i]} short by {slack[i]:.3g}" for i in worst
                 if slack[i] > self.options.check_tol]
        return "rows in conflict (range units): " + ", ".join(parts)

    def inactive_rows(self, n_active: int) -> np.ndarray:
        """Mask of the rows past the mission's end (shrinking horizon).

        States after horizon step n_active; inputs, rates and path rows after n_active - 1.
        """
        rows = self.rows
        return rows.step > np.where(rows.kind == 0, n_active, n_active - 1)

    def tightened_bounds(self, z0, Zw, n_active, t_margin=0.0, t_shift=0.0):
        """Scaled tightened bounds (numpy) from the row maps; for checks and tests."""
        rows = self.rows
        margin = np.abs(Zw) @ np.tile(self.w_r, self.N) + t_margin
        shift = z0 + Zw @ np.tile(self.w_c, self.N) + t_shift
        lo = (rows.lb - shift + margin) / rows.scale
        hi = (rows.ub - shift - margin) / rows.scale
        inactive = self.inactive_rows(n_active)
        lo[inactive] = -np.inf
        hi[inactive] = np.inf
        return lo, hi

    # ------------------------------------------------------------------ tube
    def _next_state(self, state: RMPCState, lin, K, C, point) -> RMPCState:
        """Propagate the mission tube: e_{k+1} = Phi e_k + E w_k (+ curvature box)."""
        pr = self.problem
        if state.G is None:
            return state
        Phi = lin.A + lin.B @ K
        new = [Phi @ state.G, lin.E * self.w_r[None, :]]
        new_u = [K @ state.G, np.zeros((pr.n_u, pr.n_d))]
        if self._hess is not None:
            # half-widths of the deviations of (x, u, d) over this step, and the second-order
            # remainder 0.5 D'|H_i|D of each state's one-step map
            half = np.concatenate([np.sum(np.abs(state.G), axis=1),
                                   np.sum(np.abs(K @ state.G), axis=1), self.w_r])
            H = self._hess(*point)[0].reshape(pr.n_x, half.size, half.size)
            rho = 0.5 * np.einsum("i,kij,j->k", half, np.abs(H), half)
            new.append(np.diag(rho))
            new_u.append(np.zeros((pr.n_u, pr.n_x)))
        G = np.hstack(new)
        G_u = np.hstack(new_u)
        keep = np.any(G != 0, axis=0) | np.any(G_u != 0, axis=0)
        return RMPCState(G=G[:, keep], G_u=G_u[:, keep],
                         center=Phi @ state.center + lin.E @ self.w_c,
                         center_u=K @ state.center)


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (qpOASES's banner): the library never prints."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # captured stdout (pytest, notebooks)
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def _tube_terms(Ze, Zu, state: RMPCState) -> tuple[np.ndarray, np.ndarray]:
    """Each row's margin ||Ze G + Zu G_u||_1 and shift for the mission tube's zonotope."""
    margin = np.sum(np.abs(Ze @ state.G + Zu @ state.G_u), axis=1)
    return margin, Ze @ state.center + Zu @ state.center_u


def symbolic_parameters(problem: Problem, horizon: int, make=None) -> dict[str, ca.MX]:
    """Symbols of one step's data: linear model, gain, preview, point, path model.

    ``make(name, rows, cols)`` creates each symbol (default ``ca.MX.sym``; the NLP reference
    passes Opti parameters).
    """
    n, m, nd, nh = problem.n_x, problem.n_u, problem.n_d, max(problem.n_path, 1)
    shapes = {"A": (n, n), "B": (n, m), "E": (n, nd), "g": (n, 1), "K": (m, n),
              "dd": (nd, horizon), "x_e": (n, 1), "u_e": (m, 1), "u_prev": (m, 1),
              "h": (nh, 1), "Hx": (nh, n), "Hu": (nh, m), "Hd": (nh, nd)}
    make = make or ca.MX.sym
    return {key: make(key, *shape) for key, shape in shapes.items()}


def symbolic_rows(mpc: RobustMPC, C, W, e, e_u, par) -> ca.MX:
    """Every constraint row of the horizon, by forward simulation of the linear model.

    ``dx_0 = e``; ``du_i = c_i + K dx_i``; ``dx_{i+1} = A dx_i + B du_i + E (dd_i + w_i) + g``;
    the previously applied input is ``u_prev + e_u``. Rows follow ``mpc.rows``.
    """
    pr, N = mpc.problem, mpc.N
    dx = e
    xs, us, rates, paths = [None], [], [], []
    u_last = par["u_prev"] + e_u
    for i in range(N):
        du = C[:, i] + ca.mtimes(par["K"], dx)
        u = par["u_e"] + du
        us.append(u)
        rates.append(u - u_last)
        u_last = u
        dist = par["dd"][:, i] + W[:, i]
        if pr.n_path:
            paths.append(par["h"] + ca.mtimes(par["Hx"], dx) + ca.mtimes(par["Hu"], du)
                         + ca.mtimes(par["Hd"], dist))
        dx = (ca.mtimes(par["A"], dx) + ca.mtimes(par["B"], du) + ca.mtimes(par["E"], dist)
              + par["g"])
        xs.append(par["x_e"] + dx)
    groups = (xs, us, rates, paths)
    rows = mpc.rows
    return ca.vertcat(*(groups[kd][i][j] for kd, j, i in
                        zip(rows.kind, rows.signal, rows.step, strict=True)))


def _hessians(problem: Problem, F: ca.Function) -> ca.Function:
    """(x, u, d, p) -> Hessians of each state's one-step map in z = (x, u, d), stacked."""
    x, u = ca.SX.sym("x", problem.n_x), ca.SX.sym("u", problem.n_u)
    d, p = ca.SX.sym("d", problem.n_d), ca.SX.sym("p", problem.n_p)
    z = ca.vertcat(x, u, d)
    xn = F(x, u, d, p)
    H = ca.vertcat(*(ca.vec(ca.hessian(xn[i], z)[0]) for i in range(problem.n_x)))
    return ca.Function("one_step_hessians", [x, u, d, p], [H])
