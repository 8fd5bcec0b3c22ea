"""Open-loop control co-design (OL CCD, Nash, Pangborn, Jain, Eq. 6): the paper's baseline.

Minimises J(p, x_0) over the design p, the initial state x_0 and the whole input sequence
U with full preview of the disturbance profile, by direct multiple shooting in CasADi Opti
with IPOPT (``ccd.transcription.MultipleShooting``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ccd.errors import ProblemDefinitionError
from ccd.methods import finish, register_method
from ccd.model.plant import Integrator, one_step_map
from ccd.model.problem import Problem
from ccd.result import ProblemSummary, Result, Status, provenance
from ccd.transcription import MultipleShooting

log = logging.getLogger("ccd")

__all__ = ["OLCCDOptions", "run"]


@dataclass(frozen=True)
class OLCCDOptions:
    """Options of ``ccd.solve(problem, method="olccd")``.

    Parameters
    ----------
    profile : str
        Name of the disturbance profile designed for (default ``"nominal"``).
    integrator : {"rk4", "cvodes"}
        One-step map inside the transcription (RK4 default; cvodes is slower to
        differentiate).
    substeps : int
        RK4 steps per sample.
    max_iter : int
        IPOPT iteration limit.
    tol : float
        IPOPT tolerance.
    ipopt : dict
        Extra IPOPT options.
    on_failure : {"warn", "raise"}
        Non-convergence: return the result with its status and warn, or raise SolverFailure.
    """

    profile: str = "nominal"
    integrator: Literal["rk4", "cvodes"] = "rk4"
    substeps: int = 20
    max_iter: int = 3000
    tol: float = 1e-9
    ipopt: dict = field(default_factory=dict)
    on_failure: Literal["warn", "raise"] = "warn"

    def __post_init__(self) -> None:
        Integrator(self.integrator, self.substeps)  # validates both
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ProblemDefinitionError(f"max_iter = {self.max_iter!r}; expected an int >= 1.")
        if not (isinstance(self.tol, float | int) and self.tol > 0):
            raise ProblemDefinitionError(f"tol = {self.tol!r}; expected a positive number.")
        if self.on_failure not in ("warn", "raise"):
            raise ProblemDefinitionError(
                f"on_failure = {self.on_failure!r}; expected 'warn' or 'raise'."
            )


def run(problem: Problem, options: OLCCDOptions) -> Result:
    """Solve OL CCD (see module docstring)."""
    profile = problem.profile(options.profile)
    F = one_step_map(problem, Integrator(options.integrator, options.substeps))
    t0 = time.perf_counter()
    ms = MultipleShooting(problem, F, profile,
                          {"max_iter": options.max_iter, "tol": options.tol, **options.ipopt})
    t_build = time.perf_counter() - t0
    sol = ms.solve()
    t_total = time.perf_counter() - t0
    status = Status.SUCCESS if sol.success else (
        Status.INFEASIBLE if "Infeasible" in sol.return_status else Status.FAILED)
    message = f"IPOPT: {sol.return_status}"
    log.info("olccd: %s, objective %.6g in %.2f s", message, sol.objective, t_total)
    result = Result(
        method="olccd", status=status, message=message, objective=sol.objective,
        p=sol.p, x0=sol.x[0], u0=sol.u0, t=problem.t, x=sol.x, u=sol.u, d=np.array(profile),
        problem=ProblemSummary.from_problem(problem, dict(problem.build_options)),
        stats={**sol.stats, "t_build_s": t_build, "t_solve_s": t_total - t_build,
               "profile": options.profile, "integrator": options.integrator},
        provenance=provenance(),
    )
    return finish(result, options.on_failure, "olccd did not converge")


register_method("olccd", run, OLCCDOptions)
