"""Constraint rows and objective of runs, for the robustness certificate.

:class:`ConstraintRows` evaluates every bounded constraint row of a problem along batches of
runs (states, inputs before their clip, rates, path rows, algebraic states, terminal rows;
named and scaled as the ``ccd.analysis.robustness`` module docstring says), and
:func:`run_objectives` the objective J of each run.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ccd.analysis.rollouts import batch_map
from ccd.control.scaling import signal_ranges
from ccd.model.calls import MappedCall
from ccd.model.cost import Costs
from ccd.model.plant import (
    algebraic_function,
    path_bounds,
    path_function,
    path_labels,
    terminal_function,
)
from ccd.model.problem import Problem

__all__ = ["ROW_KINDS", "RowBlock", "ConstraintRows", "state_excess", "state_ranges",
           "run_objectives"]

ROW_KINDS = ("state", "input", "rate", "path", "algebraic", "terminal")
SIDES = ("lower", "upper")


def state_ranges(problem: Problem) -> np.ndarray:
    """Each state's range as the reports scale it (``ccd.control.scaling.signal_ranges``)."""
    return signal_ranges(problem.lb("states"), problem.ub("states"))


def state_excess(problem: Problem, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far rollouts x (n, n_steps + 1, n_x) go below / above the state bounds after x_0.

    In the states' units; -inf where a side is unbounded, +inf where the plant blew up.
    """
    return _excess(x[:, 1:], problem.lb("states"), problem.ub("states"))


def _excess(v: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lb - v, v - ub) in v's units; -inf on an unbounded side, +inf where v is not finite."""
    bad = ~np.isfinite(v)
    with np.errstate(invalid="ignore"):
        below = np.where(bad, np.inf, lb - v)
        above = np.where(bad, np.inf, v - ub)
    return (np.where(np.isfinite(lb), below, -np.inf),
            np.where(np.isfinite(ub), above, -np.inf))


# ---------------------------------------------------------------------- constraint rows
@dataclass(frozen=True)
class RowBlock:
    """The rows of one kind along a run.

    Attributes
    ----------
    kind : str
        One of :data:`ROW_KINDS`.
    names : tuple of str
        Each row's group (``ccd.control.rows.row_groups``: ``"T_h"``, ``"rate m_r"``,
        ``"path loop_flow"``, ``"terminal e"``).
    index : ndarray of int
        Each row's index in its source (a state, an input, a row of the path function, a
        terminal row).
    lb, ub, scale : ndarray
        Bounds (row units) and the scale reports divide by.
    steps : ndarray of int
        The mission step of each sample: states 1..n, inputs, rates, path rows 0..n-1,
        terminal rows n.
    """

    kind: str
    names: tuple[str, ...]
    index: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    scale: np.ndarray
    steps: np.ndarray

    def keys(self) -> list[tuple[int, int, str]]:
        """(row, side 0 lower / 1 upper, "GROUP side") of every bounded side."""
        return [(j, s, f"{name} {SIDES[s]}") for j, name in enumerate(self.names)
                for s, bound in enumerate((self.lb[j], self.ub[j])) if np.isfinite(bound)]


class ConstraintRows:
    """Every bounded constraint row of a problem, evaluated along batches of runs.

    Built once per problem (CasADi functions for the path and terminal rows).
    """

    def __init__(self, problem: Problem) -> None:
        self.problem = pr = problem
        n = pr.n_steps
        u_range = signal_ranges(pr.lb("inputs"), pr.ub("inputs"))
        du = pr.du_max
        h_lb, h_ub = path_bounds(pr)
        h_scale = np.concatenate([np.full(pr.n_path, max(float(np.sum(u_range)), 1e-12)),
                                  signal_ranges(pr.lb("algebraic"), pr.ub("algebraic"))])
        labels = path_labels(pr)
        t_lb, t_ub = pr.lb("terminal_rows"), pr.ub("terminal_rows")
        before, after = np.arange(n), np.arange(1, n + 1)
        specs = [
            ("state", pr.names("states"), pr.lb("states"), pr.ub("states"),
             signal_ranges(pr.lb("states"), pr.ub("states")), after),
            ("input", pr.names("inputs"), pr.lb("inputs"), pr.ub("inputs"), u_range, before),
            ("rate", tuple(f"rate {s}" for s in pr.names("inputs")), -du, du,
             np.where(np.isfinite(du), 2 * du, 1.0), before),
            ("path", labels[:pr.n_path], h_lb[:pr.n_path], h_ub[:pr.n_path],
             h_scale[:pr.n_path], before),
            ("algebraic", labels[pr.n_path:], h_lb[pr.n_path:], h_ub[pr.n_path:],
             h_scale[pr.n_path:], before),
            ("terminal", tuple(f"terminal {s}" for s in pr.names("terminal_rows")), t_lb,
             t_ub, signal_ranges(t_lb, t_ub), np.array([n])),
        ]
        blocks = []
        for kind, names, lo, hi, scale, steps in specs:
            keep = np.flatnonzero(np.isfinite(lo) | np.isfinite(hi))
            if kind == "algebraic":
                index = pr.n_path + keep  # rows of the path function
            else:
                index = keep
            if keep.size:
                blocks.append(RowBlock(kind, tuple(names[j] for j in keep), index,
                                       np.asarray(lo, float)[keep], np.asarray(hi, float)[keep],
                                       np.asarray(scale, float)[keep], steps))
        self.blocks: tuple[RowBlock, ...] = tuple(blocks)
        kinds = {b.kind for b in blocks}
        self._h = path_function(pr) if kinds & {"path", "algebraic"} else None
        self._psi = terminal_function(pr) if "terminal" in kinds else None

    def keys(self) -> list[tuple[str, str, float]]:
        """(``"GROUP side"``, kind, scale) of every bounded row side, in block order."""
        return [(key, b.kind, float(b.scale[j])) for b in self.blocks for j, _, key in b.keys()]

    def values(self, x: np.ndarray, u: np.ndarray, u_raw: np.ndarray, D: np.ndarray, p,
               u0) -> list[np.ndarray]:
        """Every block's rows along runs: one array (n_runs, n_samples, n_rows) per block.

        Parameters
        ----------
        x : ndarray (n_runs, n_steps + 1, n_x)
        u, u_raw : ndarray (n_runs, n_steps, n_u)
            The inputs applied and the law before its clip (the input rows read u_raw).
        D : ndarray (n_runs, n_steps, n_d)
            The disturbances the runs saw.
        p, u0 : ndarray
            The design and the input before the first step (the first rate).
        """
        pr = self.problem
        n_runs, n = x.shape[0], pr.n_steps
        p = np.asarray(p, float).reshape(-1)
        path = terminal = None
        if self._h is not None:  # step by step, all runs at once (one mapped function)
            call = MappedCall(batch_map(self._h, n_runs))
            P = np.broadcast_to(p.reshape(1, -1), (n_runs, pr.n_p))
            path = np.empty((n_runs, n, self._h.numel_out(0)))
            for k in range(n):
                path[:, k] = call(x[:, k], u[:, k], D[:, k], P if k == 0 else None)[0]
        if self._psi is not None:
            out = self._psi.map(n_runs)(x[:, -1].T, u[:, -1].T, D[:, -1].T,
                                        np.repeat(p.reshape(-1, 1), n_runs, axis=1))
            terminal = np.array(out).T.reshape(n_runs, 1, -1)
        prev = np.concatenate([np.broadcast_to(np.asarray(u0, float), (n_runs, 1, pr.n_u)),
                               u[:, :-1]], axis=1)
        source = {"state": x[:, 1:], "input": u_raw, "rate": u - prev, "path": path,
                  "algebraic": path, "terminal": terminal}
        return [source[b.kind][:, :, b.index] for b in self.blocks]

    def excess(self, values: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """(below, above) per block, in the rows' units (:func:`state_excess`'s conventions)."""
        return [_excess(v, b.lb, b.ub) for v, b in zip(values, self.blocks, strict=True)]

    def per_key(self, values: list[np.ndarray]) -> dict[str, np.ndarray]:
        """``"GROUP side"`` -> the excess (n_runs, n_samples) in the row's units."""
        out = {}
        for b, pair in zip(self.blocks, self.excess(values), strict=True):
            for j, s, key in b.keys():
                out[key] = pair[s][:, :, j]
        return out


# ---------------------------------------------------------------------- objective
def run_objectives(problem: Problem, x: np.ndarray, u: np.ndarray, D: np.ndarray, p,
                   x0) -> np.ndarray:
    """J = J_design(p, x0) + sum_k L(x_k, z_k, u_k, d_k, p) tau + Phi(x_N, z_N, p) per run.

    Runs x (n_runs, n_steps + 1, n_x), u (n_runs, n_steps, n_u), D (n_runs, n_steps, n_d);
    z_k solved from (x_k, u_k, d_k), z_N from (x_N, u_{N-1}, d_{N-1}) (``ccd.model.cost``).
    """
    pr = problem
    n_runs, n = x.shape[0], pr.n_steps
    p = np.asarray(p, float).reshape(-1)
    design = float(pr.objective(ca.DM(p), ca.DM(np.asarray(x0, float))))
    if not pr.has_trajectory_cost:
        return np.full(n_runs, design)
    costs = Costs(pr)
    cols = n_runs * (n + 1)
    U1 = np.concatenate([u, u[:, -1:]], axis=1).reshape(cols, pr.n_u).T
    D1 = np.concatenate([D, D[:, -1:]], axis=1).reshape(cols, pr.n_d).T
    X1 = x.reshape(cols, pr.n_x).T
    P1 = np.repeat(p.reshape(-1, 1), cols, axis=1)
    if pr.n_z:
        Z1 = np.array(batch_map(algebraic_function(pr), cols)(X1, U1, D1, P1)[0])
    else:
        Z1 = np.zeros((0, cols))
    stage = np.array(batch_map(costs.L, cols)(X1, Z1, U1, D1, P1)).reshape(n_runs, n + 1)
    ends = np.arange(n_runs) * (n + 1) + n
    end = np.array(costs.Phi.map(n_runs)(X1[:, ends], Z1[:, ends], P1[:, ends])).ravel()
    return design + stage[:, :n].sum(axis=1) * pr.dt + end

