"""Reference path of the robust MPC: the robust problem as an NLP in CasADi Opti and IPOPT.

This is the paper's YALMIP + IPOPT route.

It shares the row model (``ccd.control.rows``: forward simulation of the linear model) with
the QP path but not the solver: the robust counterpart of each row is imposed as the nonlinear
constraints z(C, w_c) -+ |dz/dW| r inside the bounds, and IPOPT solves it. Tests check that the
QP path and this one agree; ``bench/run.py`` times both. Only ``tube="horizon"``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ccd.control.rows import RowLayout, symbolic_parameters, symbolic_rows
from ccd.model.problem import Problem

__all__ = ["RobustMPCNLP"]

BIG = 1e20  # IPOPT's infinity is 1e19: rows past the mission's end get these bounds


class RobustMPCNLP:
    """Opti formulation of Eq. 5 with parameters, built once per controller."""

    def __init__(self, problem: Problem, rows: RowLayout, horizon: int, R_cost: np.ndarray,
                 w_c: np.ndarray, w_r: np.ndarray) -> None:
        N = horizon
        opti = ca.Opti()
        C = opti.variable(problem.n_u, N)
        par = symbolic_parameters(problem, N, make=lambda name, r, c: opti.parameter(r, c))
        lb = opti.parameter(rows.size)
        ub = opti.parameter(rows.size)
        W = ca.MX.sym("W", problem.n_d, N)
        z = symbolic_rows(problem, rows, N, C, W, ca.DM.zeros(problem.n_x),
                          ca.DM.zeros(problem.n_u), par)
        w_vec = ca.vec(W)
        Zw = ca.jacobian(z, w_vec)
        z_nom = ca.substitute(z, w_vec, ca.DM(np.tile(w_c, N)))
        margin = ca.mtimes(ca.fabs(Zw), ca.DM(np.tile(w_r, N)))
        s = ca.DM(rows.scale)
        opti.subject_to((z_nom - margin) / s >= lb)
        opti.subject_to((z_nom + margin) / s <= ub)
        r_sqrt = ca.DM(np.sqrt(R_cost))
        opti.minimize(sum(ca.sumsqr(r_sqrt * C[:, i]) for i in range(N)))
        opti.solver("ipopt", {"print_time": False, "ipopt.sb": "yes"},
                    {"print_level": 0, "tol": 1e-12, "max_iter": 500,
                     "bound_relax_factor": 0.0})
        self.opti, self.C, self.par, self.lb, self.ub, self.rows = opti, C, par, lb, ub, rows

    def solve(self, values: dict, n_active: int, terminal_step: int = -1):
        """Solve one step; returns (C stacked like the QP's, success, status)."""
        opti, rows = self.opti, self.rows
        for key, value in values.items():  # (placeholders included when there is no path)
            opti.set_value(self.par[key], np.asarray(value, float).reshape(self.par[key].shape))
        inactive = rows.inactive(n_active, terminal_step)
        opti.set_value(self.lb, np.where(inactive | ~np.isfinite(rows.lb), -BIG, rows.lb)
                       / rows.scale)
        opti.set_value(self.ub, np.where(inactive | ~np.isfinite(rows.ub), BIG, rows.ub)
                       / rows.scale)
        try:
            sol = opti.solve()
            C = np.array(sol.value(self.C)).reshape(self.C.shape, order="F")
            stats = sol.stats()
        except RuntimeError:
            stats = opti.stats()
            try:
                C = np.array(opti.debug.value(self.C)).reshape(self.C.shape, order="F")
            except RuntimeError:
                C = None
        status = str(stats.get("return_status", "unknown"))
        flat = None if C is None else C.reshape(-1, order="F")
        return flat, bool(stats.get("success", False)), status
