"""Controllable/uncontrollable (Kalman) decomposition and discrete LQR.

Alg. 1 of Nash, Pangborn, Jain "extracts the controllable subsystem" at every step: the dual
tank's reservoir mass (more exactly the total mass M_f + M_r) is uncontrollable. Testing
rank(ctrb(A, B)) is numerically fragile (its condition number reaches 1e14 as M_r -> 0), so
the decomposition here is the orthogonal staircase (Rosenbrock; Varga 1981, the algorithm of
SLICOT TB01UD and MATLAB ``ctrbf``) applied after diagonal scaling of states and inputs.
SLICOT's TB01UD is not exposed by the slycot wheel, hence this implementation.

With x = T z, z = [z_c; z_u]:

    T^-1 A T = [[A_cc, A_cu], [0, A_uu]],   T^-1 B = [[B_c], [0]]

and (A_cc, B_c) controllable with n_c = dim z_c.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ccd.errors import NotStabilizableError, ProblemDefinitionError

__all__ = ["Decomposition", "controllable_decomposition", "dlqr", "solve_dare",
           "check_stabilizable", "lqr_gain_function", "lqr_gain_parametric", "gain_weights"]


@dataclass(frozen=True)
class Decomposition:
    """Result of :func:`controllable_decomposition`.

    Attributes
    ----------
    T : ndarray (n, n)
        State transformation x = T z (columns: controllable directions first).
    T_inv : ndarray (n, n)
        Its inverse, z = T_inv x.
    n_controllable : int
        Dimension n_c of the controllable subspace.
    """

    T: np.ndarray
    T_inv: np.ndarray
    n_controllable: int

    @property
    def controllable_basis(self) -> np.ndarray:
        """Columns spanning the controllable subspace (n, n_c)."""
        return self.T[:, : self.n_controllable]

    @property
    def uncontrollable_left(self) -> np.ndarray:
        """Rows v (n - n_c, n), unit norm, with v A^k B = 0 for all k.

        They are the quantities no input moves (for the dual tank, the total mass M_f + M_r).
        """
        rows = self.T_inv[self.n_controllable:, :]
        norms = np.linalg.norm(rows, axis=1, keepdims=True)
        return rows / np.where(norms > 0, norms, 1.0)

    def blocks(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, ...]:
        """Return (A_cc, A_cu, A_uu, B_c) in the decomposed coordinates."""
        nc = self.n_controllable
        At = self.T_inv @ A @ self.T
        Bt = self.T_inv @ B
        return At[:nc, :nc], At[:nc, nc:], At[nc:, nc:], Bt[:nc]


def controllable_decomposition(A, B, x_scale=None, u_scale=None, tol: float = 1e-9
                               ) -> Decomposition:
    """Orthogonal staircase decomposition of (A, B) with diagonal scaling.

    Parameters
    ----------
    A : array (n, n)
    B : array (n, m)
    x_scale, u_scale : array, optional
        Typical magnitudes of states and inputs (positive); the staircase runs on
        ``S_x^-1 A S_x``, ``S_x^-1 B S_u`` so that rank decisions compare like with like.
    tol : float
        Relative rank tolerance: a singular value below ``tol * ||[A_s, B_s]||`` counts as 0.

    Returns
    -------
    Decomposition

    Raises
    ------
    ProblemDefinitionError
        On wrong shapes, non-finite entries or non-positive scales.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    n = A.shape[0]
    if A.shape != (n, n) or B.ndim != 2 or B.shape[0] != n:
        raise ProblemDefinitionError(
            f"A has shape {A.shape} and B {B.shape}; expected (n, n) and (n, m)."
        )
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ProblemDefinitionError("A or B holds non-finite entries; cannot decompose.")
    sx = np.ones(n) if x_scale is None else np.asarray(x_scale, float).reshape(-1)
    su = np.ones(B.shape[1]) if u_scale is None else np.asarray(u_scale, float).reshape(-1)
    if sx.size != n or su.size != B.shape[1] or np.any(sx <= 0) or np.any(su <= 0):
        raise ProblemDefinitionError(
            f"x_scale {sx.tolist()} / u_scale {su.tolist()}: expected {n} and {B.shape[1]} "
            "positive numbers."
        )
    As = A * (sx[None, :] / sx[:, None])
    Bs = B * (su[None, :] / sx[:, None])
    thresh = tol * max(np.linalg.norm(As) + np.linalg.norm(Bs), np.finfo(float).tiny)

    Z = np.eye(n)
    nc = 0
    block = Bs
    while nc < n:
        U, s, _ = np.linalg.svd(block, full_matrices=True)
        r = int(np.sum(s > thresh))
        if r == 0:
            break
        Z[:, nc:] = Z[:, nc:] @ U
        nc_prev, nc = nc, nc + r
        if nc == n:
            break
        block = (Z[:, nc:].T @ As @ Z[:, nc_prev:nc])
    T = sx[:, None] * Z                 # x = S_x Z z
    T_inv = Z.T / sx[None, :]          # z = Z' S_x^-1 x
    return Decomposition(T=T, T_inv=T_inv, n_controllable=nc)


def check_stabilizable(A, B, x_scale=None, u_scale=None, margin: float = 1e-9
                       ) -> Decomposition:
    """Check that every uncontrollable mode of (A, B) lies strictly inside the unit circle.

    Returns
    -------
    Decomposition
        The decomposition used for the check.

    Raises
    ------
    NotStabilizableError
        Listing the offending eigenvalues.
    """
    dec = controllable_decomposition(A, B, x_scale, u_scale)
    _, _, A_uu, _ = dec.blocks(np.asarray(A, float), np.asarray(B, float))
    if A_uu.size:
        eig = np.linalg.eigvals(A_uu)
        bad = eig[np.abs(eig) >= 1.0 - margin]
        if bad.size:
            raise NotStabilizableError(
                f"(A, B) is not stabilisable: uncontrollable eigenvalue(s) "
                f"{np.round(bad, 6).tolist()} on or outside the unit circle; extract the "
                "controllable subsystem first (controllable_decomposition) or change the point."
            )
    return dec


def solve_dare(A, B, Q, R) -> np.ndarray:
    """Stabilising solution of the discrete algebraic Riccati equation.

    SLICOT's SB02OD through slycot when installed (about 5x faster than scipy on the 4-state
    systems of the inner loop, which solves one per mission step); scipy otherwise.

    Raises
    ------
    NotStabilizableError
        When no stabilising solution is found.
    """
    try:
        import slycot
    except ImportError:  # pragma: no cover - slycot is a declared dependency
        slycot = None
    try:
        if slycot is not None:
            n, m = B.shape
            P = slycot.sb02od(n, m, A, B, Q, R, "D")[0]
        else:
            P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:
        raise NotStabilizableError(f"discrete Riccati equation failed: {exc}") from exc
    if not np.all(np.isfinite(P)):
        raise NotStabilizableError("discrete Riccati equation returned non-finite values")
    return P


def dlqr(A, B, Q, R, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Discrete LQR gain for x+ = A x + B u minimising sum x'Qx + u'Ru, with u = -K x.

    Parameters
    ----------
    A, B, Q, R : array
        System and weights (Q symmetric positive semidefinite, R positive definite).

    Returns
    -------
    K : ndarray (m, n)
        Gain of ``u = -K x``.
    P : ndarray (n, n)
        Stabilising solution of the discrete algebraic Riccati equation (scipy).

    Raises
    ------
    NotStabilizableError
        When (A, B) is not stabilisable (checked before the Riccati solve unless
        ``check=False``, for pairs controllable by construction) or the Riccati solve fails.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    if check:
        check_stabilizable(A, B)
    P = solve_dare(A, B, np.asarray(Q, float), np.asarray(R, float))
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


def lqr_gain_function(n: int, m: int, n_c: int, Q: np.ndarray, R: np.ndarray,
                      x_scale: np.ndarray, u_scale: np.ndarray, iterations: int = 20):
    """CasADi function: the LQR gain of a known decomposition, and whether it still holds.

    ``(A, B, T, T_inv) -> (K, residual, coupling)`` for a :class:`Decomposition` (T, T_inv)
    with n_c controllable directions, computed for nearby (A, B) (the previous mission step):

    - ``coupling``: the blocks that must vanish, T_inv A T [u, c] and T_inv B [u], in the
      scaled coordinates of :func:`controllable_decomposition` (Frobenius norm, relative to
      ||A_s|| + ||B_s||). At most its ``tol`` (1e-9), every singular value the staircase
      would test is below its threshold: the decomposition still holds and need not be redone.
    - ``K``: full-state gain of ``u = K x`` (zeros on the uncontrollable directions), from the
      stabilising DARE solution P of (A_cc, B_c, T_c' Q T_c, R) by the structure-preserving
      doubling algorithm (Chu, Fan, Lin 2005) with a fixed number of steps. Its error falls
      like rho^(2^k), rho the closed loop's spectral radius: 20 steps reach machine precision
      for rho up to 0.99999.
    - ``residual``: the DARE residual relative to 1 + ||P|| (max norms). A caller falls back to
      the staircase and :func:`dlqr` when it is not small (a direction that has become
      uncontrollable and unstable, which the coupling test cannot see).

    :func:`lqr_gain_parametric` is the same with Q, R and the scales as inputs (one compiled
    function serves every weighting).
    """
    import casadi as ca
    fn = lqr_gain_parametric(n, m, n_c, iterations)
    A, B = ca.SX.sym("A", n, n), ca.SX.sym("B", n, m)
    T, Ti = ca.SX.sym("T", n, n), ca.SX.sym("T_inv", n, n)
    out = fn(A, B, T, Ti, *(ca.DM(v) for v in gain_weights(Q, R, x_scale, u_scale)))
    return ca.Function(f"lqr_gain_{n}_{m}_{n_c}", [A, B, T, Ti], list(out))


def gain_weights(Q, R, x_scale, u_scale) -> tuple[np.ndarray, ...]:
    """Return the weight inputs of :func:`lqr_gain_parametric`: (Q, R, R^-1, x_scale, u_scale)."""
    R = np.asarray(R, float)
    return (np.asarray(Q, float), R, np.linalg.inv(R), np.asarray(x_scale, float),
            np.asarray(u_scale, float))


def lqr_gain_parametric(n: int, m: int, n_c: int, iterations: int = 20):
    """Build ``(A, B, T, T_inv, Q, R, R_inv, x_scale, u_scale) -> (K, residual, coupling)``.

    :func:`lqr_gain_function` with the weights (Q (n, n), R (m, m) positive definite and its
    inverse) and the staircase's scales (x_scale (n,), u_scale (m,)) as inputs
    (:func:`gain_weights` makes them).
    """
    import casadi as ca
    A, B = ca.SX.sym("A", n, n), ca.SX.sym("B", n, m)
    T, Ti = ca.SX.sym("T", n, n), ca.SX.sym("T_inv", n, n)
    Q, R, R_inv = ca.SX.sym("Q", n, n), ca.SX.sym("R", m, m), ca.SX.sym("R_inv", m, m)
    sx, su = ca.SX.sym("x_scale", n), ca.SX.sym("u_scale", m)
    At = ca.mtimes([Ti, A, T])
    Bt = ca.mtimes([Ti, B, ca.diag(su)])  # T = S_x Z: At is already the scaled block
    scale = (ca.norm_fro(ca.mtimes([ca.diag(1 / sx), A, ca.diag(sx)]))
             + ca.norm_fro(ca.mtimes([ca.diag(1 / sx), B, ca.diag(su)])))
    coupling = ca.fmax(ca.norm_fro(At[n_c:, :n_c]), ca.norm_fro(Bt[n_c:, :])) / ca.fmax(
        scale, np.finfo(float).tiny)
    Tc, Tic = T[:, :n_c], Ti[:n_c, :]
    A_cc, B_c = At[:n_c, :n_c], ca.mtimes(Tic, B)
    Qc = ca.mtimes([Tc.T, Q, Tc])
    Qc = 0.5 * (Qc + Qc.T)
    Ak, G, H = A_cc, ca.mtimes([B_c, R_inv, B_c.T]), Qc
    eye = ca.DM.eye(n_c)
    for _ in range(iterations):
        W = eye + ca.mtimes(G, H)
        WA = ca.solve(W, Ak)
        WG = ca.solve(W, G)
        Ak, G, H = (ca.mtimes(Ak, WA), G + ca.mtimes([Ak, WG, Ak.T]),
                    H + ca.mtimes([Ak.T, H, WA]))
        G, H = 0.5 * (G + G.T), 0.5 * (H + H.T)
    P = H
    Kc = ca.solve(R + ca.mtimes([B_c.T, P, B_c]), ca.mtimes([B_c.T, P, A_cc]))
    res = ca.mtimes([A_cc.T, P, A_cc]) - ca.mtimes([A_cc.T, P, B_c, Kc]) + Qc - P
    rel = ca.mmax(ca.fabs(res)) / (1 + ca.mmax(ca.fabs(P)))
    return ca.Function(f"lqr_gain_p_{n}_{m}_{n_c}", [A, B, T, Ti, Q, R, R_inv, sx, su],
                       [-ca.mtimes(Kc, Tic), rel, coupling])
