"""Direct multiple shooting of the open-loop CCD problem (Nash, Pangborn, Jain, Eq. 6).

Decision variables: the design p, the state at every node X = [x_0 .. x_{n_t}] (x_0 is the
initial state, a design variable), the inputs U = [u_0 .. u_{n_t-1}] and u_{-1} (the input
before the first step, which the first rate limit is measured against). Constraints: continuity
x_{k+1} = F(x_k, u_k, d_k, p) with the one-step map F, state bounds at every node, initial
state bounds, input bounds, rate limits |u_k - u_{k-1}| <= du_max, path constraints
h(x_k, u_k, d_k, p) >= 0, design bounds. Objective J(p, x_0). Full preview of the profile D.

Variables are scaled by the magnitude of their bounds so that IPOPT sees O(1) numbers
(kg/s inputs are 1e-3 while temperatures are 1e1).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ccd.model.plant import path_function
from ccd.model.problem import Problem

__all__ = ["MultipleShooting", "TranscriptionSolution"]


def _scale(lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """Magnitude of each variable from its bounds (1 where unbounded or zero)."""
    mags = np.where(np.isfinite(lb), np.abs(lb), 0.0)
    mags = np.maximum(mags, np.where(np.isfinite(ub), np.abs(ub), 0.0))
    return np.where(mags > 0, mags, 1.0)


def _midpoint(lb: np.ndarray, ub: np.ndarray, fallback: float = 0.0) -> np.ndarray:
    lo = np.where(np.isfinite(lb), lb, np.where(np.isfinite(ub), ub, fallback))
    hi = np.where(np.isfinite(ub), ub, lo)
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class TranscriptionSolution:
    """Values from one solve (plain arrays) and IPOPT's verdict."""

    success: bool
    return_status: str
    objective: float
    p: np.ndarray
    x: np.ndarray      # (n_steps + 1, n_x)
    u: np.ndarray      # (n_steps, n_u)
    u0: np.ndarray     # (n_u,)
    stats: dict


class MultipleShooting:
    """Builds the OL CCD NLP once; :meth:`solve` can be called for several guesses.

    Parameters
    ----------
    problem : Problem
    F : casadi.Function
        One-step map (``ccd.model.plant.one_step_map``).
    profile : array (n_steps, n_d)
        Disturbance profile, fully previewed.
    ipopt_options : dict
        Passed to IPOPT (``max_iter``, ``tol``, ``print_level`` ...).
    threads : int, optional
        Threads evaluating the shooting intervals and their derivatives (default: all cores;
        the Jacobian and Hessian sweeps over the intervals dominate the solve time).
    """

    def __init__(self, problem: Problem, F: ca.Function, profile: np.ndarray,
                 ipopt_options: dict | None = None, threads: int | None = None) -> None:
        self.problem = problem
        n, nx, nu, npar = problem.n_steps, problem.n_x, problem.n_u, problem.n_p
        x_lb, x_ub = problem.lb("states"), problem.ub("states")
        u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
        p_lb, p_ub = problem.lb("params"), problem.ub("params")
        self._sx = _scale(np.minimum(x_lb, problem.x0_lb), np.maximum(x_ub, problem.x0_ub))
        self._su = _scale(u_lb, u_ub)
        self._sp = _scale(p_lb, p_ub)

        opti = ca.Opti()
        Xs = opti.variable(nx, n + 1)
        Us = opti.variable(nu, n)
        U0s = opti.variable(nu)
        Ps = opti.variable(npar)
        X = ca.diag(self._sx) @ Xs
        U = ca.diag(self._su) @ Us
        P = self._sp * Ps
        D = np.asarray(profile, float).T

        threads = threads or os.cpu_count() or 1
        Fmap = F.map(n, "thread", threads) if threads > 1 else F.map(n)
        Prep = ca.repmat(P, 1, n)
        # Continuity, scaled like the states.
        opti.subject_to(Xs[:, 1:] == ca.diag(1 / self._sx) @ Fmap(X[:, :-1], U, D, Prep))
        # Bounds, in scaled variables so that IPOPT treats them as simple bounds.
        opti.subject_to(opti.bounded(problem.x0_lb / self._sx, Xs[:, 0], problem.x0_ub / self._sx))
        for i in range(nx):
            if np.isfinite(x_lb[i]) or np.isfinite(x_ub[i]):
                opti.subject_to(opti.bounded(x_lb[i] / self._sx[i], Xs[i, 1:],
                                             x_ub[i] / self._sx[i]))
        opti.subject_to(opti.bounded(u_lb / self._su, U0s, u_ub / self._su))
        for i in range(nu):
            opti.subject_to(opti.bounded(u_lb[i] / self._su[i], Us[i, :], u_ub[i] / self._su[i]))
        opti.subject_to(opti.bounded(p_lb / self._sp, Ps, p_ub / self._sp))
        du = problem.du_max
        dU = ca.horzcat(Us[:, 0] - U0s, Us[:, 1:] - Us[:, :-1])
        for i in range(nu):
            if np.isfinite(du[i]):
                opti.subject_to(opti.bounded(-du[i] / self._su[i], dU[i, :], du[i] / self._su[i]))
        if problem.n_path:
            # One scalar row per (path row, step): Opti reads `M >= 0` on a matrix with more
            # than one row and column as a matrix (semidefinite) inequality.
            hmap = path_function(problem).map(n)
            opti.subject_to(ca.vec(hmap(X[:, :-1], U, D, Prep)) >= 0)
        opti.minimize(problem.design_objective(P, X[:, 0]))

        opts = {"print_level": 0, "max_iter": 3000, "tol": 1e-9, "acceptable_tol": 1e-6,
                "mu_strategy": "adaptive", "bound_relax_factor": 0.0}
        opts.update(ipopt_options or {})
        opti.solver("ipopt", {"print_time": False, "ipopt.sb": "yes"},
                    opts)
        self.opti = opti
        self._vars = (Xs, Us, U0s, Ps)
        self._profile = D

    def default_guess(self) -> dict[str, np.ndarray]:
        """Guess from the problem's bounds alone: midpoints, held constant in time."""
        pr = self.problem
        x0 = _midpoint(pr.x0_lb, pr.x0_ub)
        u = _midpoint(pr.lb("inputs"), pr.ub("inputs"))
        return {"p": _midpoint(pr.lb("params"), pr.ub("params")),
                "x": np.tile(x0, (pr.n_steps + 1, 1)),
                "u": np.tile(u, (pr.n_steps, 1)), "u0": u}

    def solve(self, guess: dict[str, np.ndarray] | None = None) -> TranscriptionSolution:
        """Solve from a guess (``p``, ``x``, ``u``, ``u0`` arrays); never raises on failure."""
        g = self.default_guess() if guess is None else guess
        Xs, Us, U0s, Ps = self._vars
        self.opti.set_initial(Xs, (np.asarray(g["x"]) / self._sx).T)
        self.opti.set_initial(Us, (np.asarray(g["u"]) / self._su).T)
        self.opti.set_initial(U0s, np.asarray(g["u0"]) / self._su)
        self.opti.set_initial(Ps, np.asarray(g["p"]) / self._sp)
        try:
            sol = self.opti.solve()
            val = sol.value
            stats = sol.stats()
        except RuntimeError:
            val = self.opti.debug.value
            stats = self.opti.stats()
        status = str(stats.get("return_status", "unknown"))
        x = np.array(val(Xs)).reshape(self.problem.n_x, -1).T * self._sx
        u = np.array(val(Us)).reshape(self.problem.n_u, -1).T * self._su
        u0 = np.array(val(U0s)).ravel() * self._su
        p = np.array(val(Ps)).ravel() * self._sp
        obj = float(self.problem.objective(ca.DM(p), ca.DM(x[0])))
        keep = {k: stats[k] for k in ("return_status", "iter_count", "success", "t_wall_total")
                if k in stats}
        return TranscriptionSolution(success=bool(stats.get("success", False)),
                                     return_status=status, objective=obj, p=p, x=x, u=u,
                                     u0=u0, stats=keep)
