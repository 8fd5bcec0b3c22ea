"""The mission tube: the set of deviations the deployed linearised loop can have reached.

e_{k+1} = Phi_k e_k + E_k w_k with Phi_k = A_k + B_k K_k, w_k in the box W = {w_c +- r}: a
zonotope whose generators are kept exactly (no order reduction), for the state (G) and for the
previously applied input (G_u = K_{k-1} G_{k-1}). Each predicted row is tightened by
||Z_e G + Z_u G_u||_1 and shifted by Z_e c + Z_u c_u (docs/robust-mpc.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["Tube", "empty_tube", "tube_terms", "propagate", "hessians_function"]


@dataclass(frozen=True)
class Tube:
    """Zonotope of the deployed deviation: generators G (n_x, n_g), G_u (n_u, n_g), centres."""

    G: np.ndarray
    G_u: np.ndarray
    center: np.ndarray
    center_u: np.ndarray


def empty_tube(n_x: int, n_u: int) -> Tube:
    """Return the tube at the mission's start (the deployed loop starts exactly at x0)."""
    return Tube(np.zeros((n_x, 0)), np.zeros((n_u, 0)), np.zeros(n_x), np.zeros(n_u))


def tube_terms(Ze: np.ndarray, Zu: np.ndarray, tube: Tube) -> tuple[np.ndarray, np.ndarray]:
    """Each row's margin ||Ze G + Zu G_u||_1 and its shift Ze c + Zu c_u."""
    margin = np.sum(np.abs(Ze @ tube.G + Zu @ tube.G_u), axis=1)
    return margin, Ze @ tube.center + Zu @ tube.center_u


def propagate(tube: Tube, Phi: np.ndarray, K: np.ndarray, E: np.ndarray, w_c: np.ndarray,
              w_r: np.ndarray, extra: np.ndarray | None = None) -> Tube:
    """One step of the tube: e_{k+1} = Phi e_k + E w_k (+ a box ``extra`` per state)."""
    n_x, n_u, n_d = Phi.shape[0], K.shape[0], E.shape[1]
    new = [Phi @ tube.G, E * w_r[None, :]]
    new_u = [K @ tube.G, np.zeros((n_u, n_d))]
    if extra is not None:
        new.append(np.diag(extra))
        new_u.append(np.zeros((n_u, n_x)))
    G = np.hstack(new)
    G_u = np.hstack(new_u)
    keep = np.any(G != 0, axis=0) | np.any(G_u != 0, axis=0)
    return Tube(G=G[:, keep], G_u=G_u[:, keep], center=Phi @ tube.center + E @ w_c,
                center_u=K @ tube.center)


def hessians_function(problem, F: ca.Function) -> ca.Function:
    """(x, u, d, p) -> Hessians of each state's one-step map in (x, u, d), stacked."""
    x, u = ca.SX.sym("x", problem.n_x), ca.SX.sym("u", problem.n_u)
    d, p = ca.SX.sym("d", problem.n_d), ca.SX.sym("p", problem.n_p)
    z = ca.vertcat(x, u, d)
    xn = F(x, u, d, p)
    H = ca.vertcat(*(ca.vec(ca.hessian(xn[i], z)[0]) for i in range(problem.n_x)))
    return ca.Function("one_step_hessians", [x, u, d, p], [H])
