"""Deployment of a design on the nonlinear plant, with no optimisation, and constraint reports.

A design runs its deployed policy (``ccd.control.policy``): an OL CCD design replays its input
sequence (open loop); an rCCD design runs its schedule u_k = clip(c_k + K_k (x_k - x_e_k) +
u_e_k, u_lb, u_ub) (Alg. 1, line 17) with the measured state x_k. Violations are reported per bound, scaled by the bound's range (for rates:
by 2 du_max; for path constraints: by the sum of the input ranges).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccd.errors import ProblemDefinitionError
from ccd.control.scaling import signal_ranges
from ccd.model.plant import one_step_map, path_bounds, path_function, path_labels
from ccd.model.problem import Problem
from ccd.result import Result

__all__ = ["simulate", "Simulation", "ConstraintReport", "problem_of", "disturbance_of"]


def problem_of(result: Result) -> Problem:
    """Rebuild the problem a result was computed for (registry name and stored overrides)."""
    from ccd import problems
    return problems.get(result.problem.source or result.problem.name, **result.problem.options)


def disturbance_of(problem: Problem, result: Result, disturbance) -> tuple[np.ndarray, str]:
    """Return a profile from None (the design's own), a profile name or an array."""
    if disturbance is None:
        return np.asarray(result.d, float), "design profile"
    if isinstance(disturbance, str):
        return np.asarray(problem.profile(disturbance), float), disturbance
    D = np.asarray(disturbance, float)
    if D.shape != (problem.n_steps, problem.n_d):
        raise ProblemDefinitionError(
            f"disturbance has shape {D.shape}; expected ({problem.n_steps}, {problem.n_d})."
        )
    if not np.all(np.isfinite(D)):
        raise ProblemDefinitionError("disturbance holds non-finite values.")
    return D, "given array"


@dataclass(frozen=True)
class ConstraintReport:
    """Largest scaled violation of every bound, and the steps where the bound is violated.

    ``rows`` holds (constraint, kind, largest violation, steps) with kind one of
    ``state``, ``input``, ``rate``, ``path``; a violation <= 0 means the bound holds.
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
                      d: np.ndarray, p: np.ndarray, tol: float = 1e-6) -> ConstraintReport:
    """Report every bound along a trajectory (x: n+1 x n_x, u: n x n_u)."""
    rows = []
    x_lb, x_ub = problem.lb("states"), problem.ub("states")
    rng = np.where(np.isfinite(x_ub - x_lb), x_ub - x_lb, 1.0)
    for j, s in enumerate(problem.states):
        for side, viol in (("lower", (x_lb[j] - x[1:, j]) / rng[j]),
                           ("upper", (x[1:, j] - x_ub[j]) / rng[j])):
            if np.isfinite(x_lb[j] if side == "lower" else x_ub[j]):
                rows.append((f"{s.name} {side}", "state", float(np.max(viol)),
                             tuple(int(k) + 1 for k in np.flatnonzero(viol > tol))))
    u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
    u_rng = np.where(np.isfinite(u_ub - u_lb), u_ub - u_lb, 1.0)
    du = np.diff(np.vstack([u0, u]), axis=0)
    for j, s in enumerate(problem.inputs):
        for side, viol in (("lower", (u_lb[j] - u[:, j]) / u_rng[j]),
                           ("upper", (u[:, j] - u_ub[j]) / u_rng[j])):
            rows.append((f"{s.name} {side}", "input", float(np.max(viol)),
                         tuple(int(k) for k in np.flatnonzero(viol > tol))))
        if np.isfinite(s.rate):
            viol = (np.abs(du[:, j]) - s.rate) / (2 * s.rate)
            rows.append((f"{s.name} rate", "rate", float(np.max(viol)),
                         tuple(int(k) for k in np.flatnonzero(viol > tol))))
    labels = path_labels(problem)
    if labels:
        h = np.array(path_function(problem).map(problem.n_steps)(
            x[:-1].T, u.T, d.T, np.repeat(p.reshape(-1, 1), problem.n_steps, 1))).T
        h_lb, h_ub = path_bounds(problem)
        scale = np.concatenate([np.full(problem.n_path, float(np.sum(u_rng))),
                                signal_ranges(h_lb[problem.n_path:], h_ub[problem.n_path:])])
        for j, name in enumerate(labels):
            for side, viol in (("lower", (h_lb[j] - h[:, j]) / scale[j]),
                               ("upper", (h[:, j] - h_ub[j]) / scale[j])):
                bound = h_lb[j] if side == "lower" else h_ub[j]
                if not np.isfinite(bound):
                    continue
                label = name[5:] if j < problem.n_path else f"{name} {side}"
                rows.append((label, "path" if j < problem.n_path else "algebraic",
                             float(np.max(viol)),
                             tuple(int(k) for k in np.flatnonzero(viol > tol))))
    return ConstraintReport(rows=tuple(rows), tol=tol)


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
    problem = problem or problem_of(result)
    D, label = disturbance_of(problem, result, disturbance)
    F = one_step_map(problem, integrator)
    n = problem.n_steps
    x = np.empty((n + 1, problem.n_x))
    x[0] = result.x0
    u = np.empty((n, problem.n_u))
    u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
    from ccd.analysis.robustness import deployed_policy
    policy = deployed_policy(result)
    for k in range(n):
        u[k] = policy.inputs(k, x[k], u_lb, u_ub)
        x[k + 1] = np.array(F(x[k], u[k], D[k], result.p)).ravel()
    report = constraint_report(problem, x, u, result.u0, D, result.p)
    return Simulation(t=problem.t, x=x, u=u, d=D, profile=label, report=report)
