"""The clairvoyant multi-scenario co-design (``method="scenario"``): a lower bound.

One design p, initial state x_0 and input before the mission u_{-1} are shared by every
scenario; each scenario has its own input trajectory with full preview of its own loads, and
the first input u_0 is shared (non-anticipative). By default the scenarios are the nominal
profile and the nominal plus each constant vertex of W (2^n_d + 1, each clipped to the
disturbances' physical ranges as ``ccd.analysis.robustness.loads`` clips the certificate's
draws; identical ones once). ``scenarios`` adds user sequences inside W (switching ones, for
instance).

Why it is a bound: a deployed design (p, x_0, u_{-1}, a causal policy) that keeps every row
for every load sequence inside W keeps them for these sequences, and there its inputs are one
feasible trajectory per scenario with a common u_0; the scenario NLP may choose each
trajectory knowing the whole sequence, so its optimum cannot exceed the design's objective.
With ``trajectory="nominal"`` (default) the objective is J_design(p, x_0) plus the nominal
scenario's trajectory terms, the number every method reports (each design's J is its nominal
run's); ``"worst"`` bounds a design's worst J over the scenarios instead, ``"mean"`` their
mean. Two limits: IPOPT finds a local optimum of a nonconvex NLP (a local optimum may lie above
the global one, and only the global one is a proven bound), and the scenarios are finitely
many sequences of W (more scenarios can only raise the bound).

The result holds the nominal scenario's trajectory and its open-loop inputs as its policy;
``stats["scenarios"]`` lists every scenario with its trajectory terms.
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np

from ccd.control.policy import OpenLoop
from ccd.errors import ProblemDefinitionError
from ccd.methods import finish, register_method
from ccd.methods.olccd import OLCCDOptions
from ccd.model.plant import one_step_map
from ccd.model.problem import Problem
from ccd.options import as_dict
from ccd.result import ProblemSummary, Result, Status, core_stats, provenance
from ccd.transcription.scenarios import ScenarioShooting

log = logging.getLogger("ccd")

__all__ = ["ScenarioOptions", "run", "scenario_profiles"]

W_TOL = 1e-9  # share of W's width by which a user scenario may leave W (rounding)


@dataclass(frozen=True)
class ScenarioOptions(OLCCDOptions):
    """Options of ``ccd.solve(problem, method="scenario")``: OL CCD's, and the scenarios'.

    Parameters
    ----------
    profile : str
        The planned profile the uncertainty is added to (default ``"nominal"``).
    vertices : bool
        Include the 2^n_d constant vertices of W (default True; False with no ``scenarios``
        leaves the profile alone: OL CCD's problem).
    scenarios : mapping name -> array, optional
        Further scenarios: uncertainty sequences w (n_steps, n_d), or constant ones (n_d,),
        each inside W; the loads are the profile plus w, clipped to the physical ranges.
    trajectory : {"nominal", "worst", "mean"}
        Which scenarios' trajectory terms the objective takes (module docstring); J_design
        alone when the problem has none.
    start : {"olccd", "midpoint"} or Result
        Where every scenario starts: OL CCD's solution on the profile (default, solved first;
        its objective, the one-scenario relaxation, is in ``stats["olccd_objective"]``), the
        middle of the bounds, or a given design's trajectory.
    fixed : Result, optional
        Hold this design's p and x_0: the bound of that hardware (what any controller could
        reach with it).
    discretisation, max_iter, tol, ipopt, on_failure
        As in OL CCD (``ccd.methods.olccd.OLCCDOptions``, which these options extend).
    """

    vertices: bool = True
    scenarios: Mapping[str, Any] | None = None
    trajectory: Literal["nominal", "worst", "mean"] = "nominal"
    start: Any = "olccd"
    fixed: Any = None

    def check(self) -> None:
        """Check the start, the fixed design and the IPOPT options by type."""
        if isinstance(self.start, str):
            if self.start not in ("olccd", "midpoint"):
                raise ProblemDefinitionError(
                    f"option start = {self.start!r}; expected 'olccd', 'midpoint' or a Result.")
        elif not isinstance(self.start, Result):
            raise ProblemDefinitionError(
                f"option start = {self.start!r}; expected 'olccd', 'midpoint' or a Result.")
        if self.fixed is not None and not isinstance(self.fixed, Result):
            raise ProblemDefinitionError(
                f"option fixed = {self.fixed!r}; expected None or a Result (its p and x0).")
        super().check()

    def check_problem(self, problem: Problem) -> None:
        """Check the profile, the user scenarios and the fixed design against the problem."""
        super().check_problem(problem)
        scenario_profiles(problem, self)
        for name in ("start", "fixed"):
            r = getattr(self, name)
            if isinstance(r, Result):
                r.check_fits(problem, name)

    def effective(self) -> dict:
        """Return the options as run, JSON-ready (user scenarios and Results by name)."""
        out = as_dict(self)
        out["scenarios"] = sorted(self.scenarios) if self.scenarios else None
        for name in ("start", "fixed"):
            r = getattr(self, name)
            if isinstance(r, Result):
                out[name] = f"{r.method} result"
        return out


def scenario_profiles(problem: Problem, options: ScenarioOptions
                      ) -> tuple[list[str], list[np.ndarray]]:
    """Return the scenarios' names and loads (n_steps, n_d): the profile first, duplicates once.

    Raises
    ------
    ProblemDefinitionError
        For a user scenario of the wrong shape, not finite or outside W (naming it).
    """
    from ccd.analysis.robustness import loads
    base = np.asarray(problem.profile(options.profile), float)
    names, profiles = ["nominal"], [loads(problem, base)]
    candidates: list[tuple[str, np.ndarray]] = []
    if options.vertices:
        for corner in itertools.product(*zip(problem.w_lb, problem.w_ub, strict=True)):
            label = ", ".join(f"{s.name} {'+' if v > 0 else '-' if v < 0 else ''}"
                              f"{abs(v):.3g}" for s, v in zip(problem.disturbances, corner,
                                                               strict=True))
            candidates.append((f"vertex ({label})", np.broadcast_to(np.array(corner),
                                                                    base.shape)))
    width = problem.w_ub - problem.w_lb
    for key, value in dict(options.scenarios or {}).items():
        try:
            w = np.asarray(value, float)
        except (TypeError, ValueError):
            w = np.full(0, np.nan)
        if w.shape == (problem.n_d,):
            w = np.broadcast_to(w, base.shape)
        if w.shape != base.shape or not np.all(np.isfinite(w)):
            raise ProblemDefinitionError(
                f"option scenarios[{key!r}] has shape {np.shape(value)}; expected finite "
                f"uncertainty values of shape {base.shape} or ({problem.n_d},).")
        tol = W_TOL * np.maximum(width, 1e-300)
        out = np.argwhere((w < problem.w_lb - tol) | (w > problem.w_ub + tol))
        if out.size:
            k, j = (int(i) for i in out[0])
            raise ProblemDefinitionError(
                f"option scenarios[{key!r}][{k}, {problem.disturbances[j].name}] = "
                f"{w[k, j]:.6g} lies outside W [{problem.w_lb[j]:.6g}, "
                f"{problem.w_ub[j]:.6g}]; a bound needs scenarios inside W.")
        candidates.append((str(key), np.clip(w, problem.w_lb, problem.w_ub)))
    for name, w in candidates:
        D = loads(problem, base + w)
        if not any(np.array_equal(D, other) for other in profiles):
            names.append(name)
            profiles.append(D)
    return names, profiles


def _guess(problem: Problem, options: ScenarioOptions, ms: ScenarioShooting,
           base: np.ndarray) -> tuple[dict, str, float | None]:
    """Return every scenario's starting point, what it is, and OL CCD's J if solved."""
    start = options.start
    if isinstance(start, Result):
        r = start
        return ({"p": r.p, "x": r.x, "u": r.u, "u0": r.u0}, f"{r.method} design given", None)
    if start == "midpoint":
        return ms.default_guess(), "midpoint of the bounds", None
    from ccd.methods import make_options
    from ccd.methods.olccd import run as run_olccd
    opts = make_options("olccd", profile=options.profile, discretisation=options.discretisation,
                        max_iter=options.max_iter, tol=options.tol, ipopt=dict(options.ipopt),
                        on_failure="warn")
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ol = run_olccd(problem, opts)
    guess = {"p": ol.p, "x": ol.x, "u": ol.u, "u0": ol.u0}
    if problem.n_z:
        from ccd.model.cost import Costs
        guess["z"] = Costs(problem).samples_z(ol.x, ol.u, base, ol.p)
    if not ol.status.ok:
        return guess, f"OL CCD's last iterate ({ol.message})", None
    return guess, f"OL CCD design (J = {ol.objective:.6g})", float(ol.objective)


def run(problem: Problem, options: ScenarioOptions) -> Result:
    """Solve the multi-scenario bound (module docstring)."""
    t0 = time.perf_counter()
    options.check_problem(problem)
    names, profiles = scenario_profiles(problem, options)
    F = one_step_map(problem, options.discretisation)
    fixed = None if options.fixed is None else (options.fixed.p, options.fixed.x0)
    ms = ScenarioShooting(problem, F, profiles,
                          {"max_iter": options.max_iter, "tol": options.tol,
                           **options.ipopt}, trajectory=options.trajectory, fixed=fixed)
    t_build = time.perf_counter() - t0
    guess, start_note, ol_objective = _guess(problem, options, ms, profiles[0])
    if fixed is not None:
        guess = {**guess, "p": fixed[0], "x": np.vstack([fixed[1], np.asarray(guess["x"])[1:]])}
    t1 = time.perf_counter()
    sol = ms.solve(guess)
    t_solve = time.perf_counter() - t1
    status = Status.SUCCESS if sol.success else (
        Status.INFEASIBLE if "Infeasible" in sol.return_status else Status.FAILED)
    kind = ("the profile alone" if len(names) == 1 else
            f"{len(names)} scenarios (the profile"
            + (f" and {sum(n.startswith('vertex') for n in names)} vertices of W"
               if options.vertices else "")
            + (f", {len(options.scenarios)} given" if options.scenarios else "") + ")")
    message = f"IPOPT: {sol.return_status}; "
    if sol.success:
        message += f"lower bound over {kind}"
    elif status is Status.INFEASIBLE:
        message += (f"no design found that holds every one of {kind}: then no causal design "
                    "holds W either (if IPOPT's infeasibility is not a local artefact)")
    else:
        message += "not converged: the values are IPOPT's last iterate, not a bound"
    lb_p, ub_p = problem.lb("params"), problem.ub("params")
    p = np.clip(np.nan_to_num(sol.p, nan=0.0), lb_p, ub_p)
    x0 = np.clip(np.nan_to_num(sol.x0, nan=0.0), problem.x0_lb, problem.x0_ub)
    u0 = np.clip(np.nan_to_num(sol.u0, nan=0.0), problem.lb("inputs"), problem.ub("inputs"))
    design = float(problem.objective(ca.DM(p), ca.DM(x0)))
    per = [{"name": name, "trajectory": float(tr), "objective": design + float(tr)}
           for name, tr in zip(names, sol.trajectory, strict=True)]
    t_total = time.perf_counter() - t0
    stats = {**sol.stats, "profile": options.profile, "n_scenarios": len(names),
             "scenarios": per, "trajectory_term": options.trajectory, "start": start_note,
             "olccd_objective": ol_objective, "t_build_s": t_build, "t_solve_s": t_solve,
             "fixed_design": fixed is not None}
    stats.update(core_stats(evaluations=int(sol.stats.get("iter_count", 0)), t_total_s=t_total,
                            stop_reason=sol.return_status,
                            trace=[[int(sol.stats.get("iter_count", 0)), t_total,
                                    sol.objective]], options=options.effective()))
    log.info("scenario: %s, objective %.6g in %.2f s", message, sol.objective, t_total)
    u_nom = np.asarray(sol.u[0], float)
    ok = sol.success and np.all(np.isfinite(u_nom))
    result = Result(
        method="scenario", status=status, message=message, objective=float(sol.objective),
        p=p, x0=x0, u0=u0, t=problem.t, x=np.asarray(sol.x[0], float), u=u_nom,
        d=np.array(profiles[0]),
        problem=ProblemSummary.from_problem(problem, dict(problem.build_options)),
        policy=OpenLoop(u_nom) if ok else None, stats=stats, provenance=provenance())
    return finish(result, options.on_failure, "scenario bound did not converge")


register_method("scenario", run, ScenarioOptions)
