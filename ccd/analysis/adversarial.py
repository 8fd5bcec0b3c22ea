"""The adversarial check: the linear tube's worst-case loads replayed on the nonlinear plant.

The deployed loop linearised along the design run, e_{k+1} = Phi_k e_k + E_k w_k with e_0 = 0
(``Policy.deviation_map``), makes every constraint row an affine function of the stacked loads
w = (w_0, ..., w_{n-1}) in the box W = {w_c +- r}:

- state x_k: e_k;
- input u_k (the law before its clip): K_k e_k (an affine schedule; 0 for an open loop);
- rate u_k - u_{k-1}: K_k e_k - K_{k-1} e_{k-1} (u_{-1} = u0 is fixed);
- path row and algebraic state at step k: Hx e_k + Hu K_k e_k + Hd w_k, with (Hx, Hu, Hd)
  the path rows' Jacobians at the point of the policy's linearisation of step k (the path
  rows see the current load w_k too);
- terminal row: Tx e_n + Tu K_{n-1} e_{n-1} + Td w_{n-1}, the Jacobians at the run's end.

For every row, side s (upper +1, lower -1) and step, the load sequence w_j = w_c + s r
sign(coefficient of w_j) drives that linear row to the extreme of its tube (a linear function
over a box is largest at that vertex; loads that do not reach the row stay at w_c). Deployed on
the nonlinear plant, those sequences show how much the linearisation error adds to the tube
where it matters: at its extremes. They are computed from the design alone, independently of
:func:`ccd.robustness`'s seeded draws, and replayed in one batched rollout (identical sequences
once). Rows are named and scaled as in :mod:`ccd.analysis.robustness`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ccd.analysis.robustness import (
    ROW_KINDS,
    ConstraintRows,
    deployed_policy,
    loads,
    raw_inputs,
    rollout_law,
)
from ccd.analysis.simulate import problem_of
from ccd.control.policy import AffineSchedule, OpenLoop
from ccd.model.plant import Discretisation, Packed, linearization, linearize, one_step_map
from ccd.model.problem import Problem
from ccd.result import Result

__all__ = ["adversarial", "AdversarialReport", "tube_generators", "EXCESS_TOL"]

EXCESS_TOL = 1e-9  # share of a row's scale below which an excess is rounding, not a failure


@dataclass(frozen=True)
class AdversarialReport:
    """Outcome of :func:`adversarial` for one design.

    Attributes
    ----------
    n_sequences : int
        Distinct load sequences replayed (one per row, side and step, identical ones once).
    worst : float
        Largest violation on the nonlinear plant over every row and sequence, as a share of
        the row's scale (<= 0: every sequence keeps every row inside its bounds).
    linear_worst : float
        The same for the linearised deployed loop (the tube's own extremes around the design
        run): <= 0 for a ``tube="mission"`` design, but for the robust MPC's own linearisation
        error (it linearises step k at u_{k-1}; the rows here are the nonlinear design run's).
    excess : dict
        Row ("T_h upper", "rate m_r lower", "path loop_flow lower", "terminal e upper", ...)
        -> largest violation in the row's units, for the rows that some sequence leaves on
        the nonlinear plant by more than the tolerance.
    rows : dict
        Row -> {"kind", "worst" (nonlinear, share of its scale), "linear" (the tube's
        extreme, share of its scale)}, for every bounded row side.
    kinds : dict
        Kind -> {"extremes": rows x sides x steps examined, "worst", "linear_worst"}.
    """

    n_sequences: int
    worst: float
    linear_worst: float
    excess: dict
    rows: dict = field(default_factory=dict)
    kinds: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {"n_sequences": self.n_sequences, "worst": self.worst,
                "linear_worst": self.linear_worst, "excess": dict(self.excess),
                "kinds": {k: dict(v) for k, v in self.kinds.items()}}

    def text(self) -> str:
        """Return the check in a few lines: all rows, each kind, the rows left."""
        counts = ", ".join(f"{v['extremes']} {k}" for k, v in self.kinds.items())
        lines = [f"adversarial: {self.n_sequences} worst-case load sequences of the linear "
                 f"tube" + (f" ({counts} extremes)" if counts else "") + f"; worst "
                 f"{self.worst:+.3g} of a range on the nonlinear plant, "
                 f"{self.linear_worst:+.3g} on the linearised loop"]
        for kind, v in self.kinds.items():
            lines.append(f"  {kind:9s} worst {v['worst']:+.3g} (linearised "
                         f"{v['linear_worst']:+.3g})")
        for key, value in self.excess.items():
            lines.append(f"  {key}: out by {value:.4g}")
        return "\n".join(lines)


def tube_generators(problem: Problem, result: Result, F=None) -> list[np.ndarray]:
    """Deviation generators of the deployed linearised loop along the design run.

    ``G[k]`` (n_x, k n_d): e_k = sum_j G[k][:, j n_d:(j+1) n_d] (w_j - w_c) / r + the
    response to w_c, i.e. the deviation of x_k caused by a unit-scaled load w_j (j < k)
    through the policy's deviation maps (Phi_j, E_j) (``Policy.deviation_map``: A + B K at an
    affine schedule's points, A along the design run for an open loop).
    """
    lin_fn = Packed(linearization(problem, F or one_step_map(problem)))
    policy = deployed_policy(result)
    r_w = 0.5 * (problem.w_ub - problem.w_lb)
    G = np.zeros((problem.n_x, 0))
    out = [G]
    for k in range(problem.n_steps):
        Phi, E = policy.deviation_map(k, lin_fn, result.x, result.u, result.d[k], result.p)
        G = np.hstack([Phi @ G, E * r_w[None, :]])
        out.append(G)
    return out


class _Recording:
    """A linearisation function that keeps its last evaluation (the policy's point)."""

    def __init__(self, lin: Packed) -> None:
        self.lin = lin
        self.last = None

    def __call__(self, x, u, d, p):
        out = self.lin(x, u, d, p)
        self.last = linearize(lambda *_: out, x, u, d, p)
        return out


def _input_gain(policy, k: int, x: np.ndarray, n_u: int) -> np.ndarray:
    """Return the slope d u_k / d x_k of the policy's law before its clip (n_u, n_x)."""
    if isinstance(policy, AffineSchedule):
        return np.asarray(policy.K[k], float)
    if isinstance(policy, OpenLoop):
        return np.zeros((n_u, x.size))
    X = x[None, :] + np.vstack([np.zeros(x.size), np.eye(x.size)])  # any affine law
    U = np.asarray(raw_inputs(policy, k, X), float)
    return (U[1:] - U[:1]).T


def _row_coefficients(problem: Problem, result: Result, lin_fn: Packed) -> dict[str, np.ndarray]:
    """Each row source's linear response to the stacked loads, per sample.

    Returns arrays (n_samples, n_rows_of_source, n_steps n_d) keyed like
    ``ConstraintRows.values``'s sources: "state" (x_1..x_n), "input" and "rate" (steps
    0..n-1), "path" (the path function's rows, steps 0..n-1), "terminal" (one sample).
    """
    pr = problem
    n, n_x, n_u, n_d = pr.n_steps, pr.n_x, pr.n_u, pr.n_d
    policy = deployed_policy(result)
    x_nom, u_nom = np.asarray(result.x, float), np.asarray(result.u, float)
    d, p = np.asarray(result.d, float), np.asarray(result.p, float)
    cols = n * n_d
    n_h = pr.n_path + pr.n_z
    M = np.zeros((n_x, cols))        # e_k = M w (unscaled stacked loads)
    Mu_prev = np.zeros((n_u, cols))  # K_{k-1} e_{k-1}
    state = np.empty((n, n_x, cols))
    inputs = np.empty((n, n_u, cols))
    rates = np.empty((n, n_u, cols))
    path = np.empty((n, n_h, cols))
    rec = _Recording(lin_fn)
    for k in range(n):
        rec.last = None
        Phi, E = policy.deviation_map(k, rec, x_nom, u_nom, d[k], p)
        lin = rec.last if rec.last is not None else linearize(lin_fn, x_nom[k], u_nom[k],
                                                              d[k], p)
        Mu = _input_gain(policy, k, x_nom[k], n_u) @ M
        inputs[k] = Mu
        rates[k] = Mu - Mu_prev
        block = slice(k * n_d, (k + 1) * n_d)
        if n_h:
            path[k] = lin.Hx @ M + lin.Hu @ Mu
            path[k][:, block] += lin.Hd
        M = Phi @ M
        M[:, block] += E
        state[k] = M
        Mu_prev = Mu
    out = {"state": state, "input": inputs, "rate": rates, "path": path, "algebraic": path}
    if pr.n_terminal:
        end = linearize(lin_fn, x_nom[n], u_nom[n - 1], d[n - 1], p)
        T = end.Tx @ M + end.Tu @ Mu_prev
        T[:, (n - 1) * n_d:] += end.Td
        out["terminal"] = T[None]
    return out


def adversarial(result: Result, problem: Problem | None = None,
                integrator: str | Discretisation = "rk4", tol: float = EXCESS_TOL,
                executor=None, chunk: int = 200) -> AdversarialReport:
    """Replay the linear tube's worst-case load sequences of every row on the nonlinear plant.

    See the module docstring. ``tol``: an excess below this share of the row's scale is
    rounding and not reported in ``excess`` (a back-off round is never spent on it).
    ``executor`` (``ccd.parallel``: ``"local"``, ``"dask"``, a scheduler address, an executor
    or a Dask client) replays the sequences in chunks of ``chunk`` there; the report is the
    same as in this process (each row's worst is a maximum over the sequences).
    """
    problem = pr = problem_of(result, problem)  # rebuilt and checked, or given (sizes)
    integ = Discretisation(integrator) if isinstance(integrator, str) else integrator
    F = one_step_map(problem, integ)
    lin_fn = Packed(linearization(problem, F))
    policy = deployed_policy(result)
    n, n_d = pr.n_steps, pr.n_d
    w_c = np.tile(0.5 * (pr.w_ub + pr.w_lb), n)
    r_w = np.tile(0.5 * (pr.w_ub - pr.w_lb), n)
    rows = ConstraintRows(pr)
    x_nom = np.asarray(result.x, float)[None]
    u_nom = np.asarray(result.u, float)[None]
    u_raw = np.stack([raw_inputs(policy, k, x_nom[0, k]) for k in range(n)])[None]
    nominal = rows.values(x_nom, u_nom, u_raw, np.asarray(result.d, float)[None], result.p,
                          result.u0)
    coef = _row_coefficients(pr, result, lin_fn)
    signs, linear, kinds = [], {}, {}
    for b, nom in zip(rows.blocks, nominal, strict=True):
        C = coef[b.kind][:, b.index, :]                      # (samples, rows, loads)
        centre = nom[0] + C @ w_c                            # the tube's centre
        scaled = C * r_w
        half = np.sum(np.abs(scaled), axis=2)
        kinds.setdefault(b.kind, {"extremes": 0})
        for j, s, key in b.keys():
            side = 1.0 if s else -1.0
            bound = b.ub[j] if s else b.lb[j]
            extreme = side * (centre[:, j] + side * half[:, j] - bound)  # row units
            linear[key] = float(np.max(extreme))
            signs.append((side * np.sign(scaled[:, j, :])).astype(np.int8))
            kinds[b.kind]["extremes"] += scaled.shape[0]
    if not signs:
        return AdversarialReport(0, -np.inf, -np.inf, {})
    S = np.unique(np.concatenate(signs), axis=0)
    W = (w_c + S * r_w).reshape(S.shape[0], n, n_d)
    D = loads(pr, np.asarray(result.d, float)[None] + W)
    if executor is None:
        x, u, u_law = rollout_law(pr, policy, result.p, result.x0, D, F=F)
        per_key = rows.per_key(rows.values(x, u, u_law, D, result.p, result.u0))
        worst_of = {key: float(np.max(per_key[key])) for key, _, _ in rows.keys()}
    else:
        worst_of = _replayed(pr, policy, result, integ, D, executor, chunk)
    table, excess = {}, {}
    for key, kind, scale in rows.keys():
        worst_key = worst_of[key]
        table[key] = {"kind": kind, "worst": worst_key / scale, "linear": linear[key] / scale}
        if worst_key > tol * scale:
            excess[key] = worst_key
    for kind in ROW_KINDS:
        if kind in kinds:
            mine = [v for v in table.values() if v["kind"] == kind]
            kinds[kind]["worst"] = max(v["worst"] for v in mine)
            kinds[kind]["linear_worst"] = max(v["linear"] for v in mine)
    kinds = {k: kinds[k] for k in ROW_KINDS if k in kinds}
    return AdversarialReport(
        n_sequences=int(S.shape[0]), worst=max(v["worst"] for v in table.values()),
        linear_worst=max(v["linear"] for v in table.values()), excess=excess, rows=table,
        kinds=kinds)


class _Replays:
    """What a worker keeps to replay load sequences on one design (``ccd.parallel.Context``)."""

    def __init__(self, problem: Problem, policy, p, x0, u0, integ: Discretisation) -> None:
        self.problem, self.policy, self.p, self.x0, self.u0 = problem, policy, p, x0, u0
        self.F = one_step_map(problem, integ)
        self.rows = ConstraintRows(problem)


def _replay(runner: _Replays, D: np.ndarray) -> dict:
    """Each row's worst over the sequences D, in the row's units."""
    x, u, u_law = rollout_law(runner.problem, runner.policy, runner.p, runner.x0, D,
                              F=runner.F)
    rows = runner.rows
    per_key = rows.per_key(rows.values(x, u, u_law, D, runner.p, runner.u0))
    return {key: float(np.max(per_key[key])) for key, _, _ in rows.keys()}


def _replayed(problem, policy, result, integ, D, executor, chunk: int) -> dict:
    """:func:`_replay` over chunks of D on an executor; the worst of each row over all."""
    from ccd.parallel import Context, opened
    args = (problem, policy, np.asarray(result.p, float), np.asarray(result.x0, float),
            np.asarray(result.u0, float), integ)
    parts = [D[a:a + chunk] for a in range(0, D.shape[0], max(int(chunk), 1))]
    with opened(executor) as ex:
        worsts = ex.map(_replay, parts, context=Context.of(_Replays, args))
    return {key: max(w[key] for w in worsts) for key in worsts[0]}
