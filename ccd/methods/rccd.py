"""Robust control co-design (rCCD, Nash, Pangborn, Jain, Alg. 1).

Outer loop: NOMAD 4 (mesh adaptive direct search, through PyNomadBBO) over the decision vector
z = (p, x_0, u_0) inside its bounds, minimising J(p, x_0) (plus the problem's tie-break).
Inner loop, one evaluation: for k = 0 .. n_t - 1 run the robust MPC step (linearise at
(x_k, u_{k-1}, d_k), extract the controllable subsystem, LQR gain, tightened QP), apply
u_k = c_0 + u_e, simulate the nonlinear plant with the nominal disturbance to x_{k+1} and require
x_{k+1} in X. The evaluation stops at the first infeasible step.

Constraint handed to NOMAD:

- ``constraint="binary"`` (the paper): h = 0 when the whole mission is feasible, else 1, under
  NOMAD's extreme barrier (infeasible points are discarded). It needs a feasible start, found by
  a phase one (NOMAD minimising the graded violation below from the OL CCD design until it
  reaches 0).
- ``constraint="graded"`` (default): h = share of the mission not completed
  ((n_t - k_fail)/n_t, 0 when feasible) plus the scaled state violation of x_{k+1} when that
  was the cause, under the progressive barrier: NOMAD may start from the OL CCD design, which
  is infeasible for the robust problem, and trade feasibility progress for objective.

Evaluations run in blocks (NOMAD's BB_MAX_BLOCK_SIZE) dispatched to a process pool; the
block size does not depend on the number of workers, so a seed gives the same result for any
``workers``.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from ccd.control.rmpc import RMPCOptions, RobustMPC
from ccd.errors import ProblemDefinitionError
from ccd.methods import finish, register_method
from ccd.model.plant import Integrator, one_step_map
from ccd.model.problem import Problem
from ccd.result import ProblemSummary, Result, Schedule, Status, provenance

log = logging.getLogger("ccd")

__all__ = ["RCCDOptions", "run", "Evaluator", "Evaluation"]


@dataclass(frozen=True)
class RCCDOptions:
    """Options of ``ccd.solve(problem, method="rccd")``.

    Parameters
    ----------
    horizon : int
        rMPC prediction horizon N_p (samples), default 10.
    tube : {"horizon", "mission"}
        Robust over the horizon only (the paper; the default) or over the whole deployed
        mission (recommended for a design that is to be deployed; with the back-off
        calibration, docs/robust-mpc.md).
    constraint : {"graded", "binary"}
        Constraint handed to NOMAD (module docstring).
    max_evals : int
        NOMAD evaluation budget (main run; the binary mode's phase one has its own share).
    seed : int
        NOMAD seed.
    workers : int, optional
        Processes evaluating blocks (default: the machine's cores).
    block_size : int
        NOMAD block size (points per batch); independent of ``workers``.
    start : {"olccd", "midpoint"}, Result or array
        Starting design: the OL CCD design (default, solved first), the middle of the bounds,
        a Result (its p, x0, u0) or a decision vector z = (p, x0, u0).
    solver, curvature, backoff, bryson, lqr_q, lqr_r, cost_r
        rMPC options (``ccd.control.rmpc.RMPCOptions``).
    integrator, substeps
        Plant one-step map (RK4 with substeps, or cvodes).
    compile : bool
        Compile the inner loop's CasADi functions to C, cached on disk (``ccd.compile``;
        ignored without a C compiler or with ``CCD_COMPILE=0``).
    verify : bool
        After a robustly feasible design run, also deploy its schedule on the nonlinear plant
        under the 2^n_d constant vertices of W; a state leaving its bounds there counts as
        infeasible (graded by the violation). A check against the linearisation error that no
        tube covers (docs/robust-mpc.md); the robustness certificate's draws stay unseen.
    calibrate : int, optional
        Rounds of the back-off calibration (default: 3 with ``tube="mission"``, 0 with
        ``tube="horizon"``, the paper's). After the search, the design is
        deployed on the nonlinear plant under the linear tube's worst-case load sequences
        (:func:`ccd.analysis.robustness.adversarial`); every bound some sequence leaves gets a back-off
        of ``calibrate_safety`` times that excess added to ``backoff``, and the search is
        re-run from the design with ``calibrate_evals`` evaluations, until the check passes or
        the rounds are spent. Meant for ``tube="mission"`` (docs/robust-mpc.md).
    calibrate_evals : int, optional
        NOMAD budget of each calibration re-solve (default ``max_evals // 2``).
    calibrate_safety : float
        Factor (>= 1) on the measured excess when it is added to the back-off.
    frame : float
        NOMAD's initial frame size as a share of each variable's range.
    min_frame : float
        NOMAD's minimum frame size as a share of each variable's range (convergence).
    progress : bool
        Show a progress bar (tqdm) with the best objective and the feasible share.
    on_failure : {"warn", "raise"}
        No feasible design found: return the result with its status and warn, or raise.
    nomad : tuple of str
        Extra NOMAD parameters, given after ccd's own (which they override), e.g.
        ``("QUAD_MODEL_SEARCH true",)`` to restore NOMAD's quadratic-model search.
    """

    horizon: int = 10
    tube: Literal["horizon", "mission"] = "horizon"
    constraint: Literal["graded", "binary"] = "graded"
    max_evals: int = 1000
    seed: int = 0
    workers: int | None = None
    block_size: int = 8
    start: Any = "olccd"
    solver: Literal["qpoases", "ipopt"] = "qpoases"
    curvature: bool = False
    backoff: Mapping[str, Any] | None = None
    bryson: bool = True
    lqr_q: Mapping[str, float] | None = None
    lqr_r: Mapping[str, float] | None = None
    cost_r: Mapping[str, float] | None = None
    integrator: Literal["rk4", "cvodes"] = "rk4"
    substeps: int = 20
    verify: bool = False
    compile: bool = True
    calibrate: int | None = None
    calibrate_evals: int | None = None
    calibrate_safety: float = 1.25
    frame: float = 0.05
    min_frame: float = 1e-4
    progress: bool = False
    on_failure: Literal["warn", "raise"] = "warn"
    nomad: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        self.rmpc_options()  # validates horizon, tube, solver, weights
        Integrator(self.integrator, self.substeps)
        if self.constraint not in ("graded", "binary"):
            raise ProblemDefinitionError(
                f"constraint = {self.constraint!r}; expected 'graded' or 'binary'."
            )
        for name in ("max_evals", "block_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ProblemDefinitionError(f"{name} = {value!r}; expected an int >= 1.")
        if self.calibrate is None:
            object.__setattr__(self, "calibrate", 3 if self.tube == "mission" else 0)
        if isinstance(self.calibrate, bool) or not isinstance(self.calibrate, int) \
                or self.calibrate < 0:
            raise ProblemDefinitionError(
                f"calibrate = {self.calibrate!r}; expected an int >= 0 (rounds).")
        if self.calibrate_evals is not None and (
                isinstance(self.calibrate_evals, bool) or not isinstance(self.calibrate_evals, int)
                or self.calibrate_evals < 1):
            raise ProblemDefinitionError(
                f"calibrate_evals = {self.calibrate_evals!r}; expected an int >= 1 or None.")
        if not (isinstance(self.calibrate_safety, float | int) and self.calibrate_safety >= 1):
            raise ProblemDefinitionError(
                f"calibrate_safety = {self.calibrate_safety!r}; expected a number >= 1.")
        if self.workers is not None and (not isinstance(self.workers, int) or self.workers < 1):
            raise ProblemDefinitionError(f"workers = {self.workers!r}; expected an int >= 1.")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ProblemDefinitionError(f"seed = {self.seed!r}; expected an int >= 0.")
        if isinstance(self.start, str) and self.start not in ("olccd", "midpoint"):
            raise ProblemDefinitionError(
                f"start = {self.start!r}; expected 'olccd', 'midpoint', a Result or an array."
            )
        for name in ("frame", "min_frame"):
            value = getattr(self, name)
            if not (isinstance(value, float | int) and 0 < value < 1):
                raise ProblemDefinitionError(f"{name} = {value!r}; expected 0 < {name} < 1.")
        if self.on_failure not in ("warn", "raise"):
            raise ProblemDefinitionError(
                f"on_failure = {self.on_failure!r}; expected 'warn' or 'raise'."
            )
        object.__setattr__(self, "nomad", tuple(self.nomad))

    def rmpc_options(self) -> RMPCOptions:
        """Return the inner controller's options."""
        return RMPCOptions(horizon=self.horizon, solver=self.solver, tube=self.tube,
                           curvature=self.curvature, backoff=self.backoff,
                           compile=self.compile,
                           bryson=self.bryson, lqr_q=self.lqr_q, lqr_r=self.lqr_r,
                           cost_r=self.cost_r)


@dataclass(frozen=True)
class Evaluation:
    """One inner-loop run over the mission.

    ``violation`` is the graded constraint (0 when feasible); ``k_fail`` the first infeasible
    step (n_steps when none); ``reason`` why it failed.
    """

    objective: float
    design_objective: float
    violation: float
    k_fail: int
    reason: str
    x: np.ndarray | None = None
    u: np.ndarray | None = None
    schedule: Schedule | None = None

    @property
    def feasible(self) -> bool:
        """Whether the whole mission was robustly feasible."""
        return self.violation == 0.0


class Evaluator:
    """Runs the inner loop of Alg. 1 for a decision vector z = (p, x_0, u_0).

    Built once per process (CasADi functions, the QP solver); :meth:`evaluate` is pure.
    """

    def __init__(self, problem: Problem, options: RCCDOptions, profile: np.ndarray | None = None
                 ) -> None:
        self.problem = problem
        self.options = options
        F = one_step_map(problem, Integrator(options.integrator, options.substeps))
        self.controller = RobustMPC(problem, options.rmpc_options(), F)
        self.D = np.asarray(problem.d_nominal if profile is None else profile, float)
        n = problem.n_steps
        idx = np.minimum(np.arange(n)[:, None] + np.arange(options.horizon)[None, :], n - 1)
        self._previews = self.D[idx]  # (n_steps, N_p, n_d), held at the last sample
        self.x_lb, self.x_ub = problem.lb("states"), problem.ub("states")
        self.x_range = self.controller.x_range
        self._vertices = None
        if options.verify:
            import itertools
            corners = np.array(list(itertools.product(*zip(problem.w_lb, problem.w_ub,
                                                           strict=True))))
            lo = np.array([s.lb for s in problem.disturbances])
            hi = np.array([s.ub for s in problem.disturbances])
            self._vertices = np.clip(self.D[None] + corners[:, None, :], lo, hi)
            from ccd.analysis.robustness import batch_map
            self._F_vertices = batch_map(F, len(corners))

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Z -> (p, x0, u0)."""
        pr = self.problem
        z = np.asarray(z, float)
        return z[:pr.n_p], z[pr.n_p:pr.n_p + pr.n_x], z[pr.n_p + pr.n_x:]

    def evaluate(self, z: np.ndarray, record: bool = False) -> Evaluation:
        """Run the mission; with ``record`` also return trajectory and schedule."""
        import casadi as ca
        pr, mpc = self.problem, self.controller
        p, x0, u0 = self.split(z)
        obj = float(pr.objective(ca.DM(p), ca.DM(x0)))
        dobj = float(pr.design_objective(ca.DM(p), ca.DM(x0)))
        n = pr.n_steps
        x, u_prev = x0.copy(), u0.copy()
        state = mpc.initial_state(x0, u0, p)
        verify = self._vertices is not None and not record
        if record or verify:
            X = np.empty((n + 1, pr.n_x))
            X[0] = x0
            U = np.empty((n, pr.n_u))
            c = np.empty((n, pr.n_u))
            K = np.empty((n, pr.n_u, pr.n_x))
            x_e = np.empty((n, pr.n_x))
            u_e = np.empty((n, pr.n_u))
        for k in range(n):
            out, state = mpc.step(k, x, u_prev, self._previews[k], p, state)
            if not out.feasible:
                return Evaluation(obj, dobj, (n - k) / n, k, f"step {k}: {out.reason}")
            x_next = mpc.F_step(x, out.u, self.D[k], p)[0].ravel()
            excess = np.max(np.maximum(self.x_lb - x_next, x_next - self.x_ub) / self.x_range)
            if not np.all(np.isfinite(x_next)) or excess > 1e-9:
                worst = int(np.argmax(np.maximum(self.x_lb - x_next, x_next - self.x_ub)))
                excess = excess if np.isfinite(excess) else 1.0
                return Evaluation(obj, dobj, (n - k) / n + float(excess), k,
                                  f"step {k}: nonlinear x_{k + 1} leaves the bounds of "
                                  f"{pr.states[worst].name} by {excess:.3g} of its range")
            if record or verify:
                X[k + 1], U[k], c[k], K[k], x_e[k], u_e[k] = (x_next, out.u, out.c, out.K,
                                                              out.x_e, out.u_e)
            x, u_prev = x_next, out.u
        if verify:
            return self._verify(p, x0, U, Schedule(c=c, K=K, x_e=x_e, u_e=u_e), obj, dobj)
        if record:
            return Evaluation(obj, dobj, 0.0, n, "", X, U, Schedule(c=c, K=K, x_e=x_e, u_e=u_e))
        return Evaluation(obj, dobj, 0.0, n, "")

    def _verify(self, p, x0, U, schedule, obj, dobj) -> Evaluation:
        """Deploy the schedule on the nonlinear plant under the vertices of W."""
        from types import SimpleNamespace

        from ccd.analysis.robustness import rollout_many
        design = SimpleNamespace(p=p, x0=x0, u=U, schedule=schedule)
        xs, _ = rollout_many(self.problem, design, self._vertices, Fm=self._F_vertices)
        excess = np.maximum(self.x_lb - xs[:, 1:], xs[:, 1:] - self.x_ub) / self.x_range
        worst = float(np.max(excess))
        if not np.isfinite(worst) or worst > 0:
            worst = worst if np.isfinite(worst) else 1.0
            return Evaluation(obj, dobj, worst, self.problem.n_steps,
                              f"deployed under a vertex of W, a state leaves its bounds by "
                              f"{worst:.3g} of its range")
        return Evaluation(obj, dobj, 0.0, self.problem.n_steps, "")


def decision_bounds(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of z = (p, x_0, u_0)."""
    lb = np.concatenate([problem.lb("params"), problem.x0_lb, problem.lb("inputs")])
    ub = np.concatenate([problem.ub("params"), problem.x0_ub, problem.ub("inputs")])
    return lb, ub


# ---------------------------------------------------------------------- worker processes
_WORKER: Evaluator | None = None


def _init_worker(problem: Problem, options: RCCDOptions) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    # One BLAS thread per worker: OpenBLAS threads on tiny matrices in several processes
    # oversubscribe the cores (measured: 2 workers ran 5x slower per evaluation).
    import scipy.linalg  # noqa: F401  (load every BLAS first: slycot bundles its own)
    import slycot  # noqa: F401
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)
    _WORKER = Evaluator(problem, options)


def _evaluate_in_worker(z: np.ndarray) -> tuple[float, float, int, str]:
    ev = _WORKER.evaluate(z)
    return ev.design_objective, ev.violation, ev.k_fail, ev.reason


class _Search:
    """NOMAD's blackbox: evaluates blocks, keeps every result, stops cleanly on Ctrl-C."""

    def __init__(self, evaluator: Evaluator, options: RCCDOptions, pool, binary: bool,
                 phase_one: bool = False, bar=None) -> None:
        self.evaluator, self.options, self.pool = evaluator, options, pool
        self.binary, self.phase_one, self.bar = binary, phase_one, bar
        self.history: list[tuple[np.ndarray, float, float, int, str]] = []
        self.interrupted = False
        self.best: tuple[np.ndarray, float] | None = None
        self.best_infeasible: tuple[np.ndarray, float, float, str] | None = None
        self.trace: list[tuple[int, float, float]] = []  # (evaluations, seconds, best J)
        self._t0 = time.perf_counter()

    def __call__(self, block) -> list[bool]:
        points = []
        for i in range(block.size()):
            x = block.get_x(i)
            points.append(np.array([x.get_coord(j) for j in range(x.size())]))
        if self.interrupted:
            for i in range(block.size()):
                block.get_x(i).setBBO(b"inf 1")
            return [False] * block.size()
        try:
            if self.pool is None:
                results = [_evaluate_local(self.evaluator, z) for z in points]
            else:
                results = self.pool.map(_evaluate_in_worker, points)
        except KeyboardInterrupt:
            self.interrupted = True
            for i in range(block.size()):
                block.get_x(i).setBBO(b"inf 1")
            return [False] * block.size()
        for i, (z, (f, h, k_fail, reason)) in enumerate(zip(points, results, strict=True)):
            self.history.append((z, f, h, k_fail, reason))
            if h == 0.0 and (self.best is None or f < self.best[1]):
                self.best = (z, f)
                self.trace.append((len(self.history), time.perf_counter() - self._t0, f))
            if h > 0 and (self.best_infeasible is None or h < self.best_infeasible[2]):
                self.best_infeasible = (z, f, h, reason)
            if self.binary and not self.phase_one:
                out = f"{f} {1.0 if h > 0 else 0.0}"
            else:
                out = f"{f} {h}"
            block.get_x(i).setBBO(out.encode())
        if self.bar is not None:
            self.bar.update(len(points))
            n_feas = sum(1 for r in self.history if r[2] == 0.0)
            best = f"{self.best[1]:.4f}" if self.best else "none"
            self.bar.set_postfix(best=best, feasible=f"{n_feas / len(self.history):.0%}")
        return [True] * len(points)


def _evaluate_local(evaluator: Evaluator, z: np.ndarray) -> tuple[float, float, int, str]:
    ev = evaluator.evaluate(z)
    return ev.design_objective, ev.violation, ev.k_fail, ev.reason


def _nomad(search: _Search, x0: np.ndarray, lb: np.ndarray, ub: np.ndarray, budget: int,
           options: RCCDOptions, phase_one: bool) -> dict:
    import PyNomad
    rng = ub - lb
    fmt = " ".join
    params = [
        f"DIMENSION {x0.size}",
        "BB_OUTPUT_TYPE OBJ " + ("EB" if search.binary and not phase_one else "PB"),
        f"MAX_BB_EVAL {budget}",
        f"BB_MAX_BLOCK_SIZE {options.block_size}",
        f"SEED {options.seed}",
        "DISPLAY_DEGREE 0",
        f"INITIAL_FRAME_SIZE ( {fmt(f'{v:.6g}' for v in options.frame * rng)} )",
        f"MIN_FRAME_SIZE ( {fmt(f'{v:.6g}' for v in options.min_frame * rng)} )",
        # NOMAD's quadratic-model search does not pay on this nonsmooth constraint: without
        # it the default run converges at the minimum frame after 718 evaluations, with it it
        # spends the whole budget, 1.6x longer, for the same J to 4 digits (bench/run.py
        # --only nomad_quad; docs/scenario.md).
        "QUAD_MODEL_SEARCH false",
    ]
    if phase_one:  # the graded search, stopped at its first feasible point
        params.append("STOP_IF_FEASIBLE true")
    params += list(options.nomad)
    PyNomad.resetRandomNumberGenerator()
    PyNomad.setSeed(options.seed)
    return PyNomad.optimize(search, x0.tolist(), lb.tolist(), ub.tolist(), params)


def _start(problem: Problem, options: RCCDOptions) -> tuple[np.ndarray, str]:
    lb, ub = decision_bounds(problem)
    if isinstance(options.start, Result):
        r = options.start
        return np.clip(np.concatenate([r.p, r.x0, r.u0]), lb, ub), f"{r.method} design given"
    if not isinstance(options.start, str):
        z = np.asarray(options.start, float).reshape(-1)
        if z.size != lb.size or not np.all(np.isfinite(z)):
            raise ProblemDefinitionError(
                f"start has {z.size} values; expected {lb.size} finite numbers (p, x0, u0)."
            )
        return np.clip(z, lb, ub), "given decision vector"
    if options.start == "midpoint":
        return 0.5 * (lb + ub), "midpoint of the bounds"
    from ccd.methods.olccd import OLCCDOptions
    from ccd.methods.olccd import run as run_olccd
    ol = run_olccd(problem, OLCCDOptions(integrator=options.integrator,
                                         substeps=options.substeps))
    if not ol.status.ok:
        return 0.5 * (lb + ub), f"midpoint of the bounds (OL CCD failed: {ol.message})"
    z = np.concatenate([ol.p, ol.x0, ol.u0])
    return np.clip(z, lb, ub), f"OL CCD design (J = {ol.objective:.4f})"


def run(problem: Problem, options: RCCDOptions) -> Result:
    """Solve rCCD (see the module docstring), with the back-off calibration if asked."""
    t0 = time.perf_counter()
    result = _search(problem, options)
    if options.calibrate == 0 or not result.status.ok or result.status is Status.INTERRUPTED:
        return result
    return _calibrate(problem, options, result, t0)


def _calibrate(problem: Problem, options: RCCDOptions, result: Result, t0: float) -> Result:
    """Grow the back-offs until the adversarial check passes (``calibrate`` option)."""
    import dataclasses

    from ccd.analysis.robustness import adversarial
    lo, hi = options.rmpc_options().backoff_arrays(problem)
    names = problem.names("states")
    budget = options.calibrate_evals or max(options.max_evals // 2, 1)
    rounds, evals = [], 0
    for rnd in range(options.calibrate + 1):
        evals += int(result.stats.get("evaluations", 0))
        interrupted = result.status is Status.INTERRUPTED  # Ctrl-C: keep it, check nothing
        check = None if interrupted else adversarial(result, problem,
                                                      integrator=options.integrator)
        rounds.append({"round": rnd, "objective": result.objective,
                       "backoff": {n: [float(lo[j]), float(hi[j])] for j, n in enumerate(names)
                                   if lo[j] or hi[j]},
                       "adversarial": None if check is None else check.summary()})
        if check is None or check.worst <= 0 or rnd == options.calibrate:
            break
        log.info("rccd calibration round %d: J = %.6g, adversarial worst %.3g of a range",
                 rnd, result.objective, check.worst)
        for key, excess in check.excess.items():
            name, side = key.rsplit(" ", 1)
            arr = lo if side == "lower" else hi
            arr[names.index(name)] += options.calibrate_safety * min(excess, 1e300)
        backoff = {n: (float(lo[j]), float(hi[j])) for j, n in enumerate(names)
                   if lo[j] or hi[j]}
        with warnings.catch_warnings():  # a failed re-solve is reported below, once
            warnings.simplefilter("ignore", RuntimeWarning)
            nxt = _search(problem, dataclasses.replace(
                options, backoff=backoff, start=result, max_evals=budget, calibrate=0,
                on_failure="warn"), label=f"rccd back-off round {rnd + 1}")
        if not nxt.status.ok:  # keep the last design that the search could hold
            evals += int(nxt.stats.get("evaluations", 0))
            rounds[-1]["next"] = f"re-solve failed: {nxt.message}"
            break
        result = nxt
    last = rounds[-1]["adversarial"]
    passed = last is not None and last["worst"] <= 0
    n_rounds = len(rounds) - 1
    if passed:
        note = f"adversarial check passed after {n_rounds} back-off round(s)"
    elif last is None:
        note = f"interrupted in back-off round {n_rounds}: the adversarial check was not run"
    else:
        note = (f"adversarial check still fails by {last['worst']:.3g} of a range after "
                f"{n_rounds} back-off round(s)")
    if not passed:
        log.warning("rccd: %s", note)
        warnings.warn(f"rccd: {note}", RuntimeWarning, stacklevel=3)
    stats = {**result.stats, "calibration": rounds, "calibration_passed": passed,
             "evaluations_total": evals, "t_total_all_s": time.perf_counter() - t0}
    return dataclasses.replace(result, stats=stats, message=f"{result.message}; {note}")


def _search(problem: Problem, options: RCCDOptions, label: str = "rccd") -> Result:
    """One NOMAD search (with the binary mode's phase one); ``label`` names its progress bar."""
    t0 = time.perf_counter()
    evaluator = Evaluator(problem, options)
    lb, ub = decision_bounds(problem)
    z0, start_note = _start(problem, options)
    workers = options.workers or os.cpu_count() or 1
    pool = None
    if workers > 1:
        method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        pool = mp.get_context(method).Pool(workers, initializer=_init_worker,
                                           initargs=(problem, options))
    bar = None
    if options.progress:
        from tqdm import tqdm
        bar = tqdm(total=options.max_evals, desc=label, unit="eval", leave=True)
    stats: dict = {"start": start_note, "workers": workers, "constraint": options.constraint,
                   "tube": options.tube, "horizon": options.horizon}
    # One BLAS thread in this process too, as in the workers: evaluations are then bitwise
    # identical whichever process runs them (same seed, same result for any `workers`).
    from threadpoolctl import threadpool_limits
    limits = threadpool_limits(1)
    try:
        binary = options.constraint == "binary"
        phase_evals = 0
        if binary:
            # phase one: from the start, minimise the graded violation until it reaches 0
            first = _Search(evaluator, options, pool, binary=True, phase_one=True, bar=bar)
            first_ev = _evaluate_local(evaluator, z0)
            if first_ev[1] > 0:
                _nomad(first, z0, lb, ub, max(options.max_evals // 3, 1), options, True)
                phase_evals = len(first.history)
                if first.best is None:
                    return _finish(problem, options, evaluator, None, first, t0,
                                   {**stats, "phase_one_evals": phase_evals}, bar)
                z0 = first.best[0]
            stats["phase_one_evals"] = phase_evals
        search = _Search(evaluator, options, pool, binary=binary, bar=bar)
        out = _nomad(search, z0, lb, ub, max(options.max_evals - phase_evals, 1), options,
                     False)
        stats.update({"nomad_run_flag": int(out.get("run_flag", -99)),
                      "nomad_stop_reason": str(out.get("stop_reason", ""))})
        return _finish(problem, options, evaluator, out, search, t0, stats, bar)
    finally:
        limits.restore_original_limits()
        if pool is not None:
            pool.terminate()
            pool.join()
        if bar is not None:
            bar.close()


def _finish(problem, options, evaluator, out, search, t0, stats, bar) -> Result:
    history = search.history
    # NOMAD installs its own SIGINT handler and stops with "Ctrl-C" in its stop reason
    if out is not None and "ctrl-c" in str(out.get("stop_reason", "")).lower():
        search.interrupted = True
    n_evals = len(history) + stats.get("phase_one_evals", 0)
    n_feasible = sum(1 for r in history if r[2] == 0.0)
    stats.update({"evaluations": n_evals, "feasible_share": n_feasible / max(len(history), 1),
                  "trace": [list(t) for t in search.trace]})
    if search.best is not None:
        z = search.best[0]
        if search.interrupted:
            status, message = Status.INTERRUPTED, "interrupted: best feasible design so far"
        elif out is not None and (int(out.get("run_flag", -99)) == 1 or "Min frame size"
                                  in str(out.get("stop_reason", ""))):
            status, message = Status.SUCCESS, f"NOMAD: {out.get('stop_reason', 'converged')}"
        else:
            reason = out.get("stop_reason", "budget spent") if out else "budget spent"
            status, message = Status.BUDGET, f"NOMAD: {reason}"
    else:
        z = (search.best_infeasible[0] if search.best_infeasible is not None
             else decision_bounds(problem)[0])
        why = search.best_infeasible[3] if search.best_infeasible else "no evaluation"
        status = Status.INTERRUPTED if search.interrupted else Status.INFEASIBLE
        message = f"no robustly feasible design found; closest: {why}"
    ev = evaluator.evaluate(z, record=True)
    p, x0, u0 = evaluator.split(z)
    n = problem.n_steps
    if ev.x is None:  # infeasible best: keep what the design run reached
        x = np.full((n + 1, problem.n_x), np.nan)
        x[0] = x0
        u = np.full((n, problem.n_u), np.nan)
        schedule = None
    else:
        x, u, schedule = ev.x, ev.u, ev.schedule
    stats["t_total_s"] = time.perf_counter() - t0
    result = Result(
        method="rccd", status=status, message=message, objective=ev.objective, p=p, x0=x0,
        u0=u0, t=problem.t, x=x, u=u, d=np.array(evaluator.D),
        problem=ProblemSummary.from_problem(problem, dict(problem.build_options)),
        schedule=schedule, stats=stats, provenance=provenance(),
    )
    log.info("rccd: %s, objective %.6g, %d evaluations in %.1f s", message, ev.objective,
             n_evals, stats["t_total_s"])
    return finish(result, options.on_failure, "rccd")


register_method("rccd", run, RCCDOptions)
