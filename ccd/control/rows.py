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

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ccd.control.scaling import signal_ranges
from ccd.model.plant import path_bounds, path_labels
from ccd.model.problem import Problem

__all__ = ["RowLayout", "row_layout", "symbolic_parameters", "symbolic_rows", "step_parameters",
           "row_maps_function", "KINDS"]

KINDS = ("state", "input", "rate", "path")  # RowLayout.kind indexes this tuple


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

    def inactive(self, n_active: int) -> np.ndarray:
        """Mask of the rows past the mission's end (shrinking horizon).

        States after horizon step n_active; inputs, rates and path rows after n_active - 1.
        """
        return self.step > np.where(self.kind == 0, n_active, n_active - 1)


def row_layout(problem: Problem, horizon: int, x_range: np.ndarray, u_range: np.ndarray,
               backoff: tuple[np.ndarray, np.ndarray] | None = None) -> RowLayout:
    """Rows of a horizon: every finite bound of states, inputs, rates and path rows.

    ``backoff`` (lower, upper) per state tightens the state rows (in the states' units).
    """
    b_lo, b_hi = backoff if backoff is not None else (np.zeros(problem.n_x),) * 2
    x_lb, x_ub = problem.lb("states") + b_lo, problem.ub("states") - b_hi
    u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
    du = problem.du_max
    h_lb, h_ub = path_bounds(problem)
    # path rows scaled by the sum of the input ranges (they are mostly flows); the algebraic
    # states by their own ranges
    h_scale = np.concatenate([np.full(problem.n_path, max(float(np.sum(u_range)), 1e-12)),
                              signal_ranges(problem.lb("algebraic"), problem.ub("algebraic"))])
    h_labels = path_labels(problem)
    cols: dict[str, list] = {k: [] for k in ("kind", "signal", "step", "lb", "ub", "scale")}
    labels: list[str] = []

    def add(kind, j, i, lo, hi, s, label):
        if np.isfinite(lo) or np.isfinite(hi):
            for key, v in zip(cols, (kind, j, i, lo, hi, s), strict=True):
                cols[key].append(v)
            labels.append(label)
    for i in range(horizon):
        for j, s in enumerate(problem.states):
            add(0, j, i + 1, x_lb[j], x_ub[j], x_range[j], f"{s.name}[i={i + 1}]")
        for j, s in enumerate(problem.inputs):
            add(1, j, i, u_lb[j], u_ub[j], u_range[j], f"{s.name}[i={i}]")
        for j, s in enumerate(problem.inputs):
            add(2, j, i, -du[j], du[j], 2 * du[j] if np.isfinite(du[j]) else 1.0,
                f"rate {s.name}[i={i}]")
        for j, label in enumerate(h_labels):
            add(3, j, i, h_lb[j], h_ub[j], h_scale[j], f"{label}[i={i}]")
    return RowLayout(kind=np.array(cols["kind"], int), signal=np.array(cols["signal"], int),
                     step=np.array(cols["step"], int), lb=np.array(cols["lb"], float),
                     ub=np.array(cols["ub"], float), scale=np.array(cols["scale"], float),
                     labels=tuple(labels))


def symbolic_parameters(problem: Problem, horizon: int, make=None) -> dict[str, ca.MX]:
    """Symbols of one step's data: linear model, gain, preview, point, path model.

    ``make(name, rows, cols)`` creates each symbol (default ``ca.MX.sym``; the NLP reference
    passes Opti parameters).
    """
    n, m, nd = problem.n_x, problem.n_u, problem.n_d
    nh = max(problem.n_path + problem.n_z, 1)
    shapes = {"A": (n, n), "B": (n, m), "E": (n, nd), "g": (n, 1), "K": (m, n),
              "dd": (nd, horizon), "x_e": (n, 1), "u_e": (m, 1), "u_prev": (m, 1),
              "h": (nh, 1), "Hx": (nh, n), "Hu": (nh, m), "Hd": (nh, nd)}
    make = make or ca.MX.sym
    return {key: make(key, *shape) for key, shape in shapes.items()}


def step_parameters(problem: Problem, lin, K, preview, x_e, u_e, d_e) -> dict:
    """Numeric values of the step's parameters, keyed like :func:`symbolic_parameters`."""
    if problem.n_path + problem.n_z:
        path = {"h": lin.h, "Hx": lin.Hx, "Hu": lin.Hu, "Hd": lin.Hd}
    else:  # one unused placeholder row (symbols cannot have zero rows here)
        path = {"h": np.zeros(1), "Hx": np.zeros((1, problem.n_x)),
                "Hu": np.zeros((1, problem.n_u)), "Hd": np.zeros((1, problem.n_d))}
    return {"A": lin.A, "B": lin.B, "E": lin.E, "g": lin.g, "K": K,
            "dd": (np.asarray(preview) - d_e).T, "x_e": x_e, "u_e": u_e, "u_prev": u_e, **path}


def symbolic_rows(problem: Problem, rows: RowLayout, horizon: int, C, W, e, e_u, par):
    """Every constraint row of the horizon, by forward simulation of the linear model.

    ``dx_0 = e``; ``du_i = c_i + K dx_i``; ``dx_{i+1} = A dx_i + B du_i + E (dd_i + w_i) + g``;
    the previously applied input is ``u_prev + e_u``. Rows follow ``rows``.
    """
    dx = e
    xs, us, rates, paths = [None], [], [], []
    u_last = par["u_prev"] + e_u
    for i in range(horizon):
        du = C[:, i] + ca.mtimes(par["K"], dx)
        u = par["u_e"] + du
        us.append(u)
        rates.append(u - u_last)
        u_last = u
        dist = par["dd"][:, i] + W[:, i]
        if problem.n_path + problem.n_z:
            paths.append(par["h"] + ca.mtimes(par["Hx"], dx) + ca.mtimes(par["Hu"], du)
                         + ca.mtimes(par["Hd"], dist))
        dx = (ca.mtimes(par["A"], dx) + ca.mtimes(par["B"], du) + ca.mtimes(par["E"], dist)
              + par["g"])
        xs.append(par["x_e"] + dx)
    groups = (xs, us, rates, paths)
    return ca.vertcat(*(groups[kd][i][j] for kd, j, i in
                        zip(rows.kind, rows.signal, rows.step, strict=True)))


def row_maps_function(problem: Problem, rows: RowLayout, horizon: int):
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
    sym = symbolic_parameters(problem, horizon)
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
