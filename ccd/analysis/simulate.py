"""Deployment of a design on the nonlinear plant, with no optimisation, and constraint reports.

A design runs its deployed policy (``ccd.control.policy``): an OL CCD design replays its input
sequence (open loop); an rCCD design runs its schedule u_k = clip(c_k + K_k (x_k - x_e_k) +
u_e_k, u_lb, u_ub) (Alg. 1, line 17) with the measured state x_k. Violations are reported per
row and side, named and scaled as in ``ccd.robustness``: by the row's range (for rates: by
2 du_max; for path rows: by the sum of the input ranges); the input rows read the law before
its clip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccd.model.plant import one_step_map
from ccd.model.problem import Problem
from ccd.result import Result

__all__ = ["simulate", "Simulation", "ConstraintReport", "problem_of", "disturbance_of"]


def problem_of(result: Result, problem: Problem | None = None, stored: bool = False) -> Problem:
    """Return the problem a result was computed for, rebuilt and checked against its file.

    ``ccd.rebuild.problem_for``: a mismatch with the stored arrays is an error naming the
    field, unless ``problem`` is given (used as it is) or ``stored`` (the file's arrays).
    """
    from ccd.rebuild import problem_for
    return problem_for(result, problem, stored=stored)


def disturbance_of(problem: Problem, result: Result, disturbance) -> tuple[np.ndarray, str]:
    """Return a profile from None (the design's own), a profile name or an array."""
    if disturbance is None:
        return np.asarray(result.d, float), "design profile"
    if isinstance(disturbance, str):
        return np.asarray(problem.profile(disturbance), float), disturbance
    from ccd.rebuild import check_disturbance  # shape, finite, the declared ranges
    return check_disturbance(problem, disturbance, "disturbance"), "given array"


@dataclass(frozen=True)
class ConstraintReport:
    """Largest scaled violation of every bound, and the steps where the bound is violated.

    ``rows`` holds (constraint, kind, largest violation, steps) with kind one of
    ``state``, ``input``, ``rate``, ``path``, ``algebraic``, ``terminal``; a violation <= 0
    means the bound holds.
    """

    rows: tuple[tuple[str, str, float, tuple[int, ...]], ...]
    tol: float = 1e-6

    @property
    def max_violation(self) -> float:
        """Largest scaled violation over every bound."""
        return max(r[2] for r in self.rows)

    def max_of(self, kind: str) -> float:
        """Largest scaled violation over the bounds of one kind."""
        return max((r[2] for r in self.rows if r[1] == kind), default=-np.inf)

    @property
    def ok(self) -> bool:
        """No bound violated by more than ``tol``."""
        return self.max_violation <= self.tol

    def violated(self) -> list[str]:
        """Names of the bounds violated by more than ``tol``."""
        return [r[0] for r in self.rows if r[2] > self.tol]

    def text(self) -> str:
        """Aligned table (one line a bound)."""
        width = max(len(r[0]) for r in self.rows)
        lines = [f"{'constraint':{width}s}  kind   largest violation (share of range)  steps"]
        for name, kind, v, steps in self.rows:
            where = "" if v <= self.tol else _ranges(steps)
            flag = "  VIOLATED" if v > self.tol else ""
            lines.append(f"{name:{width}s}  {kind:5s}  {v:+.3e}{flag}  {where}")
        lines.append("all constraints hold" if self.ok else
                     f"violated: {', '.join(self.violated())}")
        return "\n".join(lines)


def _ranges(steps: tuple[int, ...]) -> str:
    if not steps:
        return ""
    out, start, prev = [], steps[0], steps[0]
    for s in steps[1:]:
        if s != prev + 1:
            out.append(f"{start}-{prev}" if prev > start else f"{start}")
            start = s
        prev = s
    out.append(f"{start}-{prev}" if prev > start else f"{start}")
    return ",".join(out)


def constraint_report(problem: Problem, x: np.ndarray, u: np.ndarray, u0: np.ndarray,
                      d: np.ndarray, p: np.ndarray, tol: float = 1e-6,
                      u_raw: np.ndarray | None = None) -> ConstraintReport:
    """Report every bounded constraint row along a trajectory (x: n+1 x n_x, u: n x n_u).

    Rows are named and scaled as in ``ccd.robustness`` (``ccd.analysis.robustness``):
    ``"T_h upper"`` (kind ``state``), ``"m_f lower"`` (``input``: the law before its clip,
    ``u_raw``, default ``u``), ``"rate m_f upper"`` (``rate``, on the applied inputs with
    u_{-1} = u0), ``"path loop_flow lower"`` (``path``), an algebraic state's ``"T_m lower"``
    (``algebraic``) and ``"terminal NAME upper"`` (``terminal``, at step n).
    """
    from ccd.analysis.robustness import ConstraintRows
    rows = ConstraintRows(problem)
    u = np.asarray(u, float)
    u_raw = u if u_raw is None else np.asarray(u_raw, float)
    values = rows.values(np.asarray(x, float)[None], u[None], u_raw[None],
                         np.asarray(d, float)[None], p, u0)
    out = []
    for b, pair in zip(rows.blocks, rows.excess(values), strict=True):
        for j, s, key in b.keys():
            viol = pair[s][0, :, j] / b.scale[j]
            out.append((key, b.kind, float(np.max(viol)),
                        tuple(int(k) for k in b.steps[np.flatnonzero(viol > tol)])))
    return ConstraintReport(rows=tuple(out), tol=tol)


@dataclass(frozen=True)
class Simulation:
    """A deployed run: trajectory and constraint report."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    d: np.ndarray
    profile: str
    report: ConstraintReport


def simulate(result: Result, disturbance=None, integrator: str = "cvodes",
             problem: Problem | None = None) -> Simulation:
    """Deploy a design on the nonlinear plant, without optimisation.

    Parameters
    ----------
    result : Result
        An OL CCD design (open loop, stored inputs) or an rCCD design (its schedule).
    disturbance : None, str or array (n_steps, n_d)
        The design's own profile (default), a named profile of the problem (``"profile1"``)
        or an array.
    integrator : {"cvodes", "rk4"}
        Plant integrator for the deployment run.
    problem : Problem, optional
        The problem (default: rebuilt from the registry with the result's stored overrides).

    Returns
    -------
    Simulation
    """
    problem = problem_of(result, problem)
    D, label = disturbance_of(problem, result, disturbance)
    F = one_step_map(problem, integrator)
    n = problem.n_steps
    x = np.empty((n + 1, problem.n_x))
    x[0] = result.x0
    u = np.empty((n, problem.n_u))
    u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
    from ccd.analysis.robustness import deployed_policy
    policy = deployed_policy(result)
    from ccd.analysis.robustness import raw_inputs
    u_raw = np.empty_like(u)
    for k in range(n):
        u[k] = policy.inputs(k, x[k], u_lb, u_ub)
        u_raw[k] = raw_inputs(policy, k, x[k])
        x[k + 1] = np.array(F(x[k], u[k], D[k], result.p)).ravel()
    report = constraint_report(problem, x, u, result.u0, D, result.p, u_raw=u_raw)
    return Simulation(t=problem.t, x=x, u=u, d=D, profile=label, report=report)
