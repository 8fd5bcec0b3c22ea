"""The robust rows: every constraint of a horizon as an affine function of (C, W, e, e_u).

Symbols (math code only): at mission step k the one-step map is linearised at
(x_e, u_e, d_e), keeping the affine term g = F(x_e, u_e, d_e) - x_e::

    dx_{i+1} = A dx_i + B du_i + E (dd_i + w_i) + g,      dx_0 = e

with dd_i = d_{k+i} - d_k the previewed disturbance change, w_i in the box W and e a deviation
of the step's start (0 on the design run). The policy is du_i = c_i + K dx_i. Every predicted
state (i = 1..N), input, input rate (the first against the previously applied input
u_prev + e_u) and path row (i = 0..N-1) is affine in the stacked feedforward C, the stacked
uncertainty W and (e, e_u)::

    z = Z_c C + z_0 + Z_w W + Z_e e + Z_u e_u

This module is the one row model; the QP path (``ccd.control.qp``), the mission tube and the
NLP reference (``ccd.control.rmpc_nlp``) all build on it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ccd.control.scaling import signal_ranges
from ccd.model.plant import linearize, path_bounds, path_labels
from ccd.model.problem import Problem

__all__ = ["RowLayout", "row_layout", "row_groups", "symbolic_parameters", "symbolic_rows",
           "step_parameters", "step_parameters_tv", "model_parameters",
           "row_maps_function", "KINDS", "plan_linearizations"]

KINDS = ("state", "input", "rate", "path", "terminal")  # RowLayout.kind indexes this tuple


@dataclass(frozen=True)
class RowLayout:
    """Static layout of the constraint rows (kind, signal, horizon index, bounds, scale)."""

    kind: np.ndarray      # index into KINDS
    signal: np.ndarray    # index within its group
    step: np.ndarray      # horizon index i (states: i = 1..N, others 0..N-1)
    lb: np.ndarray
    ub: np.ndarray
    scale: np.ndarray
    labels: tuple[str, ...] = field(repr=False, default=())

    @property
    def size(self) -> int:
        """Number of rows."""
        return int(self.lb.size)

    @property
    def groups(self) -> tuple[str, ...]:
        """Each row's group (:func:`row_groups`): its label without the horizon index."""
        return tuple(label.rsplit("[", 1)[0] for label in self.labels)

    def inactive(self, n_active: int, terminal_step: int = -1) -> np.ndarray:
        """Mask of the rows not imposed at this step.

        States after horizon step n_active (the shrinking horizon at the mission's end);
        inputs, rates and path rows after n_active - 1; terminal rows everywhere but at
        ``terminal_step``, the horizon step of the mission's end (-1: beyond the horizon).
        """
        past = self.step > np.where(self.kind == 0, n_active, n_active - 1)
        return np.where(self.kind == 4, self.step != terminal_step, past)


def row_groups(problem: Problem) -> tuple[str, ...]:
    """Names of the constraint-row groups, as reports and back-offs name them.

    States and inputs by their names, ``"rate NAME"`` per rate-limited input, ``"path NAME"``
    per path row, algebraic states by their names, ``"terminal NAME"`` per terminal row.
    """
    return (problem.names("states") + problem.names("inputs")
            + tuple(f"rate {n}" for n, r in zip(problem.names("inputs"), problem.du_max,
                                                 strict=True) if np.isfinite(r))
            + path_labels(problem) + tuple(f"terminal {n}" for n in problem.names("terminal_rows")))


def _reads_no_input(problem: Problem) -> np.ndarray:
    """Which path rows (and algebraic states) do not depend on the inputs, structurally."""
    from ccd.model.plant import path_function
    fn = path_function(problem)
    n_h = fn.size1_out(0)
    if not n_h:
        return np.zeros(0, bool)
    x, u = ca.SX.sym("x", problem.n_x), ca.SX.sym("u", problem.n_u)
    d, p = ca.SX.sym("d", problem.n_d), ca.SX.sym("p", problem.n_p)
    jac = ca.jacobian(fn(x, u, d, p), u).sparsity()
    counts = np.zeros(n_h, int)
    for r in jac.row():
        counts[r] += 1
    return counts == 0


def row_layout(problem: Problem, horizon: int, x_range: np.ndarray, u_range: np.ndarray,
               backoff: dict[str, tuple[float, float]] | None = None,
               keep: frozenset[str] = frozenset()) -> RowLayout:
    """Rows of a horizon: every finite bound of states, inputs, rates, path and terminal rows.

    ``backoff`` maps a row group (:func:`row_groups`) to (lower, upper) tightenings in the
    row's units. Groups in ``keep`` get rows even without a finite bound (for a cost on them).
    """
    backoff = backoff or {}
    du = problem.du_max
    h_lb, h_ub = path_bounds(problem)
    # path rows scaled by the sum of the input ranges (they are mostly flows); the algebraic
    # states and terminal rows by their own ranges
    h_scale = np.concatenate([np.full(problem.n_path, max(float(np.sum(u_range)), 1e-12)),
                              signal_ranges(problem.lb("algebraic"), problem.ub("algebraic"))])
    t_lb, t_ub = problem.lb("terminal_rows"), problem.ub("terminal_rows")
    t_scale = signal_ranges(t_lb, t_ub)
    groups = [  # (kind, group names, lower bounds, upper bounds, scales)
        (0, problem.names("states"), problem.lb("states"), problem.ub("states"), x_range),
        (1, problem.names("inputs"), problem.lb("inputs"), problem.ub("inputs"), u_range),
        (2, tuple(f"rate {n}" for n in problem.names("inputs")), -du, du,
         np.where(np.isfinite(du), 2 * du, 1.0)),
        (3, path_labels(problem), h_lb, h_ub, h_scale),
        (4, tuple(f"terminal {n}" for n in problem.names("terminal_rows")), t_lb, t_ub,
         t_scale),
    ]
    cols: dict[str, list] = {k: [] for k in ("kind", "signal", "step", "lb", "ub", "scale")}
    labels: list[str] = []
    fixed_now = _reads_no_input(problem)
    for i in range(horizon):
        for kind, names, lo, hi, scale in groups:
            step = i + 1 if kind in (0, 4) else i
            for j, name in enumerate(names):
                if not (np.isfinite(lo[j]) or np.isfinite(hi[j]) or name in keep):
                    continue
                if kind == 3 and i == 0 and fixed_now[j]:
                    # a path row that reads no input is fixed at the step's start: no
                    # feedforward moves it (like a state, it is a row from step 1 on)
                    continue
                b_lo, b_hi = backoff.get(name, (0.0, 0.0))
                for key, v in zip(cols, (kind, j, step, lo[j] + b_lo, hi[j] - b_hi, scale[j]),
                                  strict=True):
                    cols[key].append(v)
                labels.append(f"{name}[i={step}]")
    return RowLayout(kind=np.array(cols["kind"], int), signal=np.array(cols["signal"], int),
                     step=np.array(cols["step"], int), lb=np.array(cols["lb"], float),
                     ub=np.array(cols["ub"], float), scale=np.array(cols["scale"], float),
                     labels=tuple(labels))


def symbolic_parameters(problem: Problem, horizon: int, make=None,
                        time_varying: bool = False) -> dict[str, ca.MX]:
    """Symbols of one step's data: linear model, gain, preview, point, path model.

    ``make(name, rows, cols)`` creates each symbol (default ``ca.MX.sym``; the NLP reference
    passes Opti parameters). With ``time_varying`` the model is one per horizon step, stacked
    side by side (A (n, n N), ...), around a plan x_bar (n, N + 1), u_bar (m, N).
    """
    n, m, nd = problem.n_x, problem.n_u, problem.n_d
    nh = max(problem.n_path + problem.n_z, 1)
    nt = max(problem.n_terminal, 1)
    N = horizon if time_varying else 1
    shapes = {"A": (n, n * N), "B": (n, m * N), "E": (n, nd * N), "g": (n, N), "K": (m, n),
              "dd": (nd, horizon), "x_e": (n, 1), "u_e": (m, 1), "u_prev": (m, 1),
              "h": (nh, N), "Hx": (nh, n * N), "Hu": (nh, m * N), "Hd": (nh, nd * N),
              "t": (nt, 1), "Tx": (nt, n), "Tu": (nt, m), "Td": (nt, nd)}
    if time_varying:
        shapes.update(x_e=(n, horizon + 1), u_e=(m, horizon))
        del shapes["dd"]
    make = make or ca.MX.sym
    return {key: make(key, *shape) for key, shape in shapes.items()}


@functools.lru_cache(maxsize=64)
def _placeholders(n_x: int, n_u: int, n_d: int) -> tuple[np.ndarray, ...]:
    """One unused zero row for an absent group (symbols cannot have zero rows here)."""
    out = (np.zeros(1), np.zeros((1, n_x)), np.zeros((1, n_u)), np.zeros((1, n_d)))
    for a in out:
        a.setflags(write=False)
    return out


def step_parameters(problem: Problem, lin, K, preview, x_e, u_e, d_e) -> dict:
    """Numeric values of the step's parameters, keyed like :func:`symbolic_parameters`."""
    return model_parameters(problem, lin, K, (np.asarray(preview) - d_e).T, x_e, u_e)


def model_parameters(problem: Problem, lin, K, dd, x_e, u_e) -> dict:
    """Return the step's parameters from a linearisation, a gain and the preview's dd.

    The values may be numpy arrays or CasADi symbols (the fused step builds them
    symbolically); an absent group (no path rows, no terminal rows) gets a zero row.
    """
    if problem.n_path + problem.n_z:
        h = (lin.h, lin.Hx, lin.Hu, lin.Hd)
    else:
        h = _placeholders(problem.n_x, problem.n_u, problem.n_d)
    t = ((lin.t, lin.Tx, lin.Tu, lin.Td) if problem.n_terminal
         else _placeholders(problem.n_x, problem.n_u, problem.n_d))
    return {"A": lin.A, "B": lin.B, "E": lin.E, "g": lin.g, "K": K,
            "dd": dd, "x_e": x_e, "u_e": u_e, "u_prev": u_e,
            "h": h[0], "Hx": h[1], "Hu": h[2], "Hd": h[3],
            "t": t[0], "Tx": t[1], "Tu": t[2], "Td": t[3]}


def step_parameters_tv(problem: Problem, lins: list, K, x_bar, u_bar, u_prev, end) -> dict:
    """Numeric values of a time-varying step (``symbolic_parameters(time_varying=True)``).

    ``lins[i]`` is the linearisation at (x_bar[i], u_bar[i], d_{k+i}); ``end`` the one whose
    terminal model is used (at the mission's end inside the horizon, else any).
    """
    n_h = problem.n_path + problem.n_z

    def stack(key, rows, cols):
        return np.hstack([getattr(lin, key).reshape(rows, cols) for lin in lins])
    out = {"A": stack("A", problem.n_x, problem.n_x), "B": stack("B", problem.n_x, problem.n_u),
           "E": stack("E", problem.n_x, problem.n_d),
           "g": np.column_stack([lin.g + x_bar[i] - x_bar[i + 1] for i, lin in enumerate(lins)]),
           "K": K, "x_e": np.asarray(x_bar).T, "u_e": np.asarray(u_bar).T, "u_prev": u_prev}
    if n_h:
        out.update(h=np.column_stack([lin.h for lin in lins]), Hx=stack("Hx", n_h, problem.n_x),
                   Hu=stack("Hu", n_h, problem.n_u), Hd=stack("Hd", n_h, problem.n_d))
    else:
        N = len(lins)
        out.update(h=np.zeros((1, N)), Hx=np.zeros((1, problem.n_x * N)),
                   Hu=np.zeros((1, problem.n_u * N)), Hd=np.zeros((1, problem.n_d * N)))
    if problem.n_terminal:  # the rows are inactive while the end is past the horizon
        end = lins[-1] if end is None else end
        out.update(t=end.t, Tx=end.Tx, Tu=end.Tu, Td=end.Td)
    else:
        out.update(t=np.zeros(1), Tx=np.zeros((1, problem.n_x)),
                   Tu=np.zeros((1, problem.n_u)), Td=np.zeros((1, problem.n_d)))
    return out


def symbolic_rows(problem: Problem, rows: RowLayout, horizon: int, C, W, e, e_u, par):
    """Every constraint row of the horizon, by forward simulation of the linear model.

    ``dx_0 = e``; ``du_i = c_i + K dx_i``; ``dx_{i+1} = A dx_i + B du_i + E (dd_i + w_i) + g``;
    the previously applied input is ``u_prev + e_u``. Rows follow ``rows``. Time-varying: the
    model of step i around the plan point (x_bar_i, u_bar_i), u_i = u_prev + c_i + K dx_i with
    dx_i the deviation from x_bar_i (the same cost as the step model's).
    """
    tv = "dd" not in par  # time-varying: one model per step around a plan (x_e, u_e columns)
    n, m, nd = problem.n_x, problem.n_u, problem.n_d

    def model(key, i, cols):
        return par[key][:, i * cols:(i + 1) * cols] if tv else par[key]
    dx = e
    xs, us, rates, paths, ends = [None], [], [], [], [None]
    u_last = par["u_prev"] + e_u
    for i in range(horizon):
        # du: the input's deviation from the linearisation point; C stays the change from
        # u_prev (step) or from the previous input (time-varying: the point is the plan's)
        du = C[:, i] + ca.mtimes(par["K"], dx)
        if tv:
            du = du + par["u_prev"] - par["u_e"][:, i]
        u = (par["u_e"][:, i] if tv else par["u_e"]) + du
        us.append(u)
        rates.append(u - u_last)
        u_last = u
        dist = W[:, i] if tv else par["dd"][:, i] + W[:, i]
        if problem.n_path + problem.n_z:
            paths.append(model("h", i, 1) + ca.mtimes(model("Hx", i, n), dx)
                         + ca.mtimes(model("Hu", i, m), du) + ca.mtimes(model("Hd", i, nd), dist))
        dx = (ca.mtimes(model("A", i, n), dx) + ca.mtimes(model("B", i, m), du)
              + ca.mtimes(model("E", i, nd), dist) + model("g", i, 1))
        xs.append((par["x_e"][:, i + 1] if tv else par["x_e"]) + dx)
        if problem.n_terminal:  # psi at x_{i+1}, the last input and disturbance held
            ends.append(par["t"] + ca.mtimes(par["Tx"], dx) + ca.mtimes(par["Tu"], du)
                        + ca.mtimes(par["Td"], dist))
    groups = (xs, us, rates, paths, ends)
    return ca.vertcat(*(groups[kd][i][j] for kd, j, i in
                        zip(rows.kind, rows.signal, rows.step, strict=True)))


def row_maps_function(problem: Problem, rows: RowLayout, horizon: int,
                      time_varying: bool = False):
    """Build ``(params...) -> (Z_c, z_0, Z_w, Z_e, Z_u)`` and its symbolic pieces.

    Returns
    -------
    maps : casadi.Function
        Inputs: the step parameters in :func:`symbolic_parameters`'s order.
    sym : dict
        The parameter symbols.
    exprs : tuple
        (Z_c, z_0, Z_w, Z_e, Z_u) as MX expressions of the symbols (for the compiled step).
    """
    sym = symbolic_parameters(problem, horizon, time_varying=time_varying)
    C = ca.MX.sym("C", problem.n_u, horizon)
    W = ca.MX.sym("W", problem.n_d, horizon)
    e = ca.MX.sym("e", problem.n_x)
    e_u = ca.MX.sym("e_u", problem.n_u)
    z = symbolic_rows(problem, rows, horizon, C, W, e, e_u, sym)
    c_vec, w_vec = ca.vec(C), ca.vec(W)
    Zc = ca.jacobian(z, c_vec)
    Zw = ca.jacobian(z, w_vec)
    Ze = ca.jacobian(z, e)
    Zu = ca.jacobian(z, e_u)
    z0 = ca.substitute(z, ca.vertcat(c_vec, w_vec, e, e_u),
                       ca.DM.zeros(c_vec.numel() + w_vec.numel() + problem.n_x + problem.n_u))
    params = list(sym.values())
    maps = ca.Function("rmpc_maps", params, [Zc, z0, Zw, Ze, Zu])
    return maps, sym, (Zc, z0, Zw, Ze, Zu)


def plan_linearizations(problem: Problem, lin, F_step, horizon: int, k: int, x, u_prev,
                        preview, p, plan):
    """Linearisations along the plan (``linearization="trajectory"``).

    The plan's inputs (u_prev held at the first step) and its states re-simulated on the
    nonlinear plant from x under the previewed loads. Returns (models, x_bar, u_bar, end):
    ``end`` the terminal rows' model at the mission's end when it is inside the horizon.
    """
    pr, N = problem, horizon
    u_bar = np.tile(u_prev, (N, 1)) if plan is None else np.asarray(plan, float)
    x_bar = np.empty((N + 1, pr.n_x))
    x_bar[0] = x
    for i in range(N):
        x_bar[i + 1] = F_step(x_bar[i], u_bar[i], preview[i], p)[0].ravel()
    lins = [linearize(lin, x_bar[i], u_bar[i], preview[i], p) for i in range(N)]
    end = None
    remaining = pr.n_steps - k
    if pr.n_terminal and remaining <= N:  # the terminal rows' model at the mission's end
        i = remaining - 1
        end = linearize(lin, x_bar[i + 1], u_bar[i], preview[i], p)
    return lins, x_bar, u_bar, end
