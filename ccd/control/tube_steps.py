"""Robust-MPC steps with the mission tube: two compiled calls a step, the tube's terms between.

The mission tube (``tube="mission"``) tightens every row by ||Z_e G + Z_u G_u||_1 over
generators that grow by n_d a step and are kept exactly (``ccd.control.tube``), so it cannot
live inside a fixed-size compiled graph as the horizon tube's steps do
(``ccd.control.unrolled``): such a graph would carry the mission's last generator count at
every step. :class:`TubeSteps` keeps the tube in numpy and cuts the rest of the step to two
compiled calls with nothing but the tube between them:

1. the fused call at x_k (``ccd.control.fused``: linearisation, gain, rows, and the tube's
   maps [Z_e Z_u], [A + B K; K], E w_c and E diag(w_r));
2. the tube's margin and shift (``ccd.control.tube.tube_terms``: the compiled kernel or
   numpy, as the controller's ``tube_kernel`` says, the step-by-step path's own choice, so
   the same bits);
3. one MX call that adds them to the bounds, poses and solves the QP (DAQP inside the call),
   checks the step as the step-by-step path would (``ccd.control.unrolled.qp_and_plant``) and
   steps the nominal plant; its inputs are bound to the fused call's output buffer (no copy);
4. the tube's propagation (the controller's ``_next_tube``, which its step calls too: the loads
   that add generators, the curvature box when asked).

The step-by-step path's Python around each step (argument checks, outcome and state objects,
the bounds' sums) is not run. Steps stop at the first one the in-call checks do not accept, which
the controller's step then takes itself, from the tube before it: the accepted steps are that
path's numbers bit for bit (the same functions on the same inputs; tests/test_rmpc.py), as for
the unrolled horizon tube.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from ccd.control.fused import FusedStep
from ccd.control.tube import Tube, tube_terms
from ccd.control.unrolled import (
    StepBlock,
    active_rows,
    check_function,
    qp_and_plant,
    qp_inputs,
    step_block,
)

__all__ = ["TubeSteps", "RUN_STEPS"]

# Steps per run. A run stops at the first step its checks do not accept, so a longer run
# wastes nothing there; it does waste the steps after one whose state leaves its bounds (the
# evaluator checks those after the run, as the unrolled path's). 25: the run's own setup and
# the evaluator's work per run (about 20 us, bench/run.py's rmpc section) are paid once per 25
# steps, and a run that leaves the bounds wastes at most a quarter of a 100-step mission.
RUN_STEPS = 25
# the fused outputs the QP call reads, in its input order (bound to the fused call's buffer)
_FROM_FUSED = ("a", "lba", "uba", "coupling", "residual", "A", "g")


class TubeSteps:
    """Consecutive steps of the fused robust MPC with the mission tube, as :meth:`run`.

    Parameters
    ----------
    fused : FusedStep
        The step's compiled call, built with ``tube=True`` (it returns the tube's maps).
    qp_fn : casadi.Function
        A stateless conic solver of the step's QP (``ccd.control.qp.conic_function``).
    H : ndarray (n_var, n_var)
        The QP's constant Hessian.
    plant_flat : casadi.Function
        The sampled plant's step with one flat input (x, u, d, p) and one flat output.
    row_scale : ndarray (n_rows,)
        The rows' scales (range units: the tube's terms are divided by them).
    sizes : tuple
        (n_x, n_u, n_d, n_p, horizon).
    compile : bool
        Compile the solution check to C (``ccd.compile``).
    kernel : callable or None
        The margins' compiled kernel (``ccd.control.tube.terms_kernel``), or None for
        numpy's: the controller's own, as its step computes them.
    """

    def __init__(self, fused: FusedStep, qp_fn: ca.Function, H: np.ndarray,
                 plant_flat: ca.Function, row_scale: np.ndarray, sizes: tuple,
                 compile: bool, kernel: Callable | None) -> None:
        n, m, nd, n_p, _ = sizes
        n_rows, n_var = fused.n_rows, fused.n_var
        seg = {name: ca.MX.sym(name, fused.flat_output(name).size) for name in _FROM_FUSED}
        margin, shift = ca.MX.sym("margin", n_rows), ca.MX.sym("shift", n_rows)
        x, u, d, p = (ca.MX.sym(name, size) for name, size in
                      (("x", n), ("u_prev", m), ("d", nd), ("p", n_p)))
        tol = ca.MX.sym("check_tol")
        inputs = [*seg.values(), margin, shift, x, u, d, p, tol]
        scale = ca.DM(row_scale)
        # the tightened bounds as the step-by-step path computes them (the same operations)
        seg = {**seg, "a": ca.reshape(seg["a"], n_rows, n_var),
               "lba": seg["lba"] + (margin - shift) / scale,
               "uba": seg["uba"] - (margin + shift) / scale}
        x_next, u_next, c0, ok = qp_and_plant(seg, qp_fn, qp_inputs(H),
                                              check_function(n_rows, n_var, compile), tol,
                                              plant_flat, (x, u, d, p))
        self.fn = ca.Function("rmpc_tube_step", inputs, [x_next, u_next, c0, ok])
        self.fused, self.sizes, self.kernel = fused, sizes, kernel
        # zero-copy buffers: the fused call's outputs are this call's first inputs
        self._buf, self._trigger = self.fn.buffer()
        # and its x, u_prev and p are the fused call's inputs
        bound = [*(fused.flat_output(name) for name in _FROM_FUSED), np.zeros(n_rows),
                 np.zeros(n_rows), *(fused.flat_input(name) for name in ("x", "u_e")),
                 np.zeros(nd), fused.flat_input("p"), np.zeros(1)]
        for i, a in enumerate(bound):
            self._buf.set_arg(i, memoryview(a))
        self._in = [bound[i] for i in (len(_FROM_FUSED), len(_FROM_FUSED) + 1, -3, -1)]
        self._out = [np.zeros(self.fn.nnz_out(i)) for i in range(self.fn.n_out())]
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))

    def run(self, problem, k: int, x, u_prev, previews, D, p, dec, rows, check_tol: float,
            tube: Tube, next_tube: Callable) -> tuple[StepBlock, Tube]:
        """Run steps k, k + 1, ... (at most ``RUN_STEPS``, inside the mission) from ``tube``.

        Returns the accepted steps (possibly none) and the tube after them. ``next_tube(tube,
        PhiK, Ew_c, EW, K, point)``: the controller's propagation (``point`` (x, u, d_e, p),
        for its curvature box), the one its step uses.

        The loop writes and reads the two calls' buffers directly (the writes of
        :meth:`FusedStep.evaluate`, with n_active and the terminal step written only where
        they change, at the mission's end): its Python is most of what a step costs besides
        the two calls and the tube's products.
        """
        n, m = self.sizes[:2]
        fused = self.fused
        fused.load(dec, p, rows.lb, rows.ub)
        v_margin, v_shift, v_d, v_tol = self._in
        v_tol[0] = check_tol
        o_x, o_u, o_c, o_ok = self._out
        Z, PhiK, EW, K = (fused.output(name) for name in ("Z", "PhiK", "EW", "K"))
        Ew_c = fused.output("Ew_c")[:, 0]
        v_x, v_u, v_prev, v_n, v_t = (fused.input(name) for name in
                                      ("x", "u_e", "preview", "n_active", "terminal_step"))
        trigger_fused = fused.call.trigger
        L = min(RUN_STEPS, problem.n_steps - k)
        n_active, terminal = (v.tolist() for v in
                              active_rows(problem, self.sizes[4], np.arange(k, k + L)))
        previews, D = previews[k:k + L], D[k:k + L]
        x_next, u, c = (np.empty((L, size)) for size in (n, m, m))
        Ks = np.empty((L, m, n))
        v_x[:, 0], v_u[:, 0] = x, u_prev
        kernel = self.kernel
        # numpy's scratch for the margin's product, the size of the run's last tube, used by
        # every step (the same memory each step: it stays in the cache)
        most = tube.H.shape[1] + L * (EW.shape[1] + n)  # n_d loads and a box a step, at most
        work = None if kernel else (np.empty(most * Z.shape[0]), np.ones(most))
        terms = (v_margin, v_shift)
        rows_at = None
        j = 0
        for j in range(L):
            v_prev[...] = previews[j]
            if (n_active[j], terminal[j]) != rows_at:  # changes only at the mission's end
                rows_at = n_active[j], terminal[j]
                v_n[...], v_t[...] = rows_at
            trigger_fused()
            if tube.H.shape[1] == 1:  # the deployed loop's start: no deviation yet
                v_margin[:] = v_shift[:] = 0.0
            else:
                tube_terms(Z, tube, terms, work, kernel)
            v_d[:] = D[j]
            self._trigger()
            if not o_ok[0]:
                break
            x_next[j], u[j], c[j], Ks[j] = o_x, o_u, o_c, K
            tube = next_tube(tube, PhiK, Ew_c, EW, Ks[j],
                             (x_next[j - 1] if j else x, u[j], previews[j][0], p))
            v_x[:, 0], v_u[:, 0] = o_x, o_u
        else:
            j = L
        return step_block(x, u_prev, x_next[:j], u[:j], c[:j], Ks[:j], j < L), tube
