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


def _node_functions(problem: Problem) -> dict[str, ca.Function]:
    """g, h, L (at a node) and Phi, psi (at the end) with z as an argument (SX)."""
    x, z = ca.SX.sym("x", problem.n_x), ca.SX.sym("z", problem.n_z)
    u, d, p = ca.SX.sym("u", problem.n_u), ca.SX.sym("d", problem.n_d), ca.SX.sym("p", problem.n_p)
    node = [x, z, u, d, p]
    return {"g": ca.Function("g", node, [problem.g(*node)]),
            "h": ca.Function("h", node, [problem.h(*node)]),
            "L": ca.Function("L", node, [problem.L(*node)]),
            "Phi": ca.Function("Phi", [x, z, p], [problem.Phi(x, z, p)]),
            "psi": ca.Function("psi", [x, z, p], [problem.psi(x, z, p)])}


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
    z: np.ndarray | None = None  # (n_steps + 1, n_z)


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
        # the algebraic states at every node, as NLP variables with g = 0 there (the last
        # node holds the last input and disturbance)
        nz = problem.n_z
        z_lb, z_ub = problem.lb("algebraic"), problem.ub("algebraic")
        self._sz = np.maximum(_scale(z_lb, z_ub), np.abs(problem.z_guess))
        self._sz = np.where(self._sz > 0, self._sz, 1.0)
        Zs = opti.variable(nz, n + 1) if nz else None
        Z = ca.diag(self._sz) @ Zs if nz else ca.MX(0, n + 1)
        U1 = ca.horzcat(U, U[:, -1])
        D1 = np.hstack([D, D[:, -1:]])
        fns = _node_functions(problem)
        if nz:
            opti.subject_to(ca.vec(fns["g"].map(n + 1)(X, Z, U1, D1, ca.repmat(P, 1, n + 1)))
                            == 0)
            for i in range(nz):
                if np.isfinite(z_lb[i]) or np.isfinite(z_ub[i]):
                    opti.subject_to(opti.bounded(z_lb[i] / self._sz[i], Zs[i, :],
                                                 z_ub[i] / self._sz[i]))
        if problem.n_path:
            # One scalar row per (path row, step): Opti reads `M >= 0` on a matrix with more
            # than one row and column as a matrix (semidefinite) inequality.
            if nz:
                h = fns["h"].map(n)(X[:, :-1], Z[:, :-1], U, D, Prep)
            else:
                h = path_function(problem).map(n)(X[:, :-1], U, D, Prep)
            opti.subject_to(ca.vec(h) >= 0)
        if problem.n_terminal:
            psi = fns["psi"](X[:, -1], Z[:, -1], P)
            t_lb, t_ub = problem.lb("terminal_rows"), problem.ub("terminal_rows")
            for i in range(problem.n_terminal):
                opti.subject_to(opti.bounded(t_lb[i], psi[i], t_ub[i]))
        cost = problem.design_objective(P, X[:, 0])
        if problem.has_trajectory_cost:
            cost = cost + problem.dt * ca.sum2(fns["L"].map(n)(X[:, :-1], Z[:, :-1], U, D, Prep))
            cost = cost + fns["Phi"](X[:, -1], Z[:, -1], P)
        opti.minimize(cost)

        opts = {"print_level": 0, "max_iter": 3000, "tol": 1e-9, "acceptable_tol": 1e-6,
                "mu_strategy": "adaptive", "bound_relax_factor": 0.0}
        opts.update(ipopt_options or {})
        opti.solver("ipopt", {"print_time": False, "ipopt.sb": "yes"},
                    opts)
        self.opti = opti
        self._vars = (Xs, Us, U0s, Ps, Zs)
        self._profile = D

    def default_guess(self) -> dict[str, np.ndarray]:
        """Guess from the problem's bounds alone: midpoints, held constant in time."""
        pr = self.problem
        x0 = _midpoint(pr.x0_lb, pr.x0_ub)
        u = _midpoint(pr.lb("inputs"), pr.ub("inputs"))
        p = _midpoint(pr.lb("params"), pr.ub("params"))
        z = np.zeros(0)
        if pr.n_z:
            from ccd.model.plant import algebraic_function
            z = np.array(algebraic_function(pr)(x0, u, pr.d_nominal[0], p)[0]).ravel()
        return {"p": p, "x": np.tile(x0, (pr.n_steps + 1, 1)),
                "u": np.tile(u, (pr.n_steps, 1)), "u0": u, "z": np.tile(z, (pr.n_steps + 1, 1))}

    def solve(self, guess: dict[str, np.ndarray] | None = None) -> TranscriptionSolution:
        """Solve from a guess (``p``, ``x``, ``u``, ``u0`` arrays); never raises on failure."""
        g = self.default_guess() if guess is None else guess
        Xs, Us, U0s, Ps, Zs = self._vars
        if self.problem.n_z:
            z = g.get("z", self.default_guess()["z"])
            self.opti.set_initial(Zs, (np.asarray(z) / self._sz).T)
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
        z = (np.array(val(Zs)).reshape(self.problem.n_z, -1).T * self._sz if self.problem.n_z
             else np.zeros((x.shape[0], 0)))
        obj = float(self.problem.objective(ca.DM(p), ca.DM(x[0])))
        if self.problem.has_trajectory_cost:
            from ccd.model.cost import Costs
            obj += Costs(self.problem).trajectory(x, z, u, self._profile.T, p)
        keep = {k: stats[k] for k in ("return_status", "iter_count", "success", "t_wall_total")
                if k in stats}
        return TranscriptionSolution(success=bool(stats.get("success", False)),
                                     return_status=status, objective=obj, p=p, x=x, u=u,
                                     u0=u0, stats=keep, z=z)
