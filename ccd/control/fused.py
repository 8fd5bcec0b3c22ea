"""The robust MPC's step as one compiled call: linearisation, gain, robust rows, tightening.

While the previous step's staircase decomposition still holds (the common case: it is redone
only when the controllable subspace moves), a step of ``linearization="step"`` needs the
linearisation at (x_k, u_{k-1}, d_k), the LQR gain of the known decomposition, the robust rows
of the horizon and their tightening. Called one by one, each costs its own argument packing in
Python, which was more than their arithmetic (docs/performance.md). :class:`FusedStep` builds
them as one SX function with one flat input and one flat output, compiled to C, per
controllable dimension n_c; it also returns the checks that decide whether the decomposition
still holds (its coupling blocks, the Riccati residual), so the controller falls back to the
step-by-step path exactly where that path would have redone the decomposition.

The mission tube's margin and shift depend on this step's gain (through the rows'
sensitivities [Z_e Z_u], also returned with the deviation maps [A + B K; K]): the caller
adds them to the tightened bounds,
which are affine in them.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from ccd.control.qp import RobustQP
from ccd.control.rows import model_parameters
from ccd.linalg import Decomposition, lqr_gain_parametric
from ccd.model.calls import FlatCall, flat_function, flat_slices
from ccd.model.plant import Linearization

__all__ = ["FusedStep", "FusedOutcome"]

# the inputs of the fused call, in order, before the constant ones (weights, scales, W)
_IN_NAMES = ("x", "u_e", "preview", "p", "T", "T_inv", "n_active", "terminal_step", "row_lb",
             "row_ub")
_LIN_NAMES = ("g", "A", "B", "E", "h", "Hx", "Hu", "Hd", "t", "Tx", "Tu", "Td")


class FusedOutcome(NamedTuple):
    """What one fused call produced.

    The model and the gain are copies; the rows (``a``, ``lba``, ``uba``) and the mission
    tube's maps (``Z``, ``PhiK``, ``Ew_c``, ``EW``) are views of the call's buffer, valid until
    its next call (the step that made them uses them and keeps none).

    ``A``, ``B``, ``E``, ``g``: the linear model (``ccd.model.plant.Linearization``'s); ``a``
    the scaled row matrix (flat, column-major), ``lba``, ``uba`` the tightened bounds
    (without a mission tube's terms); ``Z`` = [Z_e Z_u] the rows' sensitivities to the
    deviation and the last input's, ``PhiK`` = [A + B K; K] the deviation maps, ``Ew_c`` and
    ``EW`` = E diag(w_r) the load's centre and generators (mission tube);
    ``H``, ``h_g`` the QP's Hessian and gradient with an output cost.
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    g: np.ndarray
    K: np.ndarray
    coupling: float
    residual: float
    a: np.ndarray
    lba: np.ndarray
    uba: np.ndarray
    Z: np.ndarray | None
    PhiK: np.ndarray | None
    Ew_c: np.ndarray | None
    EW: np.ndarray | None
    H: np.ndarray | None
    h_g: np.ndarray | None


class FusedStep:
    """One compiled call per step for a known decomposition with n_c controllable directions.

    Parameters
    ----------
    problem : Problem
    lin : casadi.SXFunction
        The sampled plant's linearisation ``(x, u, d, p) -> (g, A, B, E, h, ..., Td)``.
    qp : RobustQP
        The rows and their tightening (its ``rows_function``, ``tube_function``).
    n_c : int
        Controllable dimension of the decompositions this call serves.
    weights : tuple of ndarray
        The gain's weight inputs (Q, R, R^-1, x_scale, u_scale): ``LQRGain.weights``.
    tube : bool
        Also return the mission tube's maps: the rows' sensitivities [Z_e Z_u], the deviation
        maps [A + B K; K], E w_c and E diag(w_r).
    compile : bool
    """

    def __init__(self, problem, lin: ca.Function, qp: RobustQP, n_c: int, weights: tuple,
                 tube: bool, compile: bool) -> None:
        pr, N = problem, qp.N
        n, m, nd = pr.n_x, pr.n_u, pr.n_d
        x, u = ca.SX.sym("x", n), ca.SX.sym("u_e", m)
        preview, p = ca.SX.sym("preview", N, nd), ca.SX.sym("p", pr.n_p)
        T, Ti = ca.SX.sym("T", n, n), ca.SX.sym("T_inv", n, n)
        n_active, terminal = ca.SX.sym("n_active"), ca.SX.sym("terminal_step")
        row_lb, row_ub = ca.SX.sym("row_lb", qp.n_rows), ca.SX.sym("row_ub", qp.n_rows)
        d_e = preview[0, :].T
        parts = dict(zip(_LIN_NAMES, lin(x, u, d_e, p), strict=True))
        # the weights, the scales and W are inputs: one compiled function serves them all
        weight_syms = [ca.SX.sym(name, *np.shape(np.atleast_1d(v)))
                       for name, v in zip(("Q", "R", "R_inv", "x_scale", "u_scale"), weights,
                                          strict=True)]
        w_c, w_r = ca.SX.sym("w_c", nd), ca.SX.sym("w_r", nd)
        K, residual, coupling = lqr_gain_parametric(n, m, n_c)(parts["A"], parts["B"], T, Ti,
                                                              *weight_syms)
        model = Linearization(**parts)
        dd = (preview - ca.repmat(d_e.T, N, 1)).T
        values = model_parameters(pr, model, K, dd, x, u)
        params = [values[k] for k in qp.param_names]
        zeros = ca.DM.zeros(qp.n_rows)
        rows = qp.rows_function(*params, n_active, terminal, row_lb, row_ub, zeros, zeros,
                                w_c, w_r)
        # the mission tube's row map [Z_e Z_u], its deviation maps [A + B K; K] and the
        # load's centre and generators through E (ccd.control.tube.propagate)
        tube_maps = ([ca.horzcat(*qp.tube_function(*params)),
                      ca.vertcat(parts["A"] + ca.mtimes(parts["B"], K), K),
                      ca.mtimes(parts["E"], w_c), parts["E"] * ca.repmat(w_r.T, n, 1)]
                     if tube else [])
        lin_out = [parts[k] for k in ("A", "B", "E", "g")]
        outputs = [*rows[:3], K, coupling, residual, *lin_out, *tube_maps, *rows[3:]]
        names = ["a", "lba", "uba", "K", "coupling", "residual", "A", "B", "E", "g",
                 *(["Z", "PhiK", "Ew_c", "EW"] if tube else []),
                 *(["H", "h_g"] if qp.variable_cost else [])]
        inputs = [x, u, preview, p, T, Ti, n_active, terminal, row_lb, row_ub, *weight_syms,
                  w_c, w_r]
        self.constants = [*weights, qp.w_c, qp.w_r]
        fn = ca.Function(f"rmpc_fused_{n_c}", inputs, outputs)
        self.call = FlatCall(flat_function(fn, f"rmpc_fused_{n_c}_flat", compile, expand=True))
        self.out_names = names
        self.out_sizes = [fn.numel_out(i) for i in range(fn.n_out())]
        # views into the call's buffers, made once: a step writes and reads through them
        self._inputs = [self.call.input[s].reshape(fn.size_in(i), order="F") for i, s in
                        enumerate(flat_slices([fn.numel_in(i) for i in range(fn.n_in())]))]
        self._outputs = dict(zip(names, (
            self.call.output[s].reshape(fn.size_out(i), order="F") for i, s in
            enumerate(flat_slices([fn.numel_out(i) for i in range(fn.n_out())]))),
            strict=True))
        self.n_var, self.n_rows = qp.n_var, qp.n_rows
        # the weights, scales and W of this controller: written once (this call's buffer is
        # its own and they never change)
        for view, value in zip(self._inputs[10:], self.constants, strict=True):
            view[...] = np.reshape(value, view.shape, order="F")

    def load(self, dec: Decomposition, p, row_lb, row_ub) -> None:
        """Write the inputs that consecutive steps share into the call's buffer.

        They are the decomposition, p and the rows' bounds.
        """
        vp, vT, vTi, vlb, vub = (self._inputs[i] for i in (3, 4, 5, 8, 9))
        vp[:, 0] = p
        vT[...] = dec.T
        vTi[...] = dec.T_inv
        vlb[:, 0] = row_lb
        vub[:, 0] = row_ub

    def evaluate(self, x, u_e, preview, n_active: int, terminal_step: int) -> None:
        """Evaluate at a step into the call's buffer (after :meth:`load`).

        Read the outputs with :meth:`output` or :meth:`flat_output`.
        """
        vx, vu, vprev = self._inputs[:3]
        vx[:, 0] = x
        vu[:, 0] = u_e
        vprev[...] = preview
        self._inputs[6][...] = n_active
        self._inputs[7][...] = terminal_step
        self.call.trigger()

    def output(self, name: str) -> np.ndarray:
        """One output in its shape, a view of the call's buffer (valid until the next call)."""
        return self._outputs[name]

    def input(self, name: str) -> np.ndarray:
        """One of the per-step inputs in its shape, a view of the call's buffer.

        For writing a step into: "x", "u_e", "preview", "p", "n_active", "terminal_step".
        """
        return self._inputs[_IN_NAMES.index(name)]

    def flat_input(self, name: str) -> np.ndarray:
        """As :meth:`input`, as a 1-D view (to bind another call's input to)."""
        return self.input(name).reshape(-1, order="F")

    def flat_output(self, name: str) -> np.ndarray:
        """One output as a 1-D view of the call's buffer (column-major).

        Valid until the next call: bind it, do not keep it.
        """
        return self._outputs[name].reshape(-1, order="F")

    def __call__(self, x, u_e, preview, p, dec: Decomposition, n_active: int,
                 terminal_step: int, row_lb, row_ub) -> FusedOutcome:
        """Evaluate at a step; see :class:`FusedOutcome`."""
        self.load(dec, p, row_lb, row_ub)
        self.evaluate(x, u_e, preview, n_active, terminal_step)
        o = self._outputs
        tube = ((o["Z"], o["PhiK"], o["Ew_c"][:, 0], o["EW"]) if "Z" in o else (None,) * 4)
        cost = ((o["H"].reshape((self.n_var, self.n_var), order="F").copy(),
                 o["h_g"][:, 0].copy()) if "H" in o else (None, None))
        return FusedOutcome(o["A"].copy(), o["B"].copy(), o["E"].copy(), o["g"][:, 0].copy(),
                            o["K"].copy(), float(o["coupling"][0, 0]),
                            float(o["residual"][0, 0]), o["a"][:, 0], o["lba"][:, 0],
                            o["uba"][:, 0], *tube, *cost)
