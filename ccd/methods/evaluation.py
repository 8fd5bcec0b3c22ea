"""One rCCD evaluation (the inner loop of Alg. 1): pure, a function of its decision vector.

For z = (p, x_0, u_0) and k = 0 .. n_t - 1: the inner controller's step at (x_k, u_{k-1}) with
the nominal preview, u_k = c_0 + u_e applied to the nonlinear plant under the nominal
disturbance, and x_{k+1} required inside the state bounds. The evaluation stops at the first
infeasible step. The controller state starts afresh at every evaluation and is threaded
through the steps, so an evaluation gives bitwise the same numbers whatever was evaluated
before it and in whichever process.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ccd.control.policy import AffineSchedule
from ccd.control.protocol import CONTROLLERS
from ccd.control.rmpc import resolve_compile
from ccd.control.scaling import signal_ranges
from ccd.model.calls import MappedCall
from ccd.model.cost import Costs
from ccd.model.plant import Packed, SampledPlant
from ccd.model.problem import Problem

__all__ = ["Evaluation", "Evaluator", "decision_bounds", "previews", "ALG_TOL"]

ALG_TOL = 1e-9  # largest residual of the algebraic equations accepted at a sample (their units)
# largest path-row violation of the nominal run accepted, in units of the row's scale: the QP's
# own check tolerance (RMPCOptions.check_tol), within which a linear row holds by construction
PATH_TOL = 1e-8


@dataclass(frozen=True)
class Evaluation:
    """One inner-loop run over the mission.

    ``violation`` is the graded constraint (0 when feasible); ``k_fail`` the first infeasible
    step (n_steps when none); ``reason`` why it failed.
    """

    objective: float
    design_objective: float
    violation: float
    k_fail: int
    reason: str
    x: np.ndarray | None = None
    u: np.ndarray | None = None
    schedule: AffineSchedule | None = None

    @property
    def feasible(self) -> bool:
        """Whether the whole mission was robustly feasible."""
        return self.violation == 0.0


def decision_bounds(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of z = (p, x_0, u_0)."""
    lb = np.concatenate([problem.lb("params"), problem.x0_lb, problem.lb("inputs")])
    ub = np.concatenate([problem.ub("params"), problem.x0_ub, problem.ub("inputs")])
    return lb, ub


def previews(D: np.ndarray, horizon: int) -> np.ndarray:
    """(n_steps, horizon, n_d): d_k .. d_{k+N-1}, held at the last sample past the end."""
    n = D.shape[0]
    idx = np.minimum(np.arange(n)[:, None] + np.arange(horizon)[None, :], n - 1)
    return D[idx]


class Evaluator:
    """Runs the inner loop of Alg. 1 for a decision vector z = (p, x_0, u_0).

    Built once per process (CasADi functions, the QP solver); :meth:`evaluate` is pure.

    Parameters
    ----------
    problem : Problem
    options : RCCDOptions
        Its ``controller``, ``discretisation`` and ``verify`` are used.
    profile : ndarray (n_steps, n_d), optional
        The planned disturbances (default: the problem's nominal profile).
    """

    def __init__(self, problem: Problem, options, profile: np.ndarray | None = None) -> None:
        self.problem = problem
        self.options = options
        self.plant = SampledPlant(problem, options.discretisation)
        kind = CONTROLLERS.name_of(options.controller)
        self.controller = CONTROLLERS.factory(kind)(problem, options.controller, self.plant)
        self.F_step = Packed(self.plant.F, compile=resolve_compile(
            getattr(options.controller, "compile", None)))
        self.D = np.asarray(problem.d_nominal if profile is None else profile, float)
        self._previews = previews(self.D, getattr(options.controller, "horizon", 1))
        self.x_lb, self.x_ub = problem.lb("states"), problem.ub("states")
        self.x_range = signal_ranges(self.x_lb, self.x_ub)
        self.costs = Costs(problem)
        self._path = None
        if problem.n_path + problem.n_z:
            from ccd.control.scaling import signal_ranges as _ranges
            from ccd.model.plant import path_bounds, path_labels
            self._path = self.plant.path
            self._path_map = MappedCall(self.plant.path.map(problem.n_steps))
            self._h_lb, self._h_ub = path_bounds(problem)
            u_range = _ranges(problem.lb("inputs"), problem.ub("inputs"))
            self._h_scale = np.concatenate([  # as ccd.control.rows scales them
                np.full(problem.n_path, max(float(np.sum(u_range)), 1e-12)),
                _ranges(problem.lb("algebraic"), problem.ub("algebraic"))])
            self._h_labels = path_labels(problem)
        self._Z = (Packed(self.plant.Z, compile=self.F_step.compiled) if problem.n_z
                   else None)
        self._vertices = None
        if options.verify:
            corners = np.array(list(itertools.product(*zip(problem.w_lb, problem.w_ub,
                                                           strict=True))))
            lo = np.array([s.lb for s in problem.disturbances])
            hi = np.array([s.ub for s in problem.disturbances])
            self._vertices = np.clip(self.D[None] + corners[:, None, :], lo, hi)
            from ccd.analysis.robustness import batch_map
            self._F_vertices = batch_map(self.plant.F, len(corners))

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Z -> (p, x0, u0)."""
        pr = self.problem
        z = np.asarray(z, float)
        return z[:pr.n_p], z[pr.n_p:pr.n_p + pr.n_x], z[pr.n_p + pr.n_x:]

    def evaluate(self, z: np.ndarray, record: bool = False) -> Evaluation:
        """Run the mission; with ``record`` also return trajectory and schedule.

        The objective is J_design(p, x0) plus the trajectory terms along the run (of the part
        completed when the run stops early); the terminal rows are checked at its end.
        """
        pr, ctrl = self.problem, self.controller
        p, x0, u0 = self.split(z)
        obj, dobj = (float(v) for v in pr.objectives(ca.DM(p), ca.DM(x0)))
        n = pr.n_steps
        x, u_prev = x0.copy(), u0.copy()
        state = ctrl.initial_state(x0, u0, p)
        X = np.empty((n + 1, pr.n_x))
        X[0] = x0
        U, c, u_e = (np.empty((n, pr.n_u)) for _ in range(3))
        K = np.empty((n, pr.n_u, pr.n_x))
        x_e = np.empty((n, pr.n_x))

        def stop(k, violation, reason):
            extra = self._trajectory(X[:k + 1], U[:k], p, partial=True)
            return Evaluation(obj + extra, dobj + extra, violation, k, f"step {k}: {reason}")
        # the controller's fast path (several steps at once, the same numbers), where it has
        # one; an algebraic state is checked at every sample, so step by step
        fast = getattr(ctrl, "run_steps", None) if self._Z is None else None
        k, retry_at, wait = 0, 0, 1
        while k < n:
            block = None
            if fast is not None and k >= retry_at:
                block, state = fast(k, x, u_prev, self._previews, self.D, p, state)
                # a declined step k (the controller's step takes it): the fast path is tried
                # again after 1, 2, 4, ... steps while it keeps declining (a plant whose
                # decomposition moves at every step), at once after it took steps
                if block is not None and not block.size:
                    retry_at, wait = k + wait, 2 * wait
                elif block is not None:
                    wait = 1
            if block is None or not block.size:  # one step by the controller's step
                out, state = ctrl.step(k, x, u_prev, self._previews[k], p, state)
                if not out.feasible:
                    return stop(k, (n - k) / n, out.reason)
                x_next = self.F_step.flat(x, out.u, self.D[k], p)
                over = np.maximum(self.x_lb - x_next, x_next - self.x_ub)
                excess = np.max(over / self.x_range)
                if not excess <= 1e-9:  # also a NaN or infinite x_next
                    return stop(k, *self._out_of_bounds(k, over, excess))
                if self._Z is not None:  # the algebraic equations solved at the sample
                    residual = float(self._Z(x_next, out.u, self.D[k], p)[1][0, 0])
                    if not residual <= ALG_TOL:
                        return stop(k, (n - k) / n, f"the algebraic equations are not solved "
                                    f"at x_{k + 1} (residual {residual:.3g})")
                X[k + 1], U[k], c[k], K[k], x_e[k], u_e[k] = (x_next, out.u, out.c, out.K,
                                                              out.x_e, out.u_e)
                x, u_prev = x_next, out.u
                k += 1
                continue
            over = np.maximum(self.x_lb - block.x_next, block.x_next - self.x_ub)
            excess = np.max(over / self.x_range, axis=1)
            bad = np.flatnonzero(~(excess <= 1e-9))  # also a NaN or infinite x_next
            m = int(bad[0]) if bad.size else block.size
            X[k + 1:k + m + 1] = block.x_next[:m]
            for out_array, values in ((U, block.u), (c, block.c), (K, block.K),
                                      (x_e, block.x_e), (u_e, block.u_e)):
                out_array[k:k + m] = values[:m]
            k += m
            if bad.size:
                return stop(k, *self._out_of_bounds(k, over[m], excess[m]))
            if block.declined:  # step k is the controller's step's: no second try of it here
                retry_at = k + 1
            x, u_prev = X[k].copy(), U[k - 1].copy()
        if self._path is not None:  # the run's path rows (and algebraic bounds), all at once
            bad = self._path_violation(X, U, p)
            if bad is not None:
                k, v, reason = bad
                return stop(k, (n - k) / n + v, reason)
        extra = self._trajectory(X, U, p)
        obj, dobj = obj + extra, dobj + extra
        end = self._terminal_violation(X, U, p)
        if end is not None:
            return Evaluation(obj, dobj, end[0], n, end[1])
        schedule = AffineSchedule(c=c, K=K, x_e=x_e, u_e=u_e)
        if self._vertices is not None and not record:
            return self._verify(p, x0, schedule, obj, dobj)
        if not record:
            return Evaluation(obj, dobj, 0.0, n, "")
        return Evaluation(obj, dobj, 0.0, n, "", X, U, schedule)

    def _out_of_bounds(self, k: int, over: np.ndarray, excess: float) -> tuple[float, str]:
        """(graded violation, reason) of x_{k+1} outside the state bounds by ``over``."""
        pr, n = self.problem, self.problem.n_steps
        worst = int(np.nanargmax(over)) if np.any(np.isfinite(over)) else 0
        e = float(excess) if np.isfinite(excess) else 1.0
        return (n - k) / n + e, (f"nonlinear x_{k + 1} leaves the bounds of "
                                 f"{pr.states[worst].name} by {e:.3g} of its range")

    def _path_violation(self, X, U, p):
        """(first step, graded violation, reason) of the run's path rows, or None.

        Checked once over the whole run (one mapped call); the first violating step is where
        the run counts as failed, as if it had been checked step by step.
        """
        h = self._path_map(X[:-1], U, self.D, p[None, :])[0]               # (n, rows)
        over = np.maximum(self._h_lb - h, h - self._h_ub) / self._h_scale
        over = np.where(np.isfinite(h), over, np.inf)
        worst = np.max(over, axis=1)
        steps = np.flatnonzero(worst > PATH_TOL)
        if not steps.size:
            return None
        k = int(steps[0])
        j = int(np.argmax(over[k]))
        v = float(over[k, j]) if np.isfinite(over[k, j]) else 1.0
        return k, v, (f"the nonlinear run's {self._h_labels[j]} at step {k} is out by {v:.3g} "
                      "of its scale")

    def _trajectory(self, X, U, p, partial: bool = False) -> float:
        """Trajectory terms of J along the run (the stage cost only of a partial run)."""
        if self.costs.trajectory_free:
            return 0.0
        k = U.shape[0]
        D = self.D[:k]
        Zs = self.costs.samples_z(X, U, D, p) if k else np.zeros((1, self.problem.n_z))
        if partial:
            return float(sum(float(self.costs.L(X[j], Zs[j], U[j], D[j], p))
                             for j in range(k))) * self.problem.dt
        return self.costs.trajectory(X, Zs, U, D, p)

    def _terminal_violation(self, X, U, p):
        """(graded violation, reason) when a terminal row is outside its bounds, else None."""
        pr = self.problem
        if not pr.n_terminal:
            return None
        Zs = self.costs.samples_z(X, U, self.D, p)
        psi = self.costs.terminal_rows(X, Zs, p)
        lb, ub = pr.lb("terminal_rows"), pr.ub("terminal_rows")
        over = np.maximum(lb - psi, psi - ub) / signal_ranges(lb, ub)
        worst = int(np.argmax(over))
        if over[worst] > 1e-9 or not np.all(np.isfinite(psi)):
            v = float(over[worst]) if np.isfinite(over[worst]) else 1.0
            return v, (f"end: terminal {pr.terminal_rows[worst].name} = {psi[worst]:.6g} "
                       f"outside [{lb[worst]:g}, {ub[worst]:g}] by {v:.3g} of its range")
        return None

    def _verify(self, p, x0, schedule, obj, dobj) -> Evaluation:
        """Deploy the schedule on the nonlinear plant under the vertices of W."""
        from ccd.analysis.robustness import rollout_policy
        xs, _ = rollout_policy(self.problem, schedule, p, x0, self._vertices,
                               Fm=self._F_vertices)
        excess = np.maximum(self.x_lb - xs[:, 1:], xs[:, 1:] - self.x_ub) / self.x_range
        worst = float(np.max(excess))
        if not np.isfinite(worst) or worst > 0:
            worst = worst if np.isfinite(worst) else 1.0
            return Evaluation(obj, dobj, worst, self.problem.n_steps,
                              f"deployed under a vertex of W, a state leaves its bounds by "
                              f"{worst:.3g} of its range")
        return Evaluation(obj, dobj, 0.0, self.problem.n_steps, "")
