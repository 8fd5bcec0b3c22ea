"""The mission tube: the set of deviations the deployed linearised loop can have reached.

e_{k+1} = Phi_k e_k + E_k w_k with Phi_k = A_k + B_k K_k, w_k in the box W = {w_c +- r}: a
zonotope whose generators are kept exactly (no order reduction), for the state (G) and for the
previously applied input (G_u = K_{k-1} G_{k-1}), stacked with their centres as one matrix
(:class:`Tube`). Each predicted row is tightened by ||Z_e G + Z_u G_u||_1 and shifted by
Z_e c + Z_u c_u (docs/robust-mpc.md): both from one product [Z_e Z_u] H a step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import casadi as ca
import numpy as np

from ccd.compile import compiled_extension

__all__ = ["Tube", "empty_tube", "tube_terms", "terms_kernel", "kernel_status", "propagate",
           "hessians_function", "curvature_box"]


class Tube(NamedTuple):
    """Zonotope of the deployed deviation (e, e_u): H[:, 0] + H[:, 1:] xi, |xi|_inf <= 1.

    ``H`` (n_x + n_u, 1 + n_g): column 0 the centres (c; c_u), the others the generators
    (G; G_u), so that a row map [Z_e Z_u] takes centre and generators in one product.
    Immutable (a tuple, as one is made every step, and ``H`` is read-only: states share it).
    """

    H: np.ndarray
    n_x: int

    @property
    def n_g(self) -> int:
        """Number of generators."""
        return self.H.shape[1] - 1

    @property
    def G(self) -> np.ndarray:
        """The state deviation's generators (n_x, n_g) (a view)."""
        return self.H[:self.n_x, 1:]

    @property
    def G_u(self) -> np.ndarray:
        """The last input's deviation's generators (n_u, n_g) (a view)."""
        return self.H[self.n_x:, 1:]

    @property
    def center(self) -> np.ndarray:
        """The state deviation's centre (n_x,) (a view)."""
        return self.H[:self.n_x, 0]

    @property
    def center_u(self) -> np.ndarray:
        """The last input's deviation's centre (n_u,) (a view)."""
        return self.H[self.n_x:, 0]


def empty_tube(n_x: int, n_u: int) -> Tube:
    """Return the tube at the mission's start (the deployed loop starts exactly at x0)."""
    H = np.zeros((n_x + n_u, 1))
    H.setflags(write=False)
    return Tube(H, n_x)


_KERNEL = "control/tube_kernel.c"


def kernel_status() -> str | None:
    """Return None where the margin kernel can be used here, else why not (one phrase)."""
    module = compiled_extension(_KERNEL)
    if module is None:
        return ("the margin kernel could not be built (no C compiler or Python headers, or "
                "the build failed: the log says)")
    if not module.has_vector():
        return "this CPU has no AVX2 and FMA (the margin kernel's vector path)"
    return None


def terms_kernel(use: bool) -> Callable | None:
    """Return the compiled margins-and-shifts kernel if ``use`` (``resolve_tube_kernel``).

    ``kernel(Z, H, margin, shift)`` writes what :func:`tube_terms` returns into ``margin``
    and ``shift``, summing each product as it is made (no product matrix: 4.7 against 11 us
    a step on the dual tank, docs/performance.md). Z (n, m) of any strides, H (m, 1 + n_g)
    with contiguous rows (C order), margin and shift separate, writable, C-contiguous
    float64 arrays of n. Its sums are in another order than numpy's, so the two differ in
    the last bits: a controller uses one of them for all its steps (its ``tube_kernel``).
    """
    if not use:
        return None
    module = compiled_extension(_KERNEL)
    return None if module is None else module.terms


def tube_terms(Z: np.ndarray, tube: Tube, out: tuple | None = None,
               work: tuple | None = None, kernel: Callable | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Each row's margin ||Z_e G + Z_u G_u||_1 and its shift Z_e c + Z_u c_u.

    ``Z`` = [Z_e Z_u] (n_rows, n_x + n_u). With ``kernel`` (:func:`terms_kernel`), its sums;
    without, numpy's: one product (generators by rows), |.| in place,
    and the sums down the columns as a product with ones (BLAS's, 2 to 4 us faster than
    numpy's sum at 150 to 300 generators: docs/performance.md). ``out``: two arrays (n_rows,)
    to write margin and shift into (returned). ``work``: scratch (a flat array of at least
    (n_g + 1) n_rows entries, and ones of at least n_g) for the product, so that consecutive
    steps reuse the same memory (the same numbers; a mission-tube run's steps are about 1 %
    faster so, docs/performance.md).
    """
    n_g1, n_rows = tube.H.shape[1], Z.shape[0]
    if kernel is not None:
        margin, shift = out if out is not None else (np.empty(n_rows), np.empty(n_rows))
        kernel(Z, tube.H, margin, shift)
        return margin, shift
    if work is None:
        P, ones = tube.H.T @ Z.T, np.ones(n_g1 - 1)
    else:
        P, ones = work[0][:n_g1 * n_rows].reshape(n_g1, n_rows), work[1][:n_g1 - 1]
        np.matmul(tube.H.T, Z.T, out=P)
    M = P[1:]
    np.abs(M, out=M)
    margin, shift = out if out is not None else (np.empty(n_rows), np.empty(n_rows))
    np.dot(ones, M, out=margin)
    shift[:] = P[0]
    return margin, shift


def propagate(tube: Tube, PhiK: np.ndarray, Ew_c: np.ndarray, new: np.ndarray,
              extra: np.ndarray | None = None) -> Tube:
    """One step of the tube: e_{k+1} = Phi e_k + E w_k (+ a box ``extra`` per state).

    ``PhiK`` = [Phi; K] (n_x + n_u, n_x): the next state's and the applied input's deviation
    maps; ``Ew_c`` = E w_c the load's centre; ``new`` (n_x, n_new) the new generators, E's
    columns scaled by W's half-widths (the caller leaves out the loads that add nothing: a
    zero half-width, a structurally zero column); with ``extra``, the box's nonzero
    half-widths are added as generators too. Older generators are kept as they are, exact
    zeros included (a column Phi maps to zero costs work, not accuracy).
    """
    n_x, n_g1 = tube.n_x, tube.H.shape[1]
    if extra is not None:
        new = np.hstack([new, np.diag(extra)[:, extra != 0]])
    H = np.empty((PhiK.shape[0], n_g1 + new.shape[1]))
    np.matmul(PhiK, tube.H[:n_x], out=H[:, :n_g1])
    H[:n_x, 0] += Ew_c
    H[:n_x, n_g1:] = new
    H[n_x:, n_g1:] = 0.0
    H.setflags(write=False)
    return Tube(H, n_x)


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
