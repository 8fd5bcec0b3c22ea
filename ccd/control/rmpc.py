"""Robust min-max MPC of Nash, Pangborn, Jain (Eq. 5), solved exactly as one QP per step.

A composition of the pieces in this package: the sampled plant's linearisation at
(x_e, u_e, d_e) = (x_k, u_{k-1}, d_k) (``ccd.model.plant``), the LQR gain of the controllable
subsystem (``ccd.control.gain``), the robust rows (``ccd.control.rows``), the mission tube
(``ccd.control.tube``) and the tightened QP (``ccd.control.qp``). The policy over the horizon
is du_i = c_i + K dx_i; the QP minimises sum c_i' R c_i subject to every row for all W.

``tube="mission"`` (beyond the paper) also tightens every row by the deviation that the
deployed schedule can have accumulated before step k (docs/robust-mpc.md).

The end of the mission is handled by a shrinking horizon: at step k only the
min(N_p, n_steps - k) rows inside the mission are constrained (the preview past the end is held
at the last sample and constrains nothing).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ccd.control.gain import LQRGain
from ccd.control.protocol import ControllerOptions, StepOutcome, register_controller
from ccd.control.qp import QPSolver, RobustQP
from ccd.control.rows import row_groups, row_layout, step_parameters, step_parameters_tv
from ccd.control.scaling import signal_ranges, weights
from ccd.control.tube import Tube, empty_tube, hessians_function, propagate, tube_terms
from ccd.errors import NotStabilizableError, ProblemDefinitionError, unknown_name
from ccd.linalg import Decomposition
from ccd.model.plant import Packed, SampledPlant, linearize
from ccd.model.problem import Problem
from ccd.options import option

__all__ = ["RMPCOptions", "RobustMPC", "RMPCState", "resolve_compile"]


def resolve_compile(value: bool | None) -> bool:
    """Return the effective ``compile`` option (None: ``ccd.compile.default_compile()``).

    An explicit True without a C compiler is False in effect (and so recorded).
    """
    from ccd.compile import compiler_available, default_compile
    if value is None:
        return default_compile()
    return bool(value) and compiler_available() is not None


@dataclass(frozen=True)
class RMPCOptions(ControllerOptions):
    """Options of the robust MPC (``controller.*``).

    Parameters
    ----------
    horizon : int
        Prediction horizon N_p (samples); default 10.
    solver : {"qpoases", "ipopt"}
        ``"qpoases"``: the exact QP through CasADi's conic interface (default, fast);
        ``"ipopt"``: the same robust problem built symbolically in CasADi Opti and solved by
        IPOPT (the paper's YALMIP + IPOPT route; a reference, tens of times slower).
    tube : {"horizon", "mission"}
        ``"horizon"``: robust over the N_p-step horizon only (the paper, Eq. 5).
        ``"mission"``: also robust to the deviation accumulated since the mission began.
    bryson : bool
        Scale the LQR and rMPC weights by the signals' ranges (Bryson's rule): Q_ii =
        q_i / range(x_i)^2, R_jj = r_j / range(u_j)^2. With ``False`` the weights are the raw
        multipliers (docs/robust-mpc.md: unscaled weights saturate the deployed loop).
    lqr_q, lqr_r, cost_r : mapping name -> float, optional
        Multipliers of the LQR state weights, LQR input weights and the rMPC effort weights
        R of J_u = sum c_i' R c_i (default 1 for every signal; lqr_r and cost_r > 0).
    check_tol : float
        Largest violation (in units of each row's range) accepted when the returned C is
        checked against the tightened rows; above it the step is infeasible.
    curvature : bool
        ``tube="mission"`` only: add to the tube, every step, a box for the linearisation
        error, 0.5 D'|H_i|D per state i with H_i the Hessian of the one-step map in (x, u, d)
        at the design run and D the tube's half-widths (an estimate). Off by default
        (docs/robust-mpc.md).
    backoff : mapping name -> (float, float), optional
        Extra tightening of every predicted row of a group, (lower, upper) in the row's units
        (a single float: both sides). Groups: a state or input name, ``"rate NAME"``,
        ``"path NAME"``, an algebraic state's name, ``"terminal NAME"``. rCCD's ``calibrate``
        sizes them (docs/robust-mpc.md).
    linearization : {"step", "trajectory"}
        ``"step"``: one linearisation at (x_k, u_{k-1}, d_k) held over the horizon (Alg. 1);
        ``"trajectory"``: one per horizon step, at the points of the previous step's plan
        (its inputs shifted by one, the states re-simulated on the nonlinear plant from x_k
        under the previewed loads), so the rows follow the plant's nonlinearity along the
        horizon; still one QP per step. The feedback gain is the LQR gain of the first
        point's model. What linearisation error remains is the back-off's to cover
        (``calibrate``; docs/robust-mpc.md).
    output_cost : mapping name -> float, optional
        A quadratic stage cost on named rows, added to the effort cost: sum over the horizon
        of q (y / scale)^2 for each named row group y (a state, an input, ``"path NAME"``, an
        algebraic state; scale as the rows': a state's range, ...), at the centre of W. So
        closed-loop performance (a body's acceleration, a temperature's deviation) enters the
        controller as well as the design. Default none: the paper's effort cost alone.
    compile : bool, optional
        Compile the per-step CasADi functions to C (cached on disk, ``ccd.compile``).
        Default None: when a C compiler is found, unless the environment sets
        ``CCD_COMPILE=0`` (which changes this default only); the effective value is recorded
        in a result's ``stats["options"]``.
    """

    horizon: int = option(10, lo=1)
    solver: Literal["qpoases", "ipopt"] = "qpoases"
    tube: Literal["horizon", "mission"] = "horizon"
    bryson: bool = True
    lqr_q: Mapping[str, float] | None = None
    lqr_r: Mapping[str, float] | None = None
    cost_r: Mapping[str, float] | None = None
    check_tol: float = option(1e-8, lo=0.0, lo_open=True)
    curvature: bool = False
    backoff: Mapping[str, float | tuple[float, float]] | None = None
    compile: bool | None = None
    linearization: Literal["step", "trajectory"] = "step"
    output_cost: Mapping[str, float] | None = None

    def check(self) -> None:
        """Back-off values: a float >= 0 or a pair of them."""
        for key, value in dict(self.backoff or {}).items():
            _backoff_pair(key, value)
        for name in ("lqr_r", "cost_r"):
            for key, value in dict(getattr(self, name) or {}).items():
                if not value > 0:
                    raise ProblemDefinitionError(
                        f"option {name}[{key!r}] = {value!r}; expected a number > 0 (R must "
                        "be positive definite).")
        for key, value in dict(self.output_cost or {}).items():
            if not value >= 0:
                raise ProblemDefinitionError(
                    f"option output_cost[{key!r}] = {value!r}; expected a number >= 0.")
        for key, value in dict(self.lqr_q or {}).items():
            if value < 0:
                raise ProblemDefinitionError(
                    f"option lqr_q[{key!r}] = {value!r}; expected a number >= 0.")

    def backoffs(self, problem: Problem) -> dict[str, tuple[float, float]]:
        """Back-offs (lower, upper) per row group, in the rows' units.

        The row groups are those of ``ccd.control.rows.row_groups``: a state, an input,
        ``"rate NAME"``, ``"path NAME"``, an algebraic state, ``"terminal NAME"``.

        Raises
        ------
        UnknownNameError
            For a key that names no row group of the problem.
        """
        groups = row_groups(problem)
        out = {}
        for key, value in dict(self.backoff or {}).items():
            if key not in groups:
                raise unknown_name("backoff row", key, groups)
            out[key] = tuple(float(v) for v in _backoff_pair(key, value))
        return out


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
    """Explicit controller state.

    Attributes
    ----------
    decomposition : Decomposition or None
        The last step's staircase decomposition (reused while it holds).
    tube : Tube or None
        The mission tube (``tube="mission"``); None for the paper's horizon tube.
    qp : QPSolver or None
        This mission's qpOASES instance, which hot-starts each step's QP from the last one
        (a fresh one per mission: ``RobustQP.new_solver``); None with ``solver="ipopt"``.
    plan : ndarray (N_p, n_u) or None
        ``linearization="trajectory"``: the inputs the last step planned for the next N_p
        steps (shifted by one, the last repeated); None before the first step.
    """

    decomposition: Decomposition | None = None
    tube: Tube | None = None
    qp: QPSolver | None = None
    plan: np.ndarray | None = None


class RobustMPC:
    """The robust MPC inner controller (see the module docstring).

    Parameters
    ----------
    problem : Problem
    options : RMPCOptions
    plant : SampledPlant, optional
        The sampled plant (default: RK4, ``SampledPlant(problem)``).
    """

    def __init__(self, problem: Problem, options: RMPCOptions | None = None,
                 plant: SampledPlant | None = None) -> None:
        opt = options or RMPCOptions()
        if opt.solver == "ipopt" and (opt.tube != "horizon" or opt.linearization != "step"):
            raise ProblemDefinitionError(
                "solver='ipopt' (the NLP reference) supports tube='horizon' and "
                "linearization='step' only; use solver='qpoases' for the others.")
        self.problem, self.options = problem, opt
        self.plant = plant or SampledPlant(problem)
        self.compile = resolve_compile(opt.compile)
        self.N = opt.horizon
        self.lin = Packed(self.plant.lin, compile=self.compile)
        self.F_step = Packed(self.plant.F, compile=self.compile)
        self._hess = (Packed(hessians_function(problem, self.plant.F))
                      if opt.tube == "mission" and opt.curvature else None)
        self.x_range = signal_ranges(problem.lb("states"), problem.ub("states"))
        self.u_range = signal_ranges(problem.lb("inputs"), problem.ub("inputs"))
        self.Q = np.diag(weights(problem, "states", opt.lqr_q, self.x_range, opt.bryson,
                                 "lqr_q"))
        self.R = np.diag(weights(problem, "inputs", opt.lqr_r, self.u_range, opt.bryson,
                                 "lqr_r"))
        self.R_cost = weights(problem, "inputs", opt.cost_r, self.u_range, opt.bryson, "cost_r")
        self.w_c = 0.5 * (problem.w_lb + problem.w_ub)
        self.w_r = 0.5 * (problem.w_ub - problem.w_lb)
        groups = row_groups(problem)
        for key in dict(opt.output_cost or {}):
            if key not in groups or key.startswith(("rate ", "terminal ")):
                raise unknown_name("output_cost row", key, [g for g in groups if not
                                                             g.startswith(("rate ", "terminal "))])
        cost = dict(opt.output_cost or {})
        self.rows = row_layout(problem, self.N, self.x_range, self.u_range,
                               opt.backoffs(problem), keep=frozenset(cost))
        row_cost = np.array([cost.get(g, 0.0) for g in self.rows.groups]) if cost else None
        self.lqr = LQRGain(problem.n_x, problem.n_u, self.Q, self.R, self.x_range,
                           self.u_range, self.compile)
        self.time_varying = opt.linearization == "trajectory"
        self.qp = RobustQP(problem, self.rows, self.N, self.R_cost, self.w_c, self.w_r,
                           with_qp=opt.solver == "qpoases", compile=self.compile,
                           time_varying=self.time_varying, row_cost=row_cost)
        if row_cost is not None and opt.solver == "ipopt":
            raise ProblemDefinitionError(
                "option output_cost needs solver='qpoases' (the NLP reference minimises the "
                "effort cost only).")
        self._no_tube = np.zeros(self.rows.size)
        self._no_tube.setflags(write=False)
        self._nlp = None
        if opt.solver == "ipopt":
            from ccd.control.rmpc_nlp import RobustMPCNLP
            self._nlp = RobustMPCNLP(problem, self.rows, self.N, self.R_cost, self.w_c,
                                     self.w_r)

    # ------------------------------------------------------------------ protocol
    def initial_state(self, x0: np.ndarray, u0: np.ndarray, p: np.ndarray) -> RMPCState:
        """Return the start state: a fresh QP instance and the tube.

        No tube for tube="horizon", an empty one for "mission" (the deployed loop starts
        exactly at x0).
        """
        tube = (empty_tube(self.problem.n_x, self.problem.n_u)
                if self.options.tube == "mission" else None)
        return RMPCState(tube=tube, qp=self.qp.new_solver())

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
        pr, opt = self.problem, self.options
        x = np.asarray(x, float)
        u_e = np.asarray(u_prev, float)
        d_e = preview[0]
        if self.time_varying:
            lins, x_bar, u_bar, end = self._plan(k, x, u_e, preview, p, state.plan)
            lin = lins[0]
        else:
            lin = linearize(self.lin, x, u_e, d_e, p)

        def fail(reason, K=None, **info):
            K = np.zeros((pr.n_u, pr.n_x)) if K is None else K
            return StepOutcome(False, reason, u_e, np.zeros(pr.n_u), K, x, u_e, info), state
        if not (np.all(np.isfinite(lin.A)) and np.all(np.isfinite(lin.g))):
            return fail("linearisation is not finite at this point")
        if self.time_varying and not all(np.all(np.isfinite(v.A)) and np.all(np.isfinite(v.g))
                                         and np.all(np.isfinite(v.h)) for v in lins):
            return fail("linearisation is not finite along the plan (the plan leaves the "
                        "plant's domain)")
        try:
            K, n_c, dec = self.lqr.gain(lin, state.decomposition)
        except NotStabilizableError as exc:
            return fail(f"LQR: {exc}")
        n_active = min(self.N, pr.n_steps - k)
        terminal_step = pr.n_steps - k if pr.n_terminal and pr.n_steps - k <= self.N else -1
        if self.time_varying:
            args = self.qp.args(step_parameters_tv(pr, lins, K, x_bar, u_bar,
                                                   np.asarray(u_prev, float), end))
        else:
            args = self.qp.args(step_parameters(pr, lin, K, preview, x, u_e, d_e))
        t_margin = t_shift = self._no_tube
        if state.tube is not None and state.tube.G.shape[1]:
            t_margin, t_shift = tube_terms(*self.qp.tube_maps(args), state.tube)
        A, lba, uba, gap = self.qp.tighten(args, n_active, terminal_step, self.rows.lb,
                                           self.rows.ub, t_margin, t_shift)
        if np.isnan(self.qp.last_output()).any():  # NaN rows (inf bounds are inactive rows)
            return fail("the robust rows are not finite at this point", K, n_controllable=n_c)
        if np.max(gap) > opt.check_tol:
            return fail(self._empty_band(gap), K, n_controllable=n_c)
        if self._nlp is None:
            C, stats = state.qp.solve() if state.qp.bound else state.qp.solve(A, lba, uba)
            status = str(stats.get("return_status", ""))
            if not stats.get("success", False):  # diagnose on the slow path
                why = self._diagnose(args, n_active, t_margin, t_shift, status, terminal_step)
                return fail(why, K, n_controllable=n_c)
            az = A @ C
            viol_rows = np.maximum(lba - az, az - uba)
        else:
            C, _, status = self._nlp.solve(step_parameters(pr, lin, K, preview, x, u_e, d_e),
                                           n_active, terminal_step)
            viol_rows = None
        if C is None or not np.all(np.isfinite(C)):
            return fail(f"{opt.solver}: {status}", K, n_controllable=n_c)
        if viol_rows is None:
            Zc, _, lo, hi = self._bounds(args, n_active, t_margin, t_shift, terminal_step)
            z = Zc @ C / self.rows.scale
            viol_rows = np.maximum(lo - z, z - hi)
        viol = float(np.max(viol_rows))
        if viol > opt.check_tol:
            worst = int(np.argmax(viol_rows))
            return fail(f"robust problem infeasible: the {opt.solver} solution violates "
                        f"{self.rows.labels[worst]} by {viol:.3g} range units", K,
                        n_controllable=n_c, violation=viol)
        c0 = C[: pr.n_u]
        outcome = StepOutcome(True, "", u_e + c0, c0, K, x, u_e,
                              {"status": status, "violation": viol, "n_controllable": n_c,
                               "cost": self._cost(C), "C": C})
        tube = state.tube
        if tube is not None:
            tube = self._next_tube(tube, lin, K, (x, u_e + c0, d_e, p))
        plan = None
        if self.time_varying:  # the inputs planned for the next steps, shifted by one
            planned = u_e + C.reshape(self.N, pr.n_u)
            plan = np.vstack([planned[1:], planned[-1:]])
        return outcome, RMPCState(decomposition=dec, tube=tube, qp=state.qp, plan=plan)

    # ------------------------------------------------------------------ helpers
    def _cost(self, C) -> float:
        """Return the QP's objective at C (without the output cost's constant)."""
        if not self.qp.variable_cost:
            return float(C @ (self.qp.H / 2) @ C)
        H, g = self.qp.cost()
        return float(C @ (H / 2) @ C + g @ C)

    def _plan(self, k, x, u_prev, preview, p, plan):
        """Linearisations along the plan.

        The plan's inputs (u_prev held at the first step) and its states re-simulated on the
        nonlinear plant from x under the previewed loads.
        """
        pr, N = self.problem, self.N
        u_bar = np.tile(u_prev, (N, 1)) if plan is None else np.asarray(plan, float)
        x_bar = np.empty((N + 1, pr.n_x))
        x_bar[0] = x
        for i in range(N):
            x_bar[i + 1] = self.F_step(x_bar[i], u_bar[i], preview[i], p)[0].ravel()
        lins = [linearize(self.lin, x_bar[i], u_bar[i], preview[i], p) for i in range(N)]
        end = None
        remaining = pr.n_steps - k
        if pr.n_terminal and remaining <= N:  # the terminal rows' model at the mission's end
            i = remaining - 1
            end = linearize(self.lin, x_bar[i + 1], u_bar[i], preview[i], p)
        return lins, x_bar, u_bar, end


    def row_maps(self, lin, K, preview, x_e, u_e, d_e):
        """Every row as ``z = Zc C + z0 + Zw W + Ze e + Zu e_u`` (numpy); for inspection."""
        return self.qp.row_maps(self.qp.args(step_parameters(self.problem, lin, K, preview,
                                                             x_e, u_e, d_e)))

    def gain(self, lin, last: Decomposition | None = None):
        """Gain at a linearisation: (K, n_controllable, decomposition used)."""
        return self.lqr.gain(lin, last)

    def _bounds(self, args, n_active, t_margin, t_shift, terminal_step=-1):
        Zc, z0, Zw, _, _ = self.qp.row_maps(args)
        lo, hi = self.qp.tightened_bounds(z0, Zw, n_active, self.rows.lb, self.rows.ub,
                                          t_margin, t_shift, terminal_step)
        return Zc, z0, lo, hi

    def _empty_band(self, gap: np.ndarray) -> str:
        i = int(np.argmax(gap))
        return (f"tightened bounds of {self.rows.labels[i]} are empty (the margin exceeds the "
                f"band by {gap[i]:.4g} range units): W"
                + (" with the back-off" if self.options.backoff else "")
                + " is too large for this step")

    def _diagnose(self, args, n_active, t_margin, t_shift, status, terminal_step=-1) -> str:
        """Why the QP failed: an empty tightened band, or infeasibility of the rows jointly."""
        Zc, _, lo, hi = self._bounds(args, n_active, t_margin, t_shift, terminal_step)
        if np.max(lo - hi) > self.options.check_tol:
            return self._empty_band(lo - hi)
        return (f"robust QP infeasible (qpOASES: {status}); "
                f"{self.qp.conflict(Zc, lo, hi, self.options.check_tol)}")

    def _next_tube(self, tube: Tube, lin, K, point) -> Tube:
        """e_{k+1} = Phi e_k + E w_k (+ the curvature box when asked)."""
        pr = self.problem
        extra = None
        if self._hess is not None:
            # half-widths of the deviations of (x, u, d) over this step, and the second-order
            # remainder 0.5 D'|H_i|D of each state's one-step map
            half = np.concatenate([np.sum(np.abs(tube.G), axis=1),
                                   np.sum(np.abs(K @ tube.G), axis=1), self.w_r])
            H = self._hess(*point)[0].reshape(pr.n_x, half.size, half.size)
            extra = 0.5 * np.einsum("i,kij,j->k", half, np.abs(H), half)
        return propagate(tube, lin.A + lin.B @ K, K, lin.E, self.w_c, self.w_r, extra)


def _make(problem: Problem, options: RMPCOptions, plant: SampledPlant) -> RobustMPC:
    return RobustMPC(problem, options, plant)


register_controller("rmpc", _make, RMPCOptions)
