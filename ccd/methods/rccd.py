"""Robust control co-design (rCCD, Nash, Pangborn, Jain, Alg. 1).

An outer search (NOMAD by default, ``ccd.search``) over the decision vector z = (p, x_0, u_0)
inside its bounds minimises J(p, x_0) (plus the problem's tie-break). One evaluation is the
inner loop (``ccd.methods.evaluation``): at every mission step the inner controller (the robust
MPC by default, ``ccd.control``) gives the input, the nonlinear plant moves, and the state must
stay inside its bounds. The method owns the block loop, the process pool, Ctrl-C, the trace,
the best design so far and the result (``ccd.methods.blackbox``).

Constraint handed to the search:

- ``constraint="binary"`` (the paper): h = 0 when the whole mission is feasible, else 1, under
  an extreme barrier (infeasible points are discarded). It needs a feasible start, found by a
  phase one (the graded search below, stopped at its first feasible point).
- ``constraint="graded"`` (default): h = share of the mission not completed
  ((n_t - k_fail)/n_t, 0 when feasible) plus the scaled state violation of x_{k+1} when that
  was the cause, under a progressive barrier: the search may start from the OL CCD design,
  which is infeasible for the robust problem, and trade feasibility progress for objective.

This module holds the options (:class:`RCCDOptions`) and the run (:func:`run`: the checkpoint
journal, the executor, the signals); one search is in ``ccd.methods.rccd_search`` and the
back-off calibration in ``ccd.methods.rccd_calibration``.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import logging
import os
import time
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from ccd import signals
from ccd.control.protocol import CONTROLLERS, ControllerOptions
from ccd.control.rmpc import RMPCOptions, resolve_compile
from ccd.control.rmpc_options import resolve_tube_kernel
from ccd.errors import ProblemDefinitionError, unknown_name
from ccd.methods import finish, register_method
from ccd.methods.evaluation import decision_bounds
from ccd.methods.rccd_calibration import _calibrate
from ccd.methods.rccd_search import (  # noqa: F401 (_finish, _minimize, _start: one search)
    _EXECUTORS,
    _JOURNALS,
    _finish,
    _minimize,
    _search,
    _start,
)
from ccd.model.plant import Discretisation
from ccd.model.problem import Problem
from ccd.options import Options, as_dict, option
from ccd.result import Result, Status
from ccd.search import SEARCHES, SearchOptions
from ccd.search.nomad import NomadOptions

log = logging.getLogger("ccd")

MAX_WORKERS = 256  # processes: more than any machine here has cores (a typo guard: 10**6 forks)

__all__ = ["RCCDOptions", "run"]


@dataclass(frozen=True)
class RCCDOptions(Options):
    """Options of ``ccd.solve(problem, method="rccd")``.

    Parameters
    ----------
    controller : ControllerOptions
        The inner controller and its options (default: the robust MPC, ``RMPCOptions``;
        ``controller="name"`` picks another registered one). Dotted names reach its fields:
        ``controller.horizon=12``; the flat names ``horizon``, ``tube``, ``solver``,
        ``bryson``, ``lqr_q``, ``lqr_r``, ``cost_r``, ``curvature``, ``backoff``, ``compile``,
        ``tube_kernel``, ``check_tol``, ``linearization``, ``output_cost`` are aliases.
    search : SearchOptions
        The outer search and its options (default NOMAD, ``NomadOptions``): ``search.max_evals``
        (aliases ``max_evals``), ``search.seed`` (``seed``), ``search.block_size``
        (``block_size``), ``search.frame``, ``search.min_frame``, ``search.params``
        (``nomad``).
    discretisation : Discretisation
        The plant's one-step map: ``discretisation.method`` (``integrator``: "rk4" or
        "cvodes"), ``discretisation.substeps`` (``substeps``).
    constraint : {"graded", "binary"}
        Constraint handed to the search (module docstring).
    workers : int, optional
        Processes evaluating blocks (default: the machine's cores); with ``executor="dask"``
        the size of the LocalCluster.
    executor : None, str, concurrent.futures.Executor or dask.distributed.Client
        Where the blocks are evaluated (``ccd.parallel``, docs/scaling.md): None or
        ``"local"`` (``workers`` local processes, the default), ``"dask"`` (a LocalCluster
        started for the run), a scheduler address ``"tcp://HOST:PORT"`` (its workers; the
        CLI's ``--scheduler``), or an executor of the caller's (left open). Each worker builds
        its evaluator once; a seed gives the same design on any executor.
    start : {"olccd", "midpoint"}, Result or array
        Starting design: the OL CCD design (default, solved first), the middle of the bounds,
        a Result (its p, x0, u0) or a decision vector z = (p, x0, u0).
    verify : bool
        After a robustly feasible design run, also deploy its schedule on the nonlinear plant
        under the 2^n_d constant vertices of W; a state leaving its bounds there counts as
        infeasible (graded by the violation; docs/robust-mpc.md).
    calibrate : int, optional
        Rounds of the back-off calibration (default None: 3 with ``tube="mission"``, 0
        otherwise; the effective value is in ``stats["options"]``). After the search, every
        bound an adversarial sequence (:func:`ccd.adversarial`) leaves gets a back-off of
        ``calibrate_safety`` times that excess, and the search is re-run from the design with
        ``calibrate_evals`` evaluations, until the check passes or the rounds are spent. Needs
        a controller with a ``backoff`` option (the robust MPC).
    calibrate_evals : int, optional
        Budget of each calibration re-solve (default half of ``search.max_evals``).
    calibrate_safety : float
        Factor (>= 1) on the measured excess when it is added to the back-off.
    progress : bool
        Show progress with the best objective and the feasible share: a tqdm bar on a
        terminal, one line per tenth of the budget (or every 10 s) in a log
        (``ccd.progress``).
    on_failure : {"warn", "raise"}
        No feasible design found: return the result with its status and warn, or raise.
    checkpoint : str, optional
        File to write the search state to (every evaluation, in order; JSON, written whole
        or not at all every ``checkpoint_every`` evaluations and when the run stops for any
        reason; ``ccd.checkpoint``). An existing file is refused unless it is also
        ``resume``'s.
    checkpoint_every : int
        Evaluations between two writes of the checkpoint.
    resume : str, optional
        A checkpoint of an earlier run of the same problem and options (the budgets, workers
        and progress may differ): its evaluations are replayed, not evaluated again, and the
        run continues to the result an uninterrupted run gives for the same seed. Unless
        ``checkpoint`` names another file, the run goes on checkpointing into this one.
    """

    controller: ControllerOptions = option(default_factory=RMPCOptions)
    search: SearchOptions = option(default_factory=NomadOptions)
    discretisation: Discretisation = option(default_factory=Discretisation)
    constraint: Literal["graded", "binary"] = "graded"
    workers: int | None = option(None, lo=1, hi=MAX_WORKERS)
    executor: Any = None
    start: Any = "olccd"
    verify: bool = False
    calibrate: int | None = option(None, lo=0)
    calibrate_evals: int | None = option(None, lo=1)
    calibrate_safety: float = option(1.25, lo=1.0)
    progress: bool = False
    on_failure: Literal["warn", "raise"] = "warn"
    checkpoint: str | os.PathLike | None = None
    checkpoint_every: int = option(50, lo=1)
    resume: str | os.PathLike | None = None

    PARTS: ClassVar[dict] = {"controller": CONTROLLERS, "search": SEARCHES}
    ALIASES: ClassVar[dict[str, str]] = {
        **{name: f"controller.{name}" for name in (
            "horizon", "tube", "solver", "bryson", "lqr_q", "lqr_r", "cost_r", "curvature",
            "backoff", "compile", "tube_kernel", "check_tol", "linearization", "output_cost")},
        "max_evals": "search.max_evals", "seed": "search.seed",
        "block_size": "search.block_size", "frame": "search.frame",
        "min_frame": "search.min_frame", "nomad": "search.params",
        "integrator": "discretisation.method", "substeps": "discretisation.substeps"}

    def check(self) -> None:
        """Start, the calibration's need for a back-off option, the checkpoint's paths."""
        from ccd.parallel import check_executor
        kind = check_executor(self.executor, "option executor")
        if self.workers is not None and kind not in ("local", "dask"):
            raise ProblemDefinitionError(
                f"option workers = {self.workers} with option executor = "
                f"{self.executor!r}: the executor's own workers evaluate; give one of them.")
        if isinstance(self.start, str) and self.start not in ("olccd", "midpoint"):
            close = difflib.get_close_matches(self.start, ["olccd", "midpoint"], n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ProblemDefinitionError(
                f"option start = {self.start!r}; expected 'olccd', 'midpoint', a Result or an "
                f"array.{hint}")
        if isinstance(self.start, bool) or not isinstance(
                self.start, str | Result | list | tuple | np.ndarray):
            raise ProblemDefinitionError(
                f"option start = {self.start!r}; expected 'olccd', 'midpoint', a Result or an "
                "array.")
        if self.constraint == "binary" and self.search.max_evals < 3:
            raise ProblemDefinitionError(
                f"option search.max_evals = {self.search.max_evals} with constraint = "
                "'binary'; expected an int >= 3 (the start's check, a phase one and the "
                "search each take one evaluation at least).")
        for name in ("checkpoint", "resume"):  # paths kept as strings (JSON, messages)
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, os.fspath(value))
                if not getattr(self, name):
                    raise ProblemDefinitionError(f"option {name} = ''; expected a file name.")
        if self.calibrate and not hasattr(self.controller, "backoff"):
            raise ProblemDefinitionError(
                f"option calibrate = {self.calibrate}; the controller "
                f"{CONTROLLERS.name_of(self.controller)!r} has no backoff option to calibrate.")

    def check_problem(self, problem: Problem) -> None:
        """Check what needs the problem, before any work (``ccd.solve`` calls it).

        The horizon is at most the mission (a longer one only builds larger rows: 500 steps
        on a 100-step mission grew past 11 GB), every weight and back-off names a signal of
        its group, a start vector or Result has the problem's sizes, and the checkpoint's
        files can be written and read.
        """
        c, label = self.controller, "option controller."
        horizon = getattr(c, "horizon", None)
        if isinstance(horizon, int) and horizon > problem.n_steps:
            raise ProblemDefinitionError(
                f"{label}horizon = {horizon}; expected an int <= n_steps = {problem.n_steps} "
                f"of problem {problem.name!r} (the horizon cannot exceed the mission).")
        for name, group in (("lqr_q", "states"), ("lqr_r", "inputs"), ("cost_r", "inputs"),
                            ("backoff", "states")):
            names = problem.names(group)
            for key in dict(getattr(c, name, None) or {}):
                if key not in names:
                    raise unknown_name(f"{group[:-1]} in option controller.{name}:", key, names)
        if hasattr(c, "check_problem"):
            c.check_problem(problem)
        lb, _ = decision_bounds(problem)
        if isinstance(self.start, Result):
            self.start.check_fits(problem, "start")
        elif not isinstance(self.start, str):
            try:
                z = np.asarray(self.start, float).reshape(-1)
            except (TypeError, ValueError):
                z = np.full(0, np.nan)
            if z.size != lb.size or not np.all(np.isfinite(z)):
                raise ProblemDefinitionError(
                    f"option start has {z.size} values; expected {lb.size} finite numbers "
                    "(p, x0, u0).")
        from ccd.result import check_writable
        target = self.checkpoint or self.resume
        if self.resume is not None and not os.path.isfile(self.resume):
            from ccd.errors import MissingFileError
            raise MissingFileError(f"option resume = {self.resume!r}: no such checkpoint file.")
        if self.checkpoint is not None and os.path.exists(self.checkpoint) and (
                self.resume is None or not os.path.samefile(self.checkpoint, self.resume)):
            raise ProblemDefinitionError(
                f"option checkpoint = {self.checkpoint!r} exists; pass resume = "
                f"{self.checkpoint!r} to continue that run, or remove the file.")
        if target is not None:
            check_writable(target, "option checkpoint")

    @property
    def calibrate_rounds(self) -> int:
        """The effective ``calibrate``: 3 with the mission tube, 0 otherwise, unless given."""
        if self.calibrate is not None:
            return self.calibrate
        return 3 if getattr(self.controller, "tube", "horizon") == "mission" else 0

    def effective(self) -> dict:
        """Return the options as run (defaults that depend on others or the machine resolved)."""
        out = as_dict(self)
        out["calibrate"] = self.calibrate_rounds
        if "compile" in out["controller"]:
            out["controller"]["compile"] = resolve_compile(self.controller.compile)
        if "tube_kernel" in out["controller"]:
            out["controller"]["tube_kernel"] = resolve_tube_kernel(self.controller)
        if not isinstance(self.start, str):
            out["start"] = (f"{self.start.method} result" if isinstance(self.start, Result)
                            else "decision vector")
        if self.executor is not None and not isinstance(self.executor, str):
            out["executor"] = type(self.executor).__name__
        return out

    def for_workers(self) -> RCCDOptions:
        """Return what a worker's evaluator needs of these options (``ccd.parallel``).

        No start, executor, checkpoint or progress, and ``compile`` and ``tube_kernel``
        resolved here, so that every worker evaluates as this process does (a worker that
        cannot have the margin kernel this process has raises, rather than compute other bits).
        """
        controller = self.controller
        if hasattr(controller, "compile"):
            controller = dataclasses.replace(controller,
                                             compile=resolve_compile(controller.compile))
        if hasattr(controller, "tube_kernel"):
            controller = dataclasses.replace(controller,
                                             tube_kernel=resolve_tube_kernel(controller))
        return dataclasses.replace(self, controller=controller, start="midpoint",
                                   executor=None, workers=None, checkpoint=None, resume=None,
                                   progress=False)


def run(problem: Problem, options: RCCDOptions) -> Result:
    """Solve rCCD (see the module docstring), with the back-off calibration if asked.

    SIGINT and SIGTERM stop the run at its next safe point with the best design so far,
    status ``interrupted`` (``ccd.signals``); with ``checkpoint`` the evaluations are written
    as they come, and ``resume`` replays an earlier run's (``ccd.checkpoint``).
    """
    t0 = time.perf_counter()
    options.check_problem(problem)
    journal = _journal(problem, options)
    executor = _open_executor(options)  # before any work: a bad address fails at once
    _JOURNALS.append(journal)
    _EXECUTORS.append(executor)
    try:
        with signals.handled():
            result = _search(problem, options)
            if options.calibrate_rounds and result.status.ok \
                    and result.status is not Status.INTERRUPTED:
                result = _calibrate(problem, options, result, t0, _search)
            stopped_by = signals.requested()
    finally:
        _JOURNALS.pop()
        _EXECUTORS.pop()
        if executor is not None:
            executor.close()
        if journal is not None:
            journal.flush()
    extra = {}
    if result.status is Status.INTERRUPTED and stopped_by:
        extra["interrupted_by"] = stopped_by
    if journal is not None:
        extra["checkpoint"] = {
            "file": None if journal.path is None else str(journal.path),
            "resumed_from": options.resume,
            "replayed": sum(s.replayed for s in journal.segments),
            "evaluations": sum(len(s.entries()) for s in journal.segments)}
    if extra:
        result = dataclasses.replace(result, stats={**result.stats, **extra})
    return finish(result, options.on_failure, "rccd")


def _open_executor(options: RCCDOptions):
    """Return the run's executor (None: local processes per search, as built in _search)."""
    if options.executor is None or options.executor == "local":
        return None
    from ccd.parallel import open_executor
    workers = options.workers if options.executor == "dask" else None
    return open_executor(options.executor, workers=workers)


def _journal(problem: Problem, options: RCCDOptions):
    """Return the run's checkpoint journal (None without ``checkpoint`` or ``resume``)."""
    if options.checkpoint is None and options.resume is None:
        return None
    from ccd.checkpoint import IGNORED_OPTIONS, Journal, problem_digest, search_options
    compared = {k: v for k, v in search_options(options.effective()).items()
                if k not in (*IGNORED_OPTIONS, "controller.compile", "executor")}
    header = {"problem": problem.name, "problem_digest": problem_digest(problem),
              "options": json.loads(json.dumps(compared, default=str))}
    replay = Journal.read(options.resume, header) if options.resume is not None else None
    return Journal(options.checkpoint or options.resume, options.checkpoint_every, header,
                   replay)


register_method("rccd", run, RCCDOptions)
