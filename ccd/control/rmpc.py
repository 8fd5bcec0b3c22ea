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

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from ccd.control.fused import FusedStep
from ccd.control.gain import RANK_TOL, RICCATI_TOL, LQRGain
from ccd.control.protocol import StepOutcome, register_controller
from ccd.control.qp import DUAL_ACTIVE_SET, STATELESS, QPSolver, RobustQP, conic_function
from ccd.control.rmpc_options import RMPCOptions, resolve_compile, resolve_tube_kernel
from ccd.control.rows import (
    plan_linearizations,
    row_groups,
    row_layout,
    step_parameters,
    step_parameters_tv,
)
from ccd.control.scaling import signal_ranges, weights
from ccd.control.tube import (
    Tube,
    curvature_box,
    empty_tube,
    hessians_function,
    propagate,
    terms_kernel,
    tube_terms,
)
from ccd.control.tube_steps import TubeSteps
from ccd.control.unrolled import StepBlock, UnrolledSteps
from ccd.errors import NotStabilizableError, ProblemDefinitionError, unknown_name
from ccd.linalg import Decomposition
from ccd.model.plant import Packed, SampledPlant, linearize
from ccd.model.problem import Problem

__all__ = ["RMPCOptions", "RobustMPC", "RMPCState", "resolve_compile"]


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
        This mission's QP solver instance (qpOASES hot-starts each step's QP from the last one)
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
                "linearization='step' only; use solver='daqp' or 'qpoases' for the others.")
        self.problem, self.options = problem, opt
        self.plant = plant or SampledPlant(problem)
        self.compile = resolve_compile(opt.compile)
        # the mission tube's margins: the compiled kernel (built here, before any step) or numpy
        self.tube_kernel = resolve_tube_kernel(opt)
        self._terms = terms_kernel(self.tube_kernel)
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
        # the loads that add generators to the mission tube: a nonzero half-width, and a
        # column of E that is not structurally zero (a load that enters no state's equation,
        # only a path row, say); the same choice on both paths, made once
        E_pattern = np.array(ca.DM(self.plant.lin.sparsity_out("E"), 1))
        self._w_keep = (self.w_r != 0) & E_pattern.any(axis=0)
        self._w_all = bool(self._w_keep.all())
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
                           qp_solver=None if opt.solver == "ipopt" else opt.solver,
                           compile=self.compile,
                           time_varying=self.time_varying, row_cost=row_cost,
                           check_tol=opt.check_tol)
        if row_cost is not None and opt.solver == "ipopt":
            raise ProblemDefinitionError(
                "option output_cost needs solver='daqp' or 'qpoases' (the NLP reference "
                "minimises the effort cost only).")
        # the fused step (one compiled call) serves linearization="step" on an SX plant; with
        # an output cost and the mission tube the cost's gradient depends on the tube's
        # shift, which the fused call does not take: those steps go step by step
        self._fusable = (opt.solver != "ipopt" and not self.time_varying
                         and self.plant.lin.is_a("SXFunction")
                         and not (self.qp.variable_cost and opt.tube == "mission"))
        # built on first use per controllable dimension and never changed after: a memo of
        # pure functions, not state (as LQRGain's)
        self._fused: dict[int, FusedStep] = {}
        # several steps and the plant between them as one call (ccd.control.unrolled): the
        # paper's horizon tube with a stateless dual QP solver and a constant QP cost
        self._unrollable = (self._fusable and opt.tube == "horizon"
                            and opt.solver in STATELESS & DUAL_ACTIVE_SET
                            and not self.qp.variable_cost)
        self._unrolled: dict[int, UnrolledSteps | TubeSteps] = {}
        # the mission tube's steps, the tube in numpy between two calls a step
        # (ccd.control.tube_steps): the same solver and cost conditions; both kinds are
        # memoised in _unrolled (one controller has one tube)
        self._tube_steps = (self._fusable and opt.tube == "mission"
                            and opt.solver in STATELESS & DUAL_ACTIVE_SET
                            and not self.qp.variable_cost)
        self._h_half = np.diag(self.qp.H) / 2
        self._dual_qp = opt.solver in DUAL_ACTIVE_SET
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
        n_active = min(self.N, pr.n_steps - k)
        terminal_step = pr.n_steps - k if pr.n_terminal and pr.n_steps - k <= self.N else -1
        fused = self._fused_step(x, u_e, preview, p, state, n_active, terminal_step)
        if fused is not None:
            lin, K, dec = fused, fused.K, state.decomposition  # lin: its A, B, E, g
            n_c = dec.n_controllable
        elif self.time_varying:
            lins, x_bar, u_bar, end = self._plan(k, x, u_e, preview, p, state.plan)
            lin = lins[0]
        else:
            lin = linearize(self.lin, x, u_e, d_e, p)

        def fail(reason, K=None, **info):
            K = np.zeros((pr.n_u, pr.n_x)) if K is None else K
            return StepOutcome(False, reason, u_e, np.zeros(pr.n_u), K, x, u_e, info), state
        if fused is None:
            if not (np.all(np.isfinite(lin.A)) and np.all(np.isfinite(lin.g))):
                return fail("linearisation is not finite at this point")
            if self.time_varying and not all(
                    np.all(np.isfinite(v.A)) and np.all(np.isfinite(v.g))
                    and np.all(np.isfinite(v.h)) for v in lins):
                return fail("linearisation is not finite along the plan (the plan leaves the "
                            "plant's domain)")
            try:
                K, n_c, dec = self.lqr.gain(lin, state.decomposition)
            except NotStabilizableError as exc:
                return fail(f"LQR: {exc}")
        if not self.time_varying:
            def make_args():
                return self.qp.args(step_parameters(pr, lin, K, preview, x, u_e, d_e))
        else:
            def make_args():
                return self.qp.args(step_parameters_tv(pr, lins, K, x_bar, u_bar, u_e, end))
        t_margin = t_shift = self._no_tube
        if fused is not None:
            lba, uba = fused.lba, fused.uba
            if state.tube is not None and state.tube.n_g:
                # the tightened bounds are affine in the tube's margin and shift
                t_margin, t_shift = tube_terms(fused.Z, state.tube, kernel=self._terms)
                lba = lba + (t_margin - t_shift) / self.rows.scale
                uba = uba - (t_margin + t_shift) / self.rows.scale
            A, lba, uba, gap = self.qp.qp_rows(fused.a, lba, uba)
            H, g = fused.H, fused.h_g
            args = None
        else:
            args = make_args()
            if state.tube is not None and state.tube.n_g:
                t_margin, t_shift = tube_terms(np.hstack(self.qp.tube_maps(args)), state.tube,
                                                kernel=self._terms)
            A, lba, uba, gap = self.qp.tighten(args, n_active, terminal_step, self.rows.lb,
                                               self.rows.ub, t_margin, t_shift)
            H, g = self.qp.cost() if self.qp.variable_cost else (None, None)
        # NaN rows (inf bounds are inactive rows: a sum is NaN only with a NaN), or a bound at
        # the wrong infinity (a row that overflowed)
        lb_sum, ub_sum = lba.sum(), uba.sum()  # +inf (-inf) only with an entry there
        if (np.isnan(A.sum()) or np.isnan(lb_sum) or np.isnan(ub_sum) or lb_sum == np.inf
                or ub_sum == -np.inf):
            return fail("the robust rows are not finite at this point", K, n_controllable=n_c)
        if np.max(gap) > opt.check_tol:
            return fail(self._empty_band(gap), K, n_controllable=n_c)
        status, accepted = "", False
        if self._nlp is None:
            C = state.qp.solve(A, lba, uba, H, g)
            az = A @ C
            viol = float(np.max(np.maximum(lba - az, az - uba)))  # NaN when C is
            # a dual active-set solution inside every row is optimal (and finite: a NaN or an
            # infinite C makes viol NaN)
            accepted = viol <= opt.check_tol and self._dual_qp
            if not accepted:
                stats = state.qp.stats()
                status = str(stats.get("return_status", ""))
                if not stats.get("success", False):  # why: the rows in conflict (an LP)
                    why = self.qp.conflict(A, lba, uba, opt.check_tol)
                    return fail(f"robust QP infeasible ({opt.solver}: {status}); {why}", K,
                                n_controllable=n_c)
                viol_rows = np.maximum(lba - az, az - uba)
        else:
            C, _, status = self._nlp.solve(step_parameters(pr, lin, K, preview, x, u_e, d_e),
                                           n_active, terminal_step)
            if C is not None and np.all(np.isfinite(C)):
                Zc, _, lo, hi = self._bounds(args, n_active, t_margin, t_shift, terminal_step)
                z = Zc @ C / self.rows.scale
                viol_rows = np.maximum(lo - z, z - hi)
                viol = float(np.max(viol_rows))
        if not accepted and (C is None or not np.all(np.isfinite(C))):
            return fail(f"{opt.solver}: {status}", K, n_controllable=n_c)
        if not accepted and viol > opt.check_tol:
            worst = int(np.argmax(viol_rows))
            return fail(f"robust problem infeasible: the {opt.solver} solution violates "
                        f"{self.rows.labels[worst]} by {viol:.3g} range units", K,
                        n_controllable=n_c, violation=viol)
        c0 = C[: pr.n_u]
        outcome = StepOutcome(True, "", u_e + c0, c0, K, x, u_e,
                              {"status": status, "violation": viol, "n_controllable": n_c,
                               "cost": self._cost(C, H, g), "C": C})
        tube = state.tube
        if tube is not None:
            maps = ((fused.PhiK, fused.Ew_c, fused.EW) if fused is not None else
                    (np.vstack([lin.A + lin.B @ K, K]), lin.E @ self.w_c, lin.E * self.w_r))
            tube = self._next_tube(tube, *maps, K, (x, u_e + c0, d_e, p))
        plan = None
        if self.time_varying:  # the inputs planned for the next steps, shifted by one
            planned = u_e + C.reshape(self.N, pr.n_u)
            plan = np.vstack([planned[1:], planned[-1:]])
        return outcome, RMPCState(decomposition=dec, tube=tube, qp=state.qp, plan=plan)

    def run_steps(self, k: int, x: np.ndarray, u_prev: np.ndarray, previews: np.ndarray,
                  D: np.ndarray, p: np.ndarray, state: RMPCState
                  ) -> tuple[StepBlock | None, RMPCState]:
        """Take steps k, k + 1, ... on the nominal plant x_{j+1} = F(x_j, u_j, D_j, p) at once.

        Optional part of the controller protocol (the evaluator's fast path): with the
        horizon tube up to ten steps in one call (``ccd.control.unrolled``), with the mission
        tube up to ``tube_steps.RUN_STEPS`` steps of two calls each, the tube propagated in
        numpy between them (``ccd.control.tube_steps``). Each step is exactly what
        :meth:`step` would return; the block stops before the first step :meth:`step` must
        take itself (a new decomposition, an infeasible or doubtful QP: ``declined``). The
        state is returned with the tube after the block's last step: a caller that keeps fewer
        of its steps (a state out of its bounds) ends the mission there. None where the call
        does not apply (then :meth:`step` takes step k). ``previews`` (n_steps, N_p, n_d) and
        ``D`` (n_steps, n_d): every step's preview and nominal disturbance, as :meth:`step`
        and the plant get them.
        """
        dec = state.decomposition
        if (not (self._unrollable or self._tube_steps) or dec is None or not dec.n_controllable
                or type(self).step is not RobustMPC.step):  # a subclass's step is its own
            return None, state
        fn = self._unrolled.get(dec.n_controllable)
        if fn is None:  # (the fused step has no cost outputs here: see _unrollable)
            pr, qp = self.problem, self.qp
            qp_fn = conic_function(qp.n_var, qp.n_rows, self.options.solver,
                                   self.options.check_tol)
            sizes = (pr.n_x, pr.n_u, pr.n_d, pr.n_p, self.N)
            fused = self._fused_fn(dec.n_controllable)
            fn = (UnrolledSteps(fused, qp_fn, qp.H, self.F_step.fn, sizes, self.compile)
                  if self._unrollable else
                  TubeSteps(fused, qp_fn, qp.H, self.F_step.fn, self.rows.scale, sizes,
                            self.compile, self._terms))
            self._unrolled[dec.n_controllable] = fn
        if self._unrollable:
            return fn.run(self.problem, k, x, u_prev, previews, D, p, dec, self.rows,
                          self.options.check_tol), state
        block, tube = fn.run(self.problem, k, x, u_prev, previews, D, p, dec, self.rows,
                             self.options.check_tol, state.tube, self._next_tube)
        return block, replace(state, tube=tube)

    # ------------------------------------------------------------------ helpers
    def _cost(self, C, H=None, g=None) -> float:
        """Return the QP's objective at C (without the output cost's constant)."""
        if H is None:  # H is diagonal: C' H C / 2 = sum(h_i c_i^2) / 2
            return float(self._h_half @ (C * C))
        return float(C @ (H / 2) @ C + g @ C)

    def _fused_step(self, x, u_e, preview, p, state: RMPCState, n_active: int,
                    terminal_step: int):
        """Return the step in one compiled call (``ccd.control.fused``), or None.

        None when the last decomposition no longer holds (the step-by-step path then redoes
        it) or the call does not apply.
        """
        dec = state.decomposition
        if not self._fusable or dec is None or not dec.n_controllable:
            return None
        fn = self._fused_fn(dec.n_controllable)
        out = fn(x, u_e, preview, p, dec, n_active, terminal_step, self.rows.lb, self.rows.ub)
        # a sum is finite only when every term is (an overflow falls back too: the pieces
        # then check each entry)
        if not (out.coupling <= RANK_TOL and out.residual <= RICCATI_TOL
                and np.isfinite(out.A.sum() + out.g.sum())):
            return None
        return out

    def _fused_fn(self, n_c: int) -> FusedStep:
        """Return the fused step for n_c controllable directions (built on first use)."""
        fn = self._fused.get(n_c)
        if fn is None:
            fn = FusedStep(self.problem, self.plant.lin, self.qp, n_c, self.lqr.weights,
                           tube=self.options.tube == "mission", compile=self.compile)
            self._fused[n_c] = fn
        return fn

    def _plan(self, k, x, u_prev, preview, p, plan):
        """Linearisations along the plan (``ccd.control.rows.plan_linearizations``)."""
        return plan_linearizations(self.problem, self.lin, self.F_step, self.N, k, x, u_prev,
                                   preview, p, plan)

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

    def _next_tube(self, tube: Tube, PhiK, Ew_c, EW, K, point) -> Tube:
        """e_{k+1} = Phi e_k + E w_k (+ the curvature box when asked).

        ``PhiK`` = [A + B K; K], ``Ew_c`` = E w_c, ``EW`` = E diag(w_r); ``point`` (x, u, d_e,
        p) the step's (for the curvature box).
        """
        extra = (None if self._hess is None else
                 curvature_box(tube, K, self.w_r, self._hess(*point)[0], self.problem.n_x))
        new = EW if self._w_all else EW[:, self._w_keep]
        return propagate(tube, PhiK, Ew_c, new, extra)


def _make(problem: Problem, options: RMPCOptions, plant: SampledPlant) -> RobustMPC:
    return RobustMPC(problem, options, plant)


register_controller("rmpc", _make, RMPCOptions)
