"""Robustness certificate: a design deployed under many disturbance realisations inside W.

Each realisation is d_k + w_k with w_k in the box W, piecewise constant with random hold
times (1 to ``max_hold`` samples): half of the draws switch between vertices of W (each
disturbance channel independently), half hold uniform values. The same seed gives the same
draws for every design, so designs are compared on identical loads. The rollouts are batched:
one call of the mapped one-step map per mission step for all draws at once (RK4; see
``ccd.model.plant``), and the rCCD schedule's feedback is applied to all draws with numpy.

Every constraint row is checked on every draw (:class:`ConstraintRows`): the states after x_0,
the input bounds (on the law before its clip: a draw violates an input bound when the clip
engages by more than the threshold, i.e. the feedback saturates), the rate limits (on the
applied inputs, u_{-1} = u0), the path rows and the algebraic states (the sampled plant's path
function) and the terminal rows (psi at the mission's end). Each row is named as its group is
(``ccd.control.rows.row_groups``) followed by its side, e.g. ``"T_h upper"``, ``"rate m_r
lower"``, ``"path loop_flow lower"``, ``"terminal e upper"``, and scaled as the robust MPC
scales it: states, inputs, algebraic states and terminal rows by their ranges
(``ccd.control.scaling.signal_ranges``), rates by 2 du_max, path rows by the sum of the input
ranges.

Chunks (``chunk=``, ``executor=``: ``ccd.parallel``, docs/scaling.md). The draws can be split
into chunks run in parallel on local processes or Dask workers. Draw i then comes from its own
generator, ``numpy.random.SeedSequence(seed).spawn(n)[i]``, so the draws, and the report,
depend on the seed and n alone: not on the chunk size, the number of workers or which worker
ran which chunk. This is another sample of the same distribution than the single call's (one
generator for all draws, ``draw_uncertainty``), which stays the default: without ``chunk`` and
``executor`` the report is what it always was for a seed.

Beside robust feasibility the report gives robust performance: the objective
J = J_design(p, x_0) + sum_k L tau + Phi on each draw's run (``ccd.model.cost``), its mean and
worst, and the share of the draws whose J exceeds the nominal run's by more than 1 %.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ccd.analysis.simulate import problem_of
from ccd.control.scaling import signal_ranges
from ccd.errors import ProblemDefinitionError
from ccd.model.cost import Costs
from ccd.model.plant import (
    Discretisation,
    algebraic_function,
    one_step_map,
    path_bounds,
    path_function,
    path_labels,
    terminal_function,
)
from ccd.model.problem import Problem
from ccd.result import Result

__all__ = ["robustness", "RobustnessReport", "ObjectiveSpread", "ConstraintRows", "RowBlock",
           "ROW_KINDS", "draw_uncertainty", "rollout_many", "rollout_policy", "rollout_law",
           "raw_inputs", "deployed_policy", "batch_map", "state_excess", "state_ranges",
           "loads", "run_objectives", "draw_range", "default_chunk", "MAX_CHUNKED_DRAWS"]

ROW_KINDS = ("state", "input", "rate", "path", "algebraic", "terminal")
SIDES = ("lower", "upper")


MAX_DRAWS = 100_000  # draws of one call: the rollouts hold n x (n_steps + 1) x n_x floats
# (400 MB for the dual tank's 100 steps at this many); more draws are more calls
MAX_CHUNKED_DRAWS = 1_000_000  # draws in chunks: each chunk's rollouts are held, then dropped
CHUNK = 2000        # draws per chunk at most, by default
MIN_CHUNK = 100     # draws per chunk at least, by default (n / 16 in between)


def draw_uncertainty(problem: Problem, n: int, seed: int = 0, max_hold: int = 20
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Draw n uncertainty sequences w (n, n_steps, n_d) inside W, and their kinds.

    Returns
    -------
    w : ndarray (n, n_steps, n_d)
    kind : ndarray of str (n,)
        ``"vertex"`` (switching between vertices) or ``"uniform"``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ProblemDefinitionError(f"n = {n!r}; expected an int >= 1 (number of draws).")
    rng = np.random.default_rng(seed)
    kind = np.where(np.arange(n) % 2 == 0, "vertex", "uniform")
    w = np.empty((n, problem.n_steps, problem.n_d))
    for i in range(n):
        _fill(rng, kind[i] == "vertex", w[i], problem.w_lb, problem.w_ub, max_hold)
    return w, kind


def draw_range(problem: Problem, seed: int, start: int, stop: int, max_hold: int = 20
               ) -> np.ndarray:
    """Draw the chunked draws start .. stop - 1 (module docstring), w (stop - start, n, n_d).

    Draw i comes from ``SeedSequence(seed).spawn(n)[i]`` (for any n > i), of the kind
    ``"vertex"`` for an even i and ``"uniform"`` for an odd one, as :func:`draw_uncertainty`.
    """
    w = np.empty((stop - start, problem.n_steps, problem.n_d))
    for i in range(start, stop):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i,)))
        _fill(rng, i % 2 == 0, w[i - start], problem.w_lb, problem.w_ub, max_hold)
    return w


def _fill(rng, vertex: bool, w: np.ndarray, lb: np.ndarray, ub: np.ndarray,
          max_hold: int) -> None:
    """Fill one draw w (n_steps, n_d), channel by channel, with random holds."""
    n_steps, n_d = w.shape
    for j in range(n_d):
        k = 0
        while k < n_steps:
            hold = int(rng.integers(1, max_hold + 1))
            if vertex:
                value = lb[j] if rng.random() < 0.5 else ub[j]
            else:
                value = rng.uniform(lb[j], ub[j])
            w[k:k + hold, j] = value
            k += hold


def loads(problem: Problem, D: np.ndarray) -> np.ndarray:
    """Profiles clipped to the disturbances' physical ranges (e.g. Q_h >= 0), which win over W."""
    lo = np.array([s.lb for s in problem.disturbances])
    hi = np.array([s.ub for s in problem.disturbances])
    return np.clip(D, lo, hi)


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


def batch_map(F, n_draws: int):
    """Map the one-step map over n_draws columns (threads for large batches).

    Inside a task on a worker (``ccd.parallel.in_worker``) the map is serial: the workers
    are the parallelism there.
    """
    from ccd.parallel import in_worker
    threads = 1 if in_worker() else os.cpu_count() or 1
    if threads > 1 and n_draws >= 64:  # small batches: threads cost more than they save
        return F.map(n_draws, "thread", threads)
    return F.map(n_draws)


def raw_inputs(policy, k: int, x: np.ndarray) -> np.ndarray:
    """Return the policy's law at step k before the clip to the input bounds.

    ``policy.raw_inputs`` where the policy has it; else its ``inputs`` with infinite bounds
    (the clip then changes nothing).
    """
    raw = getattr(policy, "raw_inputs", None)
    if raw is not None:
        return raw(k, x)
    return policy.inputs(k, x, -np.inf, np.inf)


def rollout_law(problem: Problem, policy, p, x0, D: np.ndarray, F=None,
                integrator: str | Discretisation = "rk4", Fm=None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deploy a policy under many profiles at once; the law before its clip as well.

    Parameters are those of :func:`rollout_policy`.

    Returns
    -------
    x : ndarray (n_draws, n_steps + 1, n_x)
    u : ndarray (n_draws, n_steps, n_u)
        The inputs applied (the deployed law, clipped to the input bounds).
    u_raw : ndarray (n_draws, n_steps, n_u)
        The law before the clip (:func:`raw_inputs`).
    """
    return _rollout(problem, policy, p, x0, D, F, integrator, Fm, raw=True)


def rollout_policy(problem: Problem, policy, p, x0, D: np.ndarray, F=None,
                   integrator: str | Discretisation = "rk4", Fm=None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Deploy a policy (``ccd.control.policy``) under many profiles at once.

    Parameters
    ----------
    policy : Policy
        What the design runs online (its ``inputs`` law, applied to all draws at once).
    p, x0 : ndarray
        Design and initial state.
    D : ndarray (n_draws, n_steps, n_d)
        Disturbance profiles.
    Fm : casadi.Function, optional
        A prebuilt ``batch_map(F, n_draws)`` (callers that roll out repeatedly).

    Returns
    -------
    x : ndarray (n_draws, n_steps + 1, n_x)
    u : ndarray (n_draws, n_steps, n_u)
    """
    return _rollout(problem, policy, p, x0, D, F, integrator, Fm, raw=False)[:2]


def _rollout(problem, policy, p, x0, D, F, integrator, Fm, raw: bool):
    n_draws = D.shape[0]
    if Fm is None:
        integ = Discretisation(integrator) if isinstance(integrator, str) else integrator
        Fm = batch_map(F or one_step_map(problem, integ), n_draws)
    P = np.repeat(np.asarray(p, float).reshape(-1, 1), n_draws, axis=1)
    x = np.empty((n_draws, problem.n_steps + 1, problem.n_x))
    u = np.empty((n_draws, problem.n_steps, problem.n_u))
    u_raw = np.empty_like(u) if raw else None
    x[:, 0] = x0
    u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
    for k in range(problem.n_steps):
        u[:, k] = policy.inputs(k, x[:, k], u_lb, u_ub)
        if raw:
            u_raw[:, k] = raw_inputs(policy, k, x[:, k])
        x[:, k + 1] = np.array(Fm(x[:, k].T, u[:, k].T, D[:, k].T, P)).T
    return x, u, u_raw


def rollout_many(problem: Problem, result: Result, D: np.ndarray, F=None,
                 integrator: str | Discretisation = "rk4", Fm=None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Deploy a design's policy under many profiles at once (:func:`rollout_policy`)."""
    return rollout_policy(problem, deployed_policy(result), result.p, result.x0, D, F,
                          integrator, Fm)


def deployed_policy(result: Result):
    """Return the policy a result deploys.

    Raises
    ------
    ProblemDefinitionError
        When the result holds no deployable policy (a method that found no design).
    """
    if result.policy is None:
        raise ProblemDefinitionError(
            f"the {result.method} result ({result.status.value}: {result.message}) holds no "
            "deployable policy; expected a design with a schedule or an input sequence.")
    return result.policy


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
        if self._h is not None:
            cols = n_runs * n
            out = batch_map(self._h, cols)(
                x[:, :-1].reshape(cols, pr.n_x).T, u.reshape(cols, pr.n_u).T,
                D.reshape(cols, pr.n_d).T, np.repeat(p.reshape(-1, 1), cols, axis=1))
            path = np.array(out).T.reshape(n_runs, n, -1)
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


@dataclass(frozen=True)
class ObjectiveSpread:
    """The objective J over the draws: robust performance beside robust feasibility.

    Attributes
    ----------
    nominal : float
        J of the nominal deployed run (the design's profile, no uncertainty).
    values : ndarray (n,)
        J of each draw's run.
    varies : bool
        False when J has no trajectory terms: it is then J_design(p, x0) on every draw, and
        mean, worst and share say nothing about the draws.
    rel_tol : float
        A draw is "above the nominal" when its J exceeds the nominal's by more than this share.
    """

    nominal: float
    values: np.ndarray
    varies: bool
    rel_tol: float = 0.01

    @property
    def mean(self) -> float:
        """Mean J over the draws."""
        return float(np.mean(self.values))

    @property
    def worst(self) -> float:
        """Largest J over the draws (J is minimised)."""
        return float(np.max(self.values))

    @property
    def share_above(self) -> float:
        """Share of the draws with J > nominal + rel_tol |nominal|."""
        limit = self.nominal + self.rel_tol * abs(self.nominal)
        return float(np.mean(~(self.values <= limit)))  # a NaN J counts as above

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {"varies": self.varies, "nominal": self.nominal, "mean": self.mean,
                "worst": self.worst, "share_above_nominal": self.share_above,
                "rel_tol": self.rel_tol}

    def text(self) -> str:
        """One line."""
        if not self.varies:
            return (f"objective: J = {self.nominal:.6g} on every draw (it has no trajectory "
                    "terms: J_design(p, x0) does not depend on the run)")
        return (f"objective: nominal J {self.nominal:.6g}; over the draws mean "
                f"{self.mean:.6g}, worst {self.worst:.6g}; {100 * self.share_above:.1f} % "
                f"of the draws above the nominal by more than {100 * self.rel_tol:g} %")


@dataclass(frozen=True)
class RobustnessReport:
    """Outcome of :func:`robustness` for one design.

    Attributes
    ----------
    n, seed : int
    threshold : float
        A draw "violates" when some constraint row leaves its bounds by more than this share
        of the row's scale (the module docstring lists the rows and their scales).
    share_violating : float
        Share of draws with a violation above the threshold, over every row.
    worst : float
        Largest scaled violation over all draws and rows.
    worst_per_draw : ndarray (n,)
        Largest scaled violation of each draw over every row (<= 0: inside the bounds).
    failures : dict
        Row ("T_h lower", "rate m_r upper", "path loop_flow lower", ...) -> number of draws in
        which it is violated (above the threshold).
    most_failing : str
        The row violated in the most draws ("" when none).
    kinds : dict
        Row kind ("state", "input", "rate", "path", "algebraic", "terminal"; the kinds the
        problem has) -> {"violating": draws, "worst": largest scaled violation,
        "most_failing": its row violated in the most draws, "" when none}.
    worst_per_row : dict
        Row -> largest scaled violation over the draws.
    objective : ObjectiveSpread or None
        J over the draws.
    """

    n: int
    seed: int
    threshold: float
    share_violating: float
    worst: float
    worst_per_draw: np.ndarray
    failures: dict
    most_failing: str
    kinds: dict = field(default_factory=dict)
    worst_per_row: dict = field(default_factory=dict)
    objective: ObjectiveSpread | None = None

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {"n": self.n, "seed": self.seed, "threshold": self.threshold,
                "share_violating": self.share_violating, "violating": int(
                    np.sum(self.worst_per_draw > self.threshold)),
                "worst": self.worst, "failures": self.failures,
                "most_failing": self.most_failing,
                "kinds": {k: dict(v) for k, v in self.kinds.items()},
                "objective": None if self.objective is None else self.objective.summary()}

    def text(self) -> str:
        """Return the certificate in a few lines: all rows, each kind, the objective."""
        violating = int(np.sum(self.worst_per_draw > self.threshold))
        lines = [f"robustness: {violating}/{self.n} draws (seed {self.seed}) leave a "
                 f"constraint row by more than {self.threshold:g} of its scale; worst "
                 f"{self.worst:+.3g}"
                 + (f", most often {self.most_failing}" if self.most_failing else "")]
        for kind, v in self.kinds.items():
            lines.append(f"  {kind:9s} {v['violating']:>{len(str(self.n))}d}/{self.n} draws, "
                         f"worst {v['worst']:+.3g}"
                         + (f", most often {v['most_failing']}" if v["most_failing"] else ""))
        if self.objective is not None:
            lines.append(self.objective.text())
        return "\n".join(lines)


def robustness(result: Result, n: int = 1000, seed: int = 0, threshold: float = 1e-3,
               problem: Problem | None = None, profile: np.ndarray | None = None,
               executor=None, chunk: int | None = None) -> RobustnessReport:
    """Certify a design over n seeded disturbance realisations inside W.

    Every constraint row is checked on every draw and the objective's distribution over the
    draws is reported (see the module docstring).

    Parameters
    ----------
    result : Result
        OL CCD or rCCD design.
    n : int
        Number of draws (default 1000).
    seed : int
        Seed of the draws (the same seed gives the same draws for every design).
    threshold : float
        Violation (share of a row's scale) above which a draw counts as violating.
    problem : Problem, optional
        Default: rebuilt from the result's registry name and overrides.
    profile : ndarray (n_steps, n_d), optional
        The planned profile the uncertainty is added to (default: the design's own).
    executor : None, str, Executor, concurrent.futures.Executor or distributed.Client
        Run the draws in chunks there (``ccd.parallel``): ``"local"`` (local processes),
        ``"dask"`` (a LocalCluster), ``"tcp://HOST:PORT"`` (a running scheduler), or an
        executor (left open). The chunked draws are seeded per draw (module docstring).
    chunk : int, optional
        Draws per chunk (default: n / 16, between 100 and 2000). Given without an
        executor, the chunks run one after the other in this process (the same report as
        on any executor).

    Returns
    -------
    RobustnessReport
    """
    from ccd.options import check_number
    from ccd.rebuild import check_disturbance
    chunked = executor is not None or chunk is not None
    n = check_number("n", n, int, lo=1, hi=MAX_CHUNKED_DRAWS if chunked else MAX_DRAWS)
    seed = check_number("seed", seed, int, lo=0, hi=2**63 - 1)
    threshold = check_number("threshold", threshold, float, lo=0.0, hi=1.0)
    if chunk is not None:
        chunk = check_number("chunk", chunk, int, lo=1, hi=MAX_DRAWS)
    if executor is not None:
        from ccd.parallel import check_executor
        check_executor(executor, "executor")
    problem = problem_of(result, problem)
    base = np.asarray(result.d, float) if profile is None else check_disturbance(
        problem, profile, "profile")
    if chunked:
        return _chunked(result, problem, base, n, seed, threshold, executor, chunk)
    w, _ = draw_uncertainty(problem, n, seed)
    D = loads(problem, base[None, :, :] + w)
    varies = problem.has_trajectory_cost
    if varies:  # the nominal run rides along in the same batch, last
        D = np.concatenate([D, loads(problem, base)[None]])
    policy = deployed_policy(result)
    x, u, u_raw = rollout_law(problem, policy, result.p, result.x0, D)
    rows = ConstraintRows(problem)
    per_key = rows.per_key(rows.values(x[:n], u[:n], u_raw[:n], D[:n], result.p, result.u0))
    J = run_objectives(problem, x, u, D, result.p, result.x0)
    spread = ObjectiveSpread(nominal=float(J[-1]) if varies else float(J[0]),
                             values=J[:n], varies=varies)
    scaled = {key: per_key[key].max(axis=1) / scale for key, _, scale in rows.keys()}
    return _report(rows, scaled, spread, n, seed, threshold)


def _report(rows: ConstraintRows, scaled: dict, spread: ObjectiveSpread, n: int, seed: int,
            threshold: float) -> RobustnessReport:
    """Build the report from each row's scaled worst per draw (``scaled``: key -> (n,))."""
    kind_of = {key: kind for key, kind, _ in rows.keys()}
    per_draw = (np.max(np.stack(list(scaled.values())), axis=0) if scaled
                else np.full(n, -np.inf))
    failures = {key: int(np.sum(v > threshold)) for key, v in scaled.items()
                if np.any(v > threshold)}
    most = max(failures, key=failures.get) if failures else ""
    kinds = {}
    for kind in ROW_KINDS:
        keys = [key for key in scaled if kind_of[key] == kind]
        if not keys:
            continue
        worst_k = np.max(np.stack([scaled[key] for key in keys]), axis=0)
        fails = {key: failures[key] for key in keys if key in failures}
        kinds[kind] = {"violating": int(np.sum(worst_k > threshold)),
                       "worst": float(np.max(worst_k)),
                       "most_failing": max(fails, key=fails.get) if fails else ""}
    return RobustnessReport(n=n, seed=seed, threshold=threshold,
                            share_violating=float(np.mean(per_draw > threshold)),
                            worst=float(np.max(per_draw)), worst_per_draw=per_draw,
                            failures=failures, most_failing=most, kinds=kinds,
                            worst_per_row={key: float(np.max(v)) for key, v in scaled.items()},
                            objective=spread)


# ---------------------------------------------------------------------- chunks
class _Chunks:
    """What a worker keeps to run chunks of draws of one design (``ccd.parallel.Context``)."""

    def __init__(self, problem: Problem, policy, p, x0, u0, base: np.ndarray) -> None:
        self.problem, self.policy, self.base = problem, policy, base
        self.p, self.x0, self.u0 = p, x0, u0
        self.F = one_step_map(problem, Discretisation("rk4"))
        self.rows = ConstraintRows(problem)
        self._maps: dict = {}

    def rollout(self, D: np.ndarray):
        """Deploy the design under the profiles D (n, n_steps, n_d); x, u, the raw law."""
        from ccd.parallel import in_worker
        key = (D.shape[0], in_worker())
        if key not in self._maps:  # one map per chunk size (the last chunk may be shorter)
            if len(self._maps) >= 2:
                self._maps.clear()
            self._maps[key] = batch_map(self.F, D.shape[0])
        return rollout_law(self.problem, self.policy, self.p, self.x0, D, F=self.F,
                           Fm=self._maps[key])


def _chunk(runner: _Chunks, task: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """One chunk (seed, start, stop): each row's scaled worst per draw, and J per draw."""
    seed, start, stop = task
    pr = runner.problem
    D = loads(pr, runner.base[None] + draw_range(pr, seed, start, stop))
    x, u, u_raw = runner.rollout(D)
    rows = runner.rows
    per_key = rows.per_key(rows.values(x, u, u_raw, D, runner.p, runner.u0))
    scaled = np.stack([per_key[key].max(axis=1) / scale for key, _, scale in rows.keys()]) \
        if rows.keys() else np.zeros((0, stop - start))
    return scaled, run_objectives(pr, x, u, D, runner.p, runner.x0)


def default_chunk(n: int) -> int:
    """Draws per chunk for n draws: n / 16, between ``MIN_CHUNK`` and ``CHUNK``."""
    return int(min(CHUNK, max(MIN_CHUNK, -(-n // 16))))


def _chunked(result: Result, problem: Problem, base: np.ndarray, n: int, seed: int,
             threshold: float, executor, chunk: int | None) -> RobustnessReport:
    """:func:`robustness` over chunks of draws seeded per draw (module docstring)."""
    from ccd.parallel import Context, opened
    policy = deployed_policy(result)
    size = chunk or default_chunk(n)
    tasks = [(seed, a, min(a + size, n)) for a in range(0, n, size)]
    args = (problem, policy, np.asarray(result.p, float), np.asarray(result.x0, float),
            np.asarray(result.u0, float), base)
    if executor is None:
        runner = _Chunks(*args)
        parts = [_chunk(runner, t) for t in tasks]
    else:
        with opened(executor) as ex:
            parts = ex.map(_chunk, tasks, context=Context.of(_Chunks, args))
    rows = ConstraintRows(problem)
    stacked = np.concatenate([s for s, _ in parts], axis=1)
    J = np.concatenate([j for _, j in parts])
    varies = problem.has_trajectory_cost
    nominal = float(J[0])
    if varies:  # the nominal run alone, in this process
        D0 = loads(problem, base)[None]
        x, u, _ = rollout_law(problem, policy, result.p, result.x0, D0)
        nominal = float(run_objectives(problem, x, u, D0, result.p, result.x0)[0])
    spread = ObjectiveSpread(nominal=nominal, values=J, varies=varies)
    scaled = {key: stacked[i] for i, (key, _, _) in enumerate(rows.keys())}
    return _report(rows, scaled, spread, n, seed, threshold)
