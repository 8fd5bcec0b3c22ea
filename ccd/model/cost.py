"""The objective along a run and the terminal rows (``ccd.model.problem``).

J = J_design(p, x_0) + sum_k L(x_k, z_k, u_k, d_k, p) tau + Phi(x_N, z_N, p), and the
terminal rows are psi(x_N, z_N, p).

z_k are the algebraic states at the samples, solved from (x_k, u_k, d_k); at the end of the
mission the last input and disturbance are held (z_N from (x_N, u_{N-1}, d_{N-1})).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ccd.model.plant import algebraic_function
from ccd.model.problem import Problem

__all__ = ["Costs"]


class Costs:
    """Trajectory terms of a problem as CasADi functions, built once.

    Attributes
    ----------
    trajectory_free : bool
        The objective has no Lagrange and no Mayer term (J is J_design alone).
    """

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        n = problem.n_steps
        x, z = ca.SX.sym("x", problem.n_x), ca.SX.sym("z", problem.n_z)
        u, d = ca.SX.sym("u", problem.n_u), ca.SX.sym("d", problem.n_d)
        p = ca.SX.sym("p", problem.n_p)
        self.trajectory_free = not problem.has_trajectory_cost
        self.L = ca.Function("L", [x, z, u, d, p], [problem.L(x, z, u, d, p)])
        self.Phi = ca.Function("Phi", [x, z, p], [problem.Phi(x, z, p)])
        self.psi = ca.Function("psi", [x, z, p], [problem.psi(x, z, p)])
        self._L_map = self.L.map(n)
        self._Z = algebraic_function(problem)
        # maps of Z by number of samples (a run stopped early has fewer), built on first use:
        # a memo of pure functions
        self._Z_maps: dict[int, ca.Function] = {}

    def samples_z(self, X: np.ndarray, U: np.ndarray, D: np.ndarray, p) -> np.ndarray:
        """Return z at the samples (n_steps + 1, n_z) of a run.

        The run is X (n+1, n_x), U (n, n_u), D (n, n_d).
        """
        pr = self.problem
        if not pr.n_z:
            return np.zeros((X.shape[0], 0))
        U1 = np.vstack([U, U[-1:]])
        D1 = np.vstack([D, D[-1:]])
        P = np.repeat(np.asarray(p, float).reshape(-1, 1), X.shape[0], axis=1)
        m = X.shape[0]
        Z_map = self._Z_maps.get(m)
        if Z_map is None:
            Z_map = self._Z_maps[m] = self._Z.map(m)
        return np.array(Z_map(X.T, U1.T[:, :m], D1.T[:, :m], P)[0]).T

    def trajectory(self, X, Zs, U, D, p) -> float:
        """sum_k L(x_k, z_k, u_k, d_k, p) tau + Phi(x_N, z_N, p) of a whole run."""
        if self.trajectory_free:
            return 0.0
        pr = self.problem
        P = np.repeat(np.asarray(p, float).reshape(-1, 1), pr.n_steps, axis=1)
        stage = float(np.sum(np.array(self._L_map(X[:-1].T, Zs[:-1].T, U.T, D.T, P))))
        return stage * pr.dt + float(self.Phi(X[-1], Zs[-1], p))

    def terminal_rows(self, X, Zs, p) -> np.ndarray:
        """psi(x_N, z_N, p) of a run (n_terminal,)."""
        return np.array(self.psi(X[-1], Zs[-1], p), dtype=float).ravel()
