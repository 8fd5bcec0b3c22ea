"""The exact robust QP of one step: the tightened rows in one compiled call, then the QP solver.

For a box W = {w_c +- r} "z <= z_max for all W" is exactly Z_c C <= z_max - z_0 - Z_w w_c -
|Z_w| r (the max of a linear function over a box is at a vertex, row by row), and likewise for
lower bounds; a mission tube adds its margin and shift. The cost C'RC has no w, so the robust
problem is one strictly convex QP, feasible or not (h_k of Alg. 1). YALMIP calls this
"explicit maximisation" for box uncertainty.

Converting numpy arguments at a CasADi call costs tens of microseconds whatever their size, so
the rows and their tightening are one compiled CasADi function with one flat input and one
flat output, called through zero-copy buffers (``ccd.model.plant.FlatCall``), and the QP is
a dense active-set solver instance called through its own buffers (:class:`QPSolver`:
qpOASES's hot start is controller state, so one instance per mission; DAQP keeps nothing
between solves, so one serves them all). DAQP (a dual active-set method for small dense MPC
QPs) is the default: 15-24 against 71-96 microseconds per QP for qpOASES on a dual-tank
mission's QPs, same solutions to 1e-15 (``bench/qp_solvers.py``; docs/performance.md).
"""

from __future__ import annotations

import contextlib
import os
import sys

import casadi as ca
import numpy as np

from ccd.control.rows import RowLayout, row_maps_function
from ccd.model.calls import FlatCall, Packed, flat_function, flat_slices
from ccd.model.problem import Problem

__all__ = ["RobustQP", "QPSolver", "conic_function", "quiet_stdout"]


class RobustQP:
    """Row maps and the tightened QP of a horizon, built once.

    Parameters
    ----------
    problem : Problem
    rows : RowLayout
    horizon : int
    R_cost : ndarray (n_u,)
        Effort weights of J = sum c_i' R c_i.
    w_c, w_r : ndarray (n_d,)
        Centre and half-width of W.
    qp_solver : {"daqp", "qpoases"} or None
        The QP solver :meth:`new_solver` instantiates (None: rows only, for another solver).
    compile : bool
        Compile the row construction to C (``ccd.compile``).
    time_varying : bool
        One linear model per horizon step around a plan (``linearization="trajectory"``).
    row_cost : ndarray (n_rows,), optional
        Weights of a quadratic cost on the rows' nominal predicted values (the robust MPC's
        ``output_cost``): J = sum c_i' R c_i + sum_r q_r (z_r / scale_r)^2, with z_r at the
        centre of W; the QP's Hessian and gradient then vary with the step.
    check_tol : float
        The controller's solution check (range units); sets DAQP's feasibility tolerance.
    """

    def __init__(self, problem: Problem, rows: RowLayout, horizon: int, R_cost: np.ndarray,
                 w_c: np.ndarray, w_r: np.ndarray, qp_solver: str | None, compile: bool,
                 time_varying: bool = False, row_cost: np.ndarray | None = None,
                 check_tol: float = 1e-8) -> None:
        self.problem, self.rows, self.N = problem, rows, horizon
        self.check_tol = check_tol
        self.w_c, self.w_r = w_c, w_r
        self.H = np.diag(np.tile(2.0 * R_cost, horizon))
        maps, sym, (Zc, z0, Zw, Ze, Zu) = row_maps_function(problem, rows, horizon,
                                                            time_varying)
        self.maps_fn = maps
        self.param_names = list(sym)
        params = [sym[k] for k in self.param_names]
        self.tube_function = ca.Function("rmpc_tube_maps", params, [Ze, Zu])
        self.tube_fn = Packed(self.tube_function.expand())
        n_var, n_rows = horizon * problem.n_u, rows.size
        self.n_var, self.n_rows = n_var, n_rows
        self.qp_solver = qp_solver
        self._shared: QPSolver | None = None
        n_active = ca.MX.sym("n_active")
        terminal_step = ca.MX.sym("terminal_step")  # horizon step of the mission's end, or -1
        # the rows' bounds are inputs, not constants: a back-off (or any bound change) reuses
        # the same compiled function
        row_lb, row_ub = ca.MX.sym("row_lb", n_rows), ca.MX.sym("row_ub", n_rows)
        t_margin, t_shift = ca.MX.sym("tube_margin", n_rows), ca.MX.sym("tube_shift", n_rows)
        # W's centre and half-width are inputs too (one compiled function for every W)
        w_c_s, w_r_s = ca.MX.sym("w_c", problem.n_d), ca.MX.sym("w_r", problem.n_d)
        s = ca.DM(rows.scale)
        margin = ca.mtimes(ca.fabs(Zw), ca.repmat(w_r_s, horizon, 1)) + t_margin
        shift = z0 + ca.mtimes(Zw, ca.repmat(w_c_s, horizon, 1)) + t_shift
        last = ca.DM(np.where(rows.kind == 0, 0, -1)) + n_active
        is_end = ca.DM((rows.kind == 4).astype(float))
        inactive = ca.if_else(is_end, ca.DM(rows.step) != terminal_step, ca.DM(rows.step) > last)
        lba = ca.if_else(inactive, -np.inf, (row_lb - shift + margin) / s)
        uba = ca.if_else(inactive, np.inf, (row_ub - shift - margin) / s)
        A = ca.mtimes(ca.diag(1 / s), Zc)
        inputs = [*params, n_active, terminal_step, row_lb, row_ub, t_margin, t_shift, w_c_s,
                  w_r_s]
        # outputs [A (column-major), lba, uba] (+ [H, g] with an output cost); an empty band
        # (lba > uba) is reported through the gap lba - uba, and the QP gets max(uba, lba)
        outputs = [ca.vec(ca.densify(A)), lba, uba]
        self.variable_cost = row_cost is not None and bool(np.any(row_cost))
        if self.variable_cost:  # H = H_R + 2 Zq' Q Zq, g = 2 Zq' Q z_q (nominal rows, scaled)
            sel = np.flatnonzero(row_cost)
            q = ca.DM(row_cost[sel] / rows.scale[sel] ** 2)
            Zq = Zc[sel.tolist(), :]
            zq = shift[sel.tolist()]
            H = ca.DM(self.H) + 2 * ca.mtimes([Zq.T, ca.diag(q), Zq])
            outputs += [ca.vec(ca.densify(H)), ca.densify(2 * ca.mtimes(Zq.T, q * zq))]
        # the rows as a function of the step parameters (the fused step embeds it)
        self.rows_function = ca.Function("rmpc_rows", inputs, outputs)
        self.out_sizes = [n_rows * n_var, n_rows, n_rows] + (
            [n_var * n_var, n_var] if self.variable_cost else [])
        self._fn = FlatCall(flat_function(self.rows_function, "rmpc_rows_flat", compile,
                                          expand=True))
        self._in = flat_slices([v.numel() for v in inputs])
        self._out = flat_slices(self.out_sizes)

    def args(self, values: dict) -> list:
        """Return the step parameters in the order of the compiled functions."""
        return [values[k] for k in self.param_names]

    def tube_maps(self, args: list) -> tuple[np.ndarray, np.ndarray]:
        """(Z_e, Z_u): the rows' sensitivities to the start deviation and the last input's."""
        return tuple(self.tube_fn(*args))

    def new_solver(self) -> QPSolver | None:
        """Return the QP solver instance for one mission (None without the QP).

        qpOASES, through CasADi, hot-starts every solve from the previous one in the same
        instance: its active set and factorisations are state. A fresh instance per mission,
        carried in the controller state, makes a mission's result depend on that mission
        alone (and costs about 0.3 ms). CasADi's DAQP solves every QP from scratch (the same
        bits whatever it solved before: tests/test_rmpc.py), so one instance, made on first
        use, serves all missions (a memo of a pure function, as the compiled functions).
        """
        if self.qp_solver is None:
            return None
        if self.qp_solver in STATELESS:  # no hot start: one instance serves every mission
            if self._shared is None:
                self._shared = QPSolver(self.H, self.n_rows, plugin=self.qp_solver,
                                        check_tol=self.check_tol)
            return self._shared
        return QPSolver(self.H, self.n_rows, plugin=self.qp_solver, check_tol=self.check_tol)

    def tighten(self, args: list, n_active: int, terminal_step: int, row_lb: np.ndarray,
                row_ub: np.ndarray, t_margin: np.ndarray, t_shift: np.ndarray
                ) -> tuple[np.ndarray, ...]:
        """One compiled call: the scaled row matrix A, the tightened bounds and their gaps."""
        z = self._fn.input
        values = (*args, n_active, terminal_step)
        for a, sl in zip(values, self._in, strict=False):
            z[sl] = np.ravel(a, order="F")
        # the bounds, tube terms and W: written only when they differ from what the buffer
        # holds (the same arrays at every step of a mission; zeros without a mission tube)
        for a, sl in zip((row_lb, row_ub, t_margin, t_shift, self.w_c, self.w_r),
                         self._in[len(values):], strict=True):
            if not np.array_equal(z[sl], a):
                z[sl] = a
        self._fn.trigger()
        return self.qp_rows(*(self._fn.output[sl] for sl in self._out[:3]))

    def qp_rows(self, a: np.ndarray, lba: np.ndarray, uba: np.ndarray
                ) -> tuple[np.ndarray, ...]:
        """Return (A, lba, max(uba, lba), lba - uba) from the rows' flat A and bounds.

        The QP gets uba raised to lba where a band is empty (it stays well-posed); the gap
        reports the empty band.
        """
        with np.errstate(invalid="ignore"):  # a row at +inf on both sides: the caller's
            gap = lba - uba
        return a.reshape((self.n_rows, self.n_var), order="F"), lba, np.maximum(uba, lba), gap

    def cost(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the QP's Hessian and gradient of the last :meth:`tighten`.

        Constant without an output cost: then H and 0.
        """
        if not self.variable_cost:
            return self.H, np.zeros(self.n_var)
        h, g = (self._fn.output[sl] for sl in self._out[3:5])
        return h.reshape((self.n_var, self.n_var), order="F"), g

    def row_maps(self, args: list) -> tuple[np.ndarray, ...]:
        """(Z_c, z_0, Z_w, Z_e, Z_u) as numpy (matrices 2-D, z_0 1-D); for checks and tests."""
        Zc, z0, Zw, Ze, Zu = (np.array(v) for v in self.maps_fn(*args))
        return Zc, z0.ravel(), Zw, Ze, Zu

    def tightened_bounds(self, z0, Zw, n_active, row_lb, row_ub, t_margin=0.0, t_shift=0.0,
                         terminal_step: int = -1):
        """Scaled tightened bounds (numpy) from the row maps; for checks and tests."""
        rows = self.rows
        margin = np.abs(Zw) @ np.tile(self.w_r, self.N) + t_margin
        shift = z0 + Zw @ np.tile(self.w_c, self.N) + t_shift
        lo = (row_lb - shift + margin) / rows.scale
        hi = (row_ub - shift - margin) / rows.scale
        inactive = rows.inactive(n_active, terminal_step)
        lo[inactive] = -np.inf
        hi[inactive] = np.inf
        return lo, hi

    def conflict(self, A, lo, hi, tol: float) -> str:
        """Rows that must give way, from the scaled rows lo <= A C <= hi of an infeasible QP.

        The elastic LP min sum(s) s.t. lo - s <= A C <= hi + s, s >= 0 (HiGHS, through scipy;
        through CasADi's HiGHS interface it took as long: 3.1 against 2.7-2.9 ms).
        """
        import scipy.optimize
        n_rows, n_c = A.shape
        fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
        # variables [C, s]; rows: -A C - s <= -lo (finite lo), A C - s <= hi (finite hi)
        blocks = [np.hstack([-A[fin_lo], -np.eye(n_rows)[fin_lo]]),
                  np.hstack([A[fin_hi], -np.eye(n_rows)[fin_hi]])]
        rhs = np.concatenate([-lo[fin_lo], hi[fin_hi]])
        cost = np.concatenate([np.zeros(n_c), np.ones(n_rows)])
        res = scipy.optimize.linprog(cost, A_ub=np.vstack(blocks), b_ub=rhs,
                                     bounds=[(None, None)] * n_c + [(0, None)] * n_rows,
                                     method="highs")
        if not res.success:
            return "conflicting rows not identified"
        slack = res.x[n_c:]
        worst = np.argsort(slack)[::-1][:3]
        parts = [f"{self.rows.labels[i]} short by {slack[i]:.3g}" for i in worst
                 if slack[i] > tol]
        return "rows in conflict (range units): " + ", ".join(parts)


# DAQP's primal feasibility tolerance, as a share of the controller's solution check
# (RMPCOptions.check_tol, range units, as the scaled rows): DAQP's default (1e-6) is above the
# check's default (1e-8), so its solutions would be refused; two orders below the check leave
# a margin (1e-10 by default).
DAQP_TOL_SHARE = 1e-2

# solvers whose CasADi interface keeps nothing from one solve to the next (checked bitwise)
STATELESS = frozenset({"daqp"})
# dual active-set solvers: every iterate is dual feasible, so a returned x that satisfies the
# rows (the controller's check) is optimal, and the solver's statistics are read only when it
# does not (to report why)
DUAL_ACTIVE_SET = frozenset({"daqp"})

# CasADi conic options of each QP solver: quiet, dense, failures reported (not raised).
# qpOASES's working-set budget: 20 recalculations per variable and row (a reasoned bound,
# far above the tens it uses on the dual tank's 20 x 100 QPs).
QP_PLUGINS = {
    "daqp": lambda n_var, n_rows, tol: {"daqp": {"primal_tol": DAQP_TOL_SHARE * tol}},
    "qpoases": lambda n_var, n_rows, tol: {"printLevel": "none", "hessian_type": "posdef",
                                      "sparse": False, "nWSR": 20 * (n_var + n_rows)},
}


def conic_function(n_var: int, n_rows: int, plugin: str, check_tol: float) -> ca.Function:
    """CasADi's dense conic solver of the robust QP (quiet, failures reported, not raised)."""
    with quiet_stdout():  # qpOASES prints its licence banner when an instance is made
        return ca.conic("rmpc", plugin, {
            "h": ca.Sparsity.dense(n_var, n_var), "a": ca.Sparsity.dense(n_rows, n_var)},
            {**QP_PLUGINS[plugin](n_var, n_rows, check_tol), "error_on_fail": False})


class QPSolver:
    """One dense QP solver instance (DAQP or qpOASES, positive definite Hessian) on buffers.

    It carries the solver's hot start (qpOASES's) from one solve to the next: controller
    state, created per mission by :meth:`RobustQP.new_solver`.
    """

    def __init__(self, H: np.ndarray, n_rows: int, plugin: str = "daqp",
                 check_tol: float = 1e-8) -> None:
        n_var = H.shape[0]
        self.fn = conic_function(n_var, n_rows, plugin, check_tol)
        with quiet_stdout():  # and qpOASES's memory, made here
            self._buf, self._trigger = self.fn.buffer()
        self.arrays = {
            "h": np.asarray(H, float).ravel(order="F").copy(), "g": np.zeros(n_var),
            "a": np.zeros(n_rows * n_var),
            "lba": np.zeros(n_rows), "uba": np.zeros(n_rows),
            "lbx": np.full(n_var, -np.inf), "ubx": np.full(n_var, np.inf),
            "x0": np.zeros(n_var), "lam_x0": np.zeros(n_var), "lam_a0": np.zeros(n_rows)}
        for name, arr in self.arrays.items():
            self._buf.set_arg(self.fn.index_in(name), memoryview(arr))
        self.x = np.zeros(n_var)
        self._buf.set_res(self.fn.index_out("x"), memoryview(self.x))

    def solve(self, A: np.ndarray, lba: np.ndarray, uba: np.ndarray,
              H: np.ndarray | None = None, g: np.ndarray | None = None) -> np.ndarray:
        """Solve min C'HC/2 + g'C s.t. lba <= A C <= uba (H, g: the constant ones if None).

        Returns the solver's x (a copy); :meth:`stats` tells whether it succeeded.
        """
        arrays = self.arrays
        arrays["a"][:] = A.ravel(order="F")
        arrays["lba"][:] = lba
        arrays["uba"][:] = uba
        if H is not None:
            arrays["h"][:] = H.ravel(order="F")
            arrays["g"][:] = g
        self._trigger()
        return self.x.copy()

    def stats(self) -> dict:
        """Return the last solve's statistics (``success``, ``return_status``; about 5 us)."""
        return self._buf.stats()


@contextlib.contextmanager
def quiet_stdout():
    """Silence C-level stdout (qpOASES's banner): the library never prints."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # captured stdout (pytest, notebooks)
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
