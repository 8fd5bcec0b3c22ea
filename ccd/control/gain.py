"""LQR gain of the controllable subsystem, reusing the previous step's decomposition.

The decomposition is part of the controller state: :meth:`LQRGain.gain` takes the last one
and returns the one it used, so a step's gain depends on its arguments only.

A zero weight (``lqr_q``) on a state still leaves feedback on it when the state drives other,
weighted states: the LQR gain weighs the future cost that a deviation of that state causes
through the dynamics, not only its own term. Only a state that nothing weighted depends on
gets zero feedback (tests/test_rmpc.py checks both).
"""

from __future__ import annotations

import numpy as np

from ccd.linalg import (
    Decomposition,
    controllable_decomposition,
    dlqr,
    gain_weights,
    lqr_gain_parametric,
)
from ccd.model.plant import Packed

__all__ = ["LQRGain", "RANK_TOL", "RICCATI_TOL"]

RANK_TOL = 1e-9       # relative rank tolerance of the staircase (ccd.linalg)
RICCATI_TOL = 1e-10   # DARE residual (relative) accepted from the doubling algorithm


class LQRGain:
    """Full-state LQR gains on the controllable subsystem (u = c + K dx).

    Parameters
    ----------
    n_x, n_u : int
    Q, R : ndarray
        State and input weights (full-state; R positive definite).
    x_range, u_range : ndarray
        Scales of the staircase's rank decisions.
    compile : bool
        Compile the gain functions to C (``ccd.compile``).
    """

    def __init__(self, n_x: int, n_u: int, Q: np.ndarray, R: np.ndarray, x_range: np.ndarray,
                 u_range: np.ndarray, compile: bool) -> None:
        self.n_x, self.n_u = n_x, n_u
        self.Q, self.R, self.x_range, self.u_range = Q, R, x_range, u_range
        self.compile = compile
        # the weights and scales are inputs of the gain function (one compiled function
        # serves every weighting): (Q, R, R^-1, x_range, u_range)
        self.weights = gain_weights(Q, R, x_range, u_range)
        # built on first use per controllable dimension and never changed after: a memo of
        # pure functions, not state (a result never depends on which were built before)
        self._fns: dict[int, Packed] = {}

    def _fn(self, n_c: int) -> Packed:
        fn = self._fns.get(n_c)
        if fn is None:
            fn = Packed(lqr_gain_parametric(self.n_x, self.n_u, n_c), compile=self.compile)
            self._fns[n_c] = fn
        return fn

    def gain(self, lin, last: Decomposition | None
             ) -> tuple[np.ndarray, int, Decomposition]:
        """Gain at a linearisation, given the previous step's decomposition (or None).

        The previous decomposition is reused while it still decomposes (A, B) (its coupling
        blocks below the staircase's rank threshold); the Riccati equation is solved by the
        doubling algorithm in one compiled call (``ccd.linalg.lqr_gain_parametric``). When it
        no longer holds or the doubling residual is not small, the staircase runs again, and
        SLICOT's SB02OD (``ccd.linalg.dlqr``) is the last resort.

        Returns
        -------
        K : ndarray (n_u, n_x)
        n_controllable : int
        decomposition : Decomposition
            The one used (the next step's ``last``).

        Raises
        ------
        NotStabilizableError
            No stabilising Riccati solution. (With no controllable direction the gain is
            zero; uncontrollable modes are not checked for stability here: an integrating
            one such as the dual tank's total mass is normal, and the robust rows and the
            mission tube account for what it does.)
        """
        if last is not None and last.n_controllable:
            K, res, coupling = self._fn(last.n_controllable)(lin.A, lin.B, last.T, last.T_inv,
                                                              *self.weights)
            if coupling[0, 0] <= RANK_TOL and res[0, 0] <= RICCATI_TOL:
                return K, last.n_controllable, last
        dec = controllable_decomposition(lin.A, lin.B, self.x_range, self.u_range,
                                         tol=RANK_TOL)
        nc = dec.n_controllable
        if nc == 0:  # nothing to feed back: no gain (the robust rows judge the open loop)
            return np.zeros((self.n_u, self.n_x)), 0, dec
        K, res, _ = self._fn(nc)(lin.A, lin.B, dec.T, dec.T_inv, *self.weights)
        if res[0, 0] <= RICCATI_TOL:
            return K, nc, dec
        A_cc, _, _, B_c = dec.blocks(lin.A, lin.B)
        T_c = dec.T[:, :nc]
        Q_c = T_c.T @ self.Q @ T_c
        # (A_cc, B_c) is controllable by construction: no second stabilisability check
        K_c, _ = dlqr(A_cc, B_c, 0.5 * (Q_c + Q_c.T), self.R, check=False)
        return -K_c @ dec.T_inv[:nc, :], nc, dec
