"""Open-loop control co-design (OL CCD, Nash, Pangborn, Jain, Eq. 6): the paper's baseline.

Minimises J(p, x_0) over the design p, the initial state x_0 and the whole input sequence
U with full preview of the disturbance profile, by direct multiple shooting in CasADi Opti
with IPOPT (``ccd.transcription.ScenarioShooting`` with the one profile designed for).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import casadi as ca
import numpy as np

from ccd.control.policy import OpenLoop
from ccd.methods import finish, register_method
from ccd.model.plant import Discretisation, one_step_map, rollout
from ccd.model.problem import Problem
from ccd.options import Options, as_dict, option
from ccd.result import ProblemSummary, Result, Status, core_stats, provenance
from ccd.transcription import ScenarioShooting, one_scenario

log = logging.getLogger("ccd")

__all__ = ["OLCCDOptions", "run"]


@dataclass(frozen=True)
class OLCCDOptions(Options):
    """Options of ``ccd.solve(problem, method="olccd")``.

    Parameters
    ----------
    profile : str
        Name of the disturbance profile designed for (default ``"nominal"``).
    discretisation : Discretisation
        One-step map inside the transcription: ``discretisation.method`` (alias
        ``integrator``; RK4 default, cvodes is slower to differentiate) and
        ``discretisation.substeps`` (alias ``substeps``).
    max_iter : int
        IPOPT iteration limit.
    tol : float
        IPOPT tolerance.
    ipopt : mapping
        Extra IPOPT options (name -> value).
    on_failure : {"warn", "raise"}
        Non-convergence: return the result with its status and warn, or raise SolverFailure.
    """

    profile: str = "nominal"
    discretisation: Discretisation = option(default_factory=Discretisation)
    max_iter: int = option(3000, lo=1)
    tol: float = option(1e-9, lo=0.0, lo_open=True)
    ipopt: Mapping[str, Any] = option(default_factory=dict)
    on_failure: Literal["warn", "raise"] = "warn"

    ALIASES: ClassVar[dict[str, str]] = {"integrator": "discretisation.method",
                                         "substeps": "discretisation.substeps"}

    def check(self) -> None:
        """Check the IPOPT options against IPOPT's own (``ccd.ipopt_options``)."""
        from ccd.ipopt_options import check
        check(self.ipopt)

    def check_problem(self, problem: Problem) -> None:
        """Check the profile is one of the problem's (``ccd.solve`` calls this first)."""
        problem.profile(self.profile)


def run(problem: Problem, options: OLCCDOptions) -> Result:
    """Solve OL CCD (see module docstring).

    A converged solve returns IPOPT's solution. A failed or infeasible one returns its last
    iterate made consistent: p, x0, u0 and the inputs clipped to their bounds (non-finite
    values replaced by the guess) and x re-simulated from x0 with the one-step map, so that
    the result is what that design does; the message says so (:func:`_clip_to_bounds`).
    """
    profile = problem.profile(options.profile)
    F = one_step_map(problem, options.discretisation)
    t0 = time.perf_counter()
    ms = ScenarioShooting(problem, F, [profile],
                          {"max_iter": options.max_iter, "tol": options.tol, **options.ipopt})
    t_build = time.perf_counter() - t0
    sol = one_scenario(ms.solve())
    status = Status.SUCCESS if sol.success else (
        Status.INFEASIBLE if "Infeasible" in sol.return_status else Status.FAILED)
    message = f"IPOPT: {sol.return_status}"
    stats = {**sol.stats, "profile": options.profile}
    p, x0, u0, x, u, objective = sol.p, sol.x[0], sol.u0, sol.x, sol.u, sol.objective
    if not sol.success:
        p, x0, u0, x, u, objective, note, moved = _clip_to_bounds(
            problem, F, profile, sol, ms.default_guess())
        message = f"{message}; {note}"
        stats["last_iterate_moved"] = moved
    t_total = time.perf_counter() - t0
    stats.update(t_build_s=t_build, t_solve_s=t_total - t_build)
    stats.update(core_stats(evaluations=int(sol.stats.get("iter_count", 0)), t_total_s=t_total,
                            stop_reason=sol.return_status,
                            trace=[[int(sol.stats.get("iter_count", 0)), t_total, objective]],
                            options=as_dict(options)))
    log.info("olccd: %s, objective %.6g in %.2f s", message, objective, t_total)
    result = Result(
        method="olccd", status=status, message=message, objective=objective,
        p=p, x0=x0, u0=u0, t=problem.t, x=x, u=u, d=np.array(profile),
        problem=ProblemSummary.from_problem(problem, dict(problem.build_options)),
        policy=OpenLoop(np.asarray(u, float)), stats=stats, provenance=provenance(),
    )
    return finish(result, options.on_failure, "olccd did not converge")


def _clip_to_bounds(problem: Problem, F, profile: np.ndarray, sol,
                    guess: dict[str, np.ndarray]) -> tuple:
    """Turn an unconverged iterate into a design inside its bounds and what it does.

    Parameters
    ----------
    problem : Problem
        Supplies the bounds and the objective.
    F : casadi.Function
        The one-step map the transcription used.
    profile : array (n_steps, n_d)
        The disturbance profile designed for.
    sol : TranscriptionSolution
        IPOPT's last iterate.
    guess : dict
        The transcription's guess (``p``, ``x``, ``u``, ``u0``): replaces non-finite values.

    Returns
    -------
    tuple
        ``(p, x0, u0, x, u, objective, note, moved)``: the clipped design, initial state,
        initial input and inputs, the trajectory re-simulated from x0 under them, J there, a
        clause for the result's message and the largest move per group (a dict of floats).
    """
    u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
    groups = {"p": (sol.p, guess["p"], problem.lb("params"), problem.ub("params")),
              "x0": (sol.x[0], guess["x"][0], problem.x0_lb, problem.x0_ub),
              "u0": (sol.u0, guess["u0"], u_lb, u_ub),
              "u": (sol.u, guess["u"], u_lb, u_ub)}
    clipped, moved = {}, {}
    for key, (value, fallback, lb, ub) in groups.items():
        value = np.asarray(value, float)
        finite = np.isfinite(value)
        new = np.clip(np.where(finite, value, np.broadcast_to(fallback, value.shape)), lb, ub)
        clipped[key] = new
        moved[key] = float(np.max(np.abs(np.where(finite, value - new, np.inf)), initial=0.0))
    p, x0, u0, u = clipped["p"], clipped["x0"], clipped["u0"], clipped["u"]
    objective = float(problem.objective(ca.DM(p), ca.DM(x0)))
    try:
        x = rollout(F, x0, u, profile, p)
        resim = "x re-simulated from x0"
        if problem.has_trajectory_cost:
            from ccd.model.cost import Costs
            costs = Costs(problem)
            objective += costs.trajectory(x, costs.samples_z(x, u, profile, p), u, profile, p)
    except RuntimeError as exc:  # e.g. cvodes giving up on a diverging design
        x = np.full((problem.n_steps + 1, problem.n_x), np.nan)
        x[0] = x0
        resim = f"re-simulation failed ({str(exc).splitlines()[0][:80]}), x is NaN after x0"
    worst = max(moved, key=moved.get)
    how = (f"largest move {moved[worst]:.3g} in {worst}" if moved[worst] > 0
           else "already inside them")
    return p, x0, u0, x, u, objective, f"last iterate clipped to the bounds ({how}); {resim}", moved


register_method("olccd", run, OLCCDOptions)
