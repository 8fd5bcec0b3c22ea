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

__all__ = ["Tube", "empty_tube", "tube_terms", "propagate", "hessians_function", "curvature_box"]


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
    M = Ze @ tube.G
    M += Zu @ tube.G_u           # in place: the same sums as Ze G + Zu G_u
    np.abs(M, out=M)
    return M.sum(axis=1), Ze @ tube.center + Zu @ tube.center_u


def propagate(tube: Tube, Phi: np.ndarray, K: np.ndarray, E: np.ndarray, w_c: np.ndarray,
              w_r: np.ndarray, extra: np.ndarray | None = None) -> Tube:
    """One step of the tube: e_{k+1} = Phi e_k + E w_k (+ a box ``extra`` per state)."""
    n_x, n_u, n_d = Phi.shape[0], K.shape[0], E.shape[1]
    n_g = tube.G.shape[1]
    n_new = n_d + (n_x if extra is not None else 0)
    G = np.empty((n_x, n_g + n_new))
    G_u = np.zeros((n_u, n_g + n_new))
    np.matmul(Phi, tube.G, out=G[:, :n_g])
    np.matmul(K, tube.G, out=G_u[:, :n_g])
    G[:, n_g:n_g + n_d] = E * w_r[None, :]
    if extra is not None:
        G[:, n_g + n_d:] = np.diag(extra)
    keep = (G != 0).any(axis=0) | (G_u != 0).any(axis=0)
    if not keep.all():
        G, G_u = G[:, keep], G_u[:, keep]
    return Tube(G=G, G_u=G_u, center=Phi @ tube.center + E @ w_c, center_u=K @ tube.center)


def hessians_function(problem, F: ca.Function) -> ca.Function:
    """(x, u, d, p) -> Hessians of each state's one-step map in (x, u, d), stacked."""
    x, u = ca.SX.sym("x", problem.n_x), ca.SX.sym("u", problem.n_u)
    d, p = ca.SX.sym("d", problem.n_d), ca.SX.sym("p", problem.n_p)
    z = ca.vertcat(x, u, d)
    xn = F(x, u, d, p)
    H = ca.vertcat(*(ca.vec(ca.hessian(xn[i], z)[0]) for i in range(problem.n_x)))
    return ca.Function("one_step_hessians", [x, u, d, p], [H])


def curvature_box(tube: Tube, K: np.ndarray, w_r: np.ndarray, hessians: np.ndarray,
                  n_x: int) -> np.ndarray:
    """Each state's second-order remainder 0.5 D'|H_i|D over one step (``curvature=True``).

    D: the half-widths of the deviations of (x, u, d) over the step (the tube's, its input's
    through K, and W's); ``hessians``: :func:`hessians_function`'s output at the step.
    """
    half = np.concatenate([np.sum(np.abs(tube.G), axis=1), np.sum(np.abs(K @ tube.G), axis=1),
                           w_r])
    H = hessians.reshape(n_x, half.size, half.size)
    return 0.5 * np.einsum("i,kij,j->k", half, np.abs(H), half)
