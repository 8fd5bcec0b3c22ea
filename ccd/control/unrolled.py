"""Several robust-MPC steps and the plant between them as one CasADi call, no Python per step.

While the staircase decomposition holds, a step of the robust MPC (paper's horizon tube,
``linearization="step"``, DAQP) is the fused compiled call (``ccd.control.fused``), one QP and
the nominal plant step x_{k+1} = F(x_k, u_k, d_k, p). :class:`UnrolledSteps` strings
``CHUNK_STEPS`` of them into one MX function with the QP solver inside (CasADi's DAQP
interface, which keeps nothing between solves), called through zero-copy buffers: the
Python around each step (about 45 us of a 90 us step, docs/performance.md) is paid once per
chunk.

Every step also evaluates, inside the call, what the step-by-step path checks before it
accepts a step (the decomposition's coupling and Riccati residual, the finiteness of the model
and of the rows, the empty-band gap, the QP solution's worst row), and returns 1 where all
pass. The caller accepts the chunk's steps up to
the first that fails any check, and takes that one step by step: that path then redoes the
decomposition, or reports the infeasibility, exactly as if no step had been unrolled. The
accepted steps are the step-by-step path's numbers bit for bit (the same compiled functions
on the same inputs; tests/test_rmpc.py), the only difference being the solution check's
A C, computed here in another summation order: a step is accepted here only with a margin
below the tolerance (``CHECK_MARGIN`` plus a bound on that rounding), and a step inside that
margin goes step by step.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from ccd.compile import compiled
from ccd.control.fused import FusedStep
from ccd.control.gain import RANK_TOL, RICCATI_TOL

__all__ = ["UnrolledSteps", "StepBlock", "CHUNK_STEPS", "CHECK_MARGIN", "qp_and_plant",
           "qp_inputs", "check_function", "active_rows", "step_block"]

# Steps per call. A chunk runs to its end even when a step inside it fails (the steps after
# it are discarded), so a longer chunk wastes more on a mission that stops early; a shorter
# one pays the call's own cost more often. 10 steps: the call's overhead is about one step's
# cost, and an infeasible mission wastes at most 9 steps (bench/run.py's rmpc section,
# docs/performance.md).
CHUNK_STEPS = 10
# A C here and in numpy differ by rounding (bounded by the relative term in UnrolledSteps,
# at most 6.4e-13 on a feasible dual-tank mission's QPs): a solution whose worst row is within
# this and that bound of check_tol is left to the step-by-step check (range units; the absolute
# part covers the subtraction from the bounds, far below any tolerance a user sets).
CHECK_MARGIN = 1e-12
# Largest row matrix (entries) whose solution check is compiled to C: its compile time grows
# with it (0.7 s at the dual tank's 2000 entries, 7.7 s at 18000, 75 s at 72000: measured),
# past this it is evaluated by CasADi's virtual machine instead.
CHECK_COMPILE_MAX = 5000


class StepBlock(NamedTuple):
    """Consecutive accepted steps j = 0 .. size - 1 from mission step k.

    ``x_next`` (size, n_x): the nominal plant's state after each step; ``u``, ``c``, ``K``,
    ``x_e``, ``u_e``: what each step's :class:`ccd.control.protocol.StepOutcome` holds.
    ``declined``: the block stops before a step that the controller's step must take itself
    (so the caller takes it that way, without asking the fast path again).
    """

    x_next: np.ndarray
    u: np.ndarray
    c: np.ndarray
    K: np.ndarray
    x_e: np.ndarray
    u_e: np.ndarray
    declined: bool = False

    @property
    def size(self) -> int:
        """Number of steps in the block."""
        return self.x_next.shape[0]


class UnrolledSteps:
    """``CHUNK_STEPS`` steps of the fused robust MPC and the nominal plant as one call.

    Parameters
    ----------
    fused : FusedStep
        The step's compiled call (its flat function and constant inputs).
    qp_fn : casadi.Function
        A conic solver of the step's QP (``ccd.control.qp.conic_function``).
    H : ndarray (n_var, n_var)
        The QP's constant Hessian.
    plant_flat : casadi.Function
        The sampled plant's step with one flat input (x, u, d, p) and one flat output.
    sizes : tuple
        (n_x, n_u, n_d, n_p, horizon).
    compile : bool
        Compile the solution check to C (``ccd.compile``).
    """

    def __init__(self, fused: FusedStep, qp_fn: ca.Function, H: np.ndarray,
                 plant_flat: ca.Function, sizes: tuple, compile: bool) -> None:
        n, m, nd, n_p, N = sizes
        L = CHUNK_STEPS
        flat = fused.call.fn
        n_rows, n_var = fused.n_rows, fused.n_var
        x0, u0 = ca.MX.sym("x", n), ca.MX.sym("u_prev", m)
        preview, d = ca.MX.sym("previews", N, nd * L), ca.MX.sym("d", nd, L)
        n_active, terminal = ca.MX.sym("n_active", L), ca.MX.sym("terminal_step", L)
        p, T, Ti = ca.MX.sym("p", n_p), ca.MX.sym("T", n, n), ca.MX.sym("T_inv", n, n)
        row_lb, row_ub = ca.MX.sym("row_lb", n_rows), ca.MX.sym("row_ub", n_rows)
        tol = ca.MX.sym("check_tol")
        constants = [ca.DM(np.ravel(c, order="F")) for c in fused.constants]
        self.check = check = check_function(n_rows, n_var, compile)
        shared = qp_inputs(H)
        offsets = np.concatenate([[0], np.cumsum(fused.out_sizes)]).astype(int)
        part = dict(zip(fused.out_names, zip(offsets[:-1], offsets[1:], strict=True),
                        strict=True))
        out = {k: [] for k in ("x", "u", "c", "K", "ok")}
        x, u = x0, u0
        for j in range(L):
            o = flat(ca.vertcat(x, u, ca.vec(preview[:, j * nd:(j + 1) * nd]), p, ca.vec(T),
                                ca.vec(Ti), n_active[j], terminal[j], row_lb, row_ub,
                                *constants))
            seg = {name: o[int(a):int(b)] for name, (a, b) in part.items()}
            # the row matrix once, as the QP takes it (every use reads this one copy)
            seg["a"] = ca.reshape(seg["a"], n_rows, n_var)
            x_next, u_next, c0, ok = qp_and_plant(seg, qp_fn, shared, check, tol, plant_flat,
                                                  (x, u, d[:, j], p))
            for key, v in (("x", x_next), ("u", u_next), ("c", c0), ("K", seg["K"]),
                           ("ok", ok)):
                out[key].append(v)
            x, u = x_next, u_next
        inputs = [x0, u0, preview, d, n_active, terminal, p, T, Ti, row_lb, row_ub, tol]
        self.fn = ca.Function("rmpc_unrolled", inputs,
                              [ca.horzcat(*out[k]) for k in ("x", "u", "c", "K", "ok")])
        self.sizes = sizes
        # zero-copy buffers, bound once: a call writes the inputs and reads the outputs
        self._buf, self._trigger = self.fn.buffer()
        self._in = [np.zeros(self.fn.size_in(i), order="F") for i in range(self.fn.n_in())]
        self._out = [np.zeros(self.fn.size_out(i), order="F") for i in range(self.fn.n_out())]
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a.reshape(-1, order="F")))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a.reshape(-1, order="F")))
        # the previews' input (N, n_d L), column-major, seen as (L, n_d, N): step j's block
        # (a view: the transpose of a column-major array is row-major, so reshape never copies)
        self._previews = self._in[2].T.reshape(L, nd, N)

    def run(self, problem, k: int, x, u_prev, previews, D, p, dec, rows,
            check_tol: float) -> StepBlock:
        """Run steps k .. k + CHUNK_STEPS - 1 (inside the mission); return the accepted ones.

        ``previews`` (n_steps, N, n_d) and ``D`` (n_steps, n_d): the mission's; ``rows``
        the controller's ``RowLayout`` (its bounds).
        """
        n = problem.n_steps
        ks = np.minimum(np.arange(k, k + CHUNK_STEPS), n - 1)  # past the end: padding
        block = self(x, u_prev, previews[ks], D[ks], *active_rows(problem, self.sizes[4], ks),
                     p, dec, rows.lb, rows.ub, check_tol)
        if block.size <= n - k:
            return block
        # the padding past the mission's end: the steps inside it are all accepted ones
        return StepBlock(*(v[:n - k] for v in block[:6]))

    def __call__(self, x, u_prev, previews, d, n_active, terminal, p, dec, row_lb, row_ub,
                 check_tol: float) -> StepBlock:
        """Run ``CHUNK_STEPS`` steps and return the accepted ones (possibly none).

        ``previews`` (CHUNK_STEPS, N, n_d), ``d`` (CHUNK_STEPS, n_d), ``n_active`` and
        ``terminal`` (CHUNK_STEPS,): each step's preview, nominal disturbance, active rows
        and terminal step, the rows past the mission's end padded with any valid values
        (their steps are discarded by the caller).
        """
        n, m = self.sizes[:2]
        vx, vu, _, vd, vn, vt, vp, vT, vTi, vlb, vub, vtol = self._in
        vx[:, 0], vu[:, 0], vp[:, 0] = x, u_prev, p
        self._previews[...] = np.swapaxes(previews, 1, 2)
        vd[...] = np.asarray(d).T
        vn[:, 0], vt[:, 0] = n_active, terminal
        vT[...], vTi[...] = dec.T, dec.T_inv
        vlb[:, 0], vub[:, 0], vtol[0, 0] = row_lb, row_ub, check_tol
        self._trigger()
        X, U, Cs, Ks, ok = self._out
        failed = np.flatnonzero(ok[0] == 0)
        j = int(failed[0]) if failed.size else ok.shape[1]
        K = Ks[:, :j].T.reshape((j, n, m)).transpose(0, 2, 1).copy()  # column-major (m, n)
        return step_block(x, u_prev, X[:, :j].T.copy(), U[:, :j].T.copy(), Cs[:, :j].T.copy(),
                          K, bool(failed.size))


def step_block(x, u_prev, x_next, u, c, K, declined: bool) -> StepBlock:
    """Return the block of steps taken from state x after input u_prev.

    Each step's linearisation point (x_e, u_e) is the state and the input before it.
    """
    j, n, m = x_next.shape[0], x_next.shape[1], u.shape[1]
    x_e, u_e = np.empty((j, n)), np.empty((j, m))
    if j:
        x_e[0], x_e[1:], u_e[0], u_e[1:] = x, x_next[:-1], u_prev, u[:-1]
    return StepBlock(x_next, u, c, K, x_e, u_e, declined)


def active_rows(problem, horizon: int, ks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return each step's active horizon rows and terminal step (-1: none).

    min(N_p, n_steps - k) rows, as the controller's step computes them (the shrinking horizon
    at the mission's end).
    """
    left = problem.n_steps - ks
    terminal = (np.where(left <= horizon, left, -1) if problem.n_terminal
                else np.full(ks.size, -1))
    return np.minimum(horizon, left), terminal


def qp_inputs(H: np.ndarray) -> dict:
    """Return the QP's inputs that every step shares, as constants of an MX graph.

    Its constant Hessian, no gradient, no bounds on the variables, a cold start: made once per
    graph (each constant is a node the graph copies at every call).
    """
    n_var = H.shape[0]
    zeros_v = ca.DM.zeros(n_var)
    return {"h": ca.DM(H), "g": zeros_v, "lbx": -ca.inf, "ubx": ca.inf, "x0": zeros_v,
            "lam_x0": zeros_v}


def qp_and_plant(seg: dict, qp_fn: ca.Function, shared: dict, check: ca.Function, tol: ca.MX,
                 plant_flat: ca.Function, point: tuple) -> tuple:
    """One step after the fused call (MX): the QP, its checks and the nominal plant's step.

    ``seg``: the fused call's outputs by name (``a`` as the (n_rows, n_var) row matrix, the
    bounds with any tube terms added); ``shared``: :func:`qp_inputs`; ``point`` (x, u_prev, d,
    p). Returns (x_next, u, c0, ok), ``ok`` as :func:`_accepted`.
    """
    x, u, d, p = point
    n_rows, n_var = seg["a"].shape
    lba, uba, before, a_sq = _before_qp(seg)
    C = qp_fn(a=seg["a"], lba=lba, uba=uba, lam_a0=ca.DM.zeros(n_rows), **shared)["x"]
    c0 = C[:u.numel()]
    u_next = u + c0
    x_next = plant_flat(ca.vertcat(x, u_next, d, p))
    # two summation orders of a row's A C differ by at most 2 n_var eps sum_j |A_ij C_j|
    # (each within n_var eps of it; Higham, Accuracy and Stability, Sec. 3.1): doubled, times
    # a bound on that sum (Cauchy-Schwarz: ||A_i|| ||C|| <= ||A||_F ||C||)
    rounding = 4 * n_var * np.finfo(float).eps * ca.sqrt(a_sq * ca.dot(C, C))
    return x_next, u_next, c0, _accepted(before, check(seg["a"], C, lba, uba), tol, rounding)


def _before_qp(seg: dict) -> tuple:
    """Return the QP's bounds and the checks before it, from the fused call's outputs (MX).

    ``uba`` is max(uba, lba) as in the step-by-step path. The checks: the decomposition's
    coupling and Riccati residual; whether the model (A, g) and the rows are finite, and small
    enough that no sum of them overflows in any order (a squared norm below infinity: entries
    under 1e154, so numpy's sums, which the step-by-step path checks, are finite exactly when
    these are); the empty band's gap; whether the QP is posed (no NaN bound and none at the
    wrong infinity: DAQP raises on those, so such a step's QP gets trivial bounds and the
    step fails its checks) with its finite bounds as small. (s <= inf is false for a NaN
    only; CasADi simplifies s == s to true, and its max skips a NaN. Dot products, not MX's
    sums: those are matrix products.) Also returned: ||A||_F^2 (``a`` the row matrix).
    """
    lba, uba_raw = seg["lba"], seg["uba"]
    uba = ca.fmax(uba_raw, lba)
    model = ca.vertcat(seg["A"], seg["g"])
    finite_lb = ca.if_else(lba > -ca.inf, lba, 0)
    finite_ub = ca.if_else(uba < ca.inf, uba, 0)
    ones = ca.DM.ones(lba.numel())  # a sum as a dot product: one loop, not a matrix product
    posed = ((ca.dot(ones, lba) <= ca.inf) * (ca.dot(ones, uba) <= ca.inf)
             * (ca.mmax(lba) < ca.inf)
             * (ca.mmin(uba) > -ca.inf) * (ca.dot(finite_lb, finite_lb) < ca.inf)
             * (ca.dot(finite_ub, finite_ub) < ca.inf))
    a_sq = ca.dot(seg["a"], seg["a"])
    before = ca.vertcat(seg["coupling"], seg["residual"], ca.dot(model, model) < ca.inf,
                        a_sq < ca.inf, ca.mmax(lba - uba_raw), posed)
    return ca.if_else(posed, lba, -1), ca.if_else(posed, uba, 1), before, a_sq


def _accepted(before, after, tol, rounding) -> ca.MX:
    """Return 1 where the step-by-step path would accept the step as computed here, else 0.

    ``before`` (coupling, residual, model_ok, a_ok, gap, posed) from :func:`_before_qp`,
    ``after`` (worst row, sum C, sum A C) from the solution check; ``rounding`` the bound on
    the check's other summation order. (|s| < inf is false for an infinite s and a NaN.)
    """
    coupling, residual, model_ok, a_ok, gap, posed = ca.vertsplit(before)
    viol, c_sum, az_sum = ca.vertsplit(after)
    return ((coupling <= RANK_TOL) * (residual <= RICCATI_TOL) * model_ok * a_ok * posed
            * (gap <= tol) * (ca.fabs(c_sum) < ca.inf) * (ca.fabs(az_sum) < ca.inf)
            * (viol <= tol - CHECK_MARGIN - rounding))


def check_function(n_rows: int, n_var: int, compile: bool) -> ca.Function:
    """Return the solution check (A, C, lba, uba) -> (worst row, sum C, sum A C).

    The controller's check. Compiled (SX, then C; with ``compile``) up to
    ``CHECK_COMPILE_MAX`` entries of A: as an MX product it cost more than the rest of the
    unrolled step's glue together (docs/performance.md); past that, compiling it would take
    longer than it saves.
    """
    compile = compile and n_rows * n_var <= CHECK_COMPILE_MAX
    sym = ca.SX if compile else ca.MX
    A, C = sym.sym("A", n_rows, n_var), sym.sym("C", n_var)
    lba, uba = sym.sym("lba", n_rows), sym.sym("uba", n_rows)
    az = ca.mtimes(A, C)
    fn = ca.Function("rmpc_solution_check", [A, C, lba, uba],
                     [ca.vertcat(ca.mmax(ca.fmax(lba - az, az - uba)), ca.sum1(C),
                                 ca.sum1(az))])
    return compiled(fn) if compile else fn
