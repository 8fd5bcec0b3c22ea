"""Sweeps: one run per point of a grid of problem overrides and method options, in parallel.

``ccd.sweep("dual_tank", "rccd", grid={"w_scale": [0.5, 1, 2], "controller.horizon": [5, 10]},
out="sweep")`` runs the cartesian product of the grid, one run per point, on an executor of
``ccd.parallel`` (local processes by default, Dask with ``executor=`` or ``scheduler=``). A grid
key is a problem override when it is a parameter of the problem's factory
(``problem.NAME`` forces it) and a method option otherwise (plain, aliased or dotted names, as
``ccd.solve`` takes them). ``variants`` adds an axis of named method-and-options bundles (a
paper configuration beside a certified one, OL CCD beside rCCD).

What runs where. The client validates every point (its problem is built, its options
checked) before any work, and sends each worker the point's problem recipe (spec and
overrides: ``ccd.parallel.ProblemRecipe``), method and options. The worker solves, certifies
the design on ``draws`` robustness draws (``ccd.robustness``, seed ``seed``) and sends the
:class:`~ccd.result.Result` back. The client saves it as ``OUT/<point>.h5`` (workers need no
shared disk) and, after each run, writes the index ``OUT/sweep.json`` whole or not at all:

- ``format`` ``"ccd-sweep"``, ``version`` 1, ``problem``, ``source``, ``method``, ``variants``,
  ``overrides``, ``options``, ``draws``, ``seed`` (the settings; a resumed sweep must have
  the same ones) and ``grid`` (the keys, their kind and values);
- ``runs``: one entry per point: ``name``, ``point`` (key -> value, ``variant``), ``status``
  (``"done"``, ``"failed"``, ``"interrupted"``, ``"pending"``), ``result_status`` (the run's:
  ``"success"``, ``"budget"``, ``"infeasible"``), ``objective``, ``message``, ``file``,
  ``certificate`` (``n``, ``violating``, ``share_violating``, ``worst``, ``most_failing``),
  ``worker`` (``pid``, ``host``, a Dask worker's ``address``), ``times`` (``submitted``,
  ``started``, ``finished`` in UTC, ``run_s`` on the worker), ``error`` of a failed run,
  ``warnings`` the run raised.

A run that fails (an exception, a worker killed more often than the executor retries) is
recorded with its error and the sweep goes on. Ctrl-C or SIGTERM stops the sweep: the runs
done are kept, the others are run by the next call with the same ``out`` (resumable: a point
whose design is in ``out`` is skipped). ``OUT/sweep.png`` draws the objective and the
certificate's failures against the swept values (``ccd.plot``'s helpers).

The parts: ``ccd/sweep_spec.py`` (the grid, the variants, :func:`point_name`),
``ccd/sweep_index.py`` (``sweep.json``: format, entries, resuming), ``ccd/sweep_tasks.py``
(the worker's task and the loop over the runs) and ``ccd/sweep_report.py``
(:class:`SweepResult`, the figure); this module checks everything and runs the sweep.
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Mapping
from pathlib import Path

from ccd.errors import CCDError, ProblemDefinitionError
from ccd.sweep_index import (
    FIGURE,
    INDEX,
    SWEEP_FORMAT,
    SWEEP_VERSION,
    _json,
    _recovered,
    _resume,
)
from ccd.sweep_report import SweepResult, _figure
from ccd.sweep_spec import RUN_OWNED, _grid, _variants, point_name
from ccd.sweep_tasks import _loop

__all__ = ["sweep", "SweepResult", "point_name", "SWEEP_FORMAT", "SWEEP_VERSION", "INDEX",
           "FIGURE"]


# ------------------------------------------------------------------ the sweep
def sweep(problem, method: str = "rccd", grid: Mapping | None = None,
          options: Mapping | None = None, out: str | os.PathLike = "sweep", *,
          overrides: Mapping | None = None, variants: Mapping | None = None,
          name: str | None = None, executor=None, workers: int | None = None,
          scheduler: str | None = None, draws: int = 1000, seed: int = 0,
          progress: bool = True) -> SweepResult:
    """Run a method over the cartesian product of a grid, one run per point (module docs).

    Parameters
    ----------
    problem : str or Problem
        A problem spec (``"dual_tank"``, ``"plant.py:make"``), or a problem built by
        ``ccd.problems.get`` (its ``source`` and ``build_options`` are used).
    method : str
        The method of every run (``"rccd"``, ``"olccd"``), unless ``variants`` name theirs.
    grid : mapping KEY -> list of values
        Problem overrides (factory parameters; ``problem.NAME`` forces one) and method
        options (``"controller.horizon"``, ``"max_evals"``).
    options : mapping, optional
        Method options common to every run (``RUN_OWNED`` options are the sweep's).
    out : path-like
        The sweep's folder: a design per point, ``sweep.json``, ``sweep.png``.
    overrides : mapping, optional
        Problem overrides common to every run.
    variants : mapping LABEL -> mapping, optional
        An extra axis: each variant's ``method`` (default ``method``) and options.
    name : str, optional
        A ``str.format`` template naming each point's file (:func:`point_name`).
    executor : None, str, Executor, concurrent.futures.Executor or distributed.Client
        Where the runs go (``ccd.parallel``): None (``workers`` local processes, one per
        run), ``"dask"`` (a LocalCluster), an executor of the caller's (left open).
    workers : int, optional
        Local processes (default: the cores), or the LocalCluster's size with ``"dask"``.
        1 runs the sweep in this process.
    scheduler : str, optional
        A Dask scheduler's address ``"tcp://HOST:PORT"`` (instead of ``executor``).
    draws : int
        Robustness draws certifying each design on its worker (0: none).
    seed : int
        Seed of those draws.
    progress : bool
        A progress bar over the runs (``ccd.progress``).

    Returns
    -------
    SweepResult

    Raises
    ------
    ProblemDefinitionError, UnknownNameError
        For anything malformed, before any run: the grid, a point's override or option
        (naming the point), ``out``, the executor.
    """
    from ccd import problems, signals
    from ccd import progress as progress_bars
    from ccd.methods import make_options
    from ccd.options import check_number
    from ccd.parallel import check_executor, opened, recipe_of
    from ccd.result import check_writable, write_text_atomic
    # -- everything checked before any work
    base_overrides = dict(overrides or {})
    if isinstance(problem, str):
        spec = problem
    elif getattr(problem, "source", ""):
        spec = problem.source
        base_overrides = {**dict(problem.build_options), **base_overrides}
    else:
        raise ProblemDefinitionError(
            f"problem = {problem!r}; expected a problem spec (a name, 'FILE.py:make') or a "
            "problem built by ccd.problems.get (with a source).")
    if executor is not None and scheduler is not None:
        raise ProblemDefinitionError(f"executor = {executor!r} and scheduler = {scheduler!r};"
                                     " give one of them.")
    choice = scheduler if scheduler is not None else executor
    check_executor(choice, "scheduler" if scheduler is not None else "executor",
                   workers=workers)
    draws = check_number("draws", draws, int, lo=0, hi=100_000)
    seed = check_number("seed", seed, int, lo=0, hi=2**63 - 1)
    common = dict(options or {})
    for key in common:
        if key in RUN_OWNED:
            raise ProblemDefinitionError(
                f"option {key} belongs to the sweep, not to its runs (each run is one task "
                "and evaluates serially); expected workers=, executor= or scheduler= of "
                "ccd.sweep.")
    kinds = _variants(method, variants)
    methods = {label: m for label, (m, _) in kinds.items()}
    for label, (m, opts) in kinds.items():
        for key in opts:
            if key in RUN_OWNED:
                raise ProblemDefinitionError(
                    f"variant {label!r}: option {key} belongs to the sweep, not to its runs.")
        make_options(m)  # an unknown method
    axes = _grid(grid, spec, methods)
    for key, kind, _ in axes:
        if kind == "option" and key in common:
            raise ProblemDefinitionError(f"option {key} is in the grid and in options; give "
                                         "it once.")
        if kind == "problem" and key in base_overrides:
            raise ProblemDefinitionError(f"override {key} is in the grid and in overrides; "
                                         "give it once.")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ProblemDefinitionError(f"out = {str(out)!r} is a file; expected a folder.")
    check_writable(out / INDEX, "out")
    # -- every point: its problem built, its options checked
    points = []
    combos = list(itertools.product(*[values for _, _, values in axes]))
    for combo in combos:
        for label, (m, vopts) in kinds.items():
            point = {key: v for (key, _, _), v in zip(axes, combo, strict=True)}
            if label:
                point = {"variant": label, **point}
            pname = point_name(point, name)
            pover = {**base_overrides, **{k: v for (k, kind, _), v in
                                          zip(axes, combo, strict=True) if kind == "problem"}}
            popts = {**vopts, **common, **{k: v for (k, kind, _), v in
                                           zip(axes, combo, strict=True) if kind == "option"}}
            try:
                built = problems.get(spec, **pover)
                defaults = make_options(m)
                if hasattr(defaults, "workers"):
                    popts["workers"] = 1
                if hasattr(defaults, "progress"):
                    popts["progress"] = False
                checked = make_options(m, **popts)
                if hasattr(checked, "check_problem"):
                    checked.check_problem(built)
            except CCDError as exc:
                raise type(exc)(f"sweep point {pname!r}: {exc}") from exc
            points.append({"name": pname, "point": point, "method": m, "options": popts,
                           "problem": built, "module": type(defaults).__module__})
    names = [p["name"] for p in points]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ProblemDefinitionError(f"two points are both named {dup!r}; expected a name "
                                     "template that tells them apart (name=...).")
    header = {"format": SWEEP_FORMAT, "version": SWEEP_VERSION, "problem": spec,
              "source": points[0]["problem"].source, "method": method,
              "variants": _json({k: {"method": m, **o} for k, (m, o) in kinds.items() if k}),
              "overrides": _json(base_overrides), "options": _json(common), "draws": draws,
              "seed": seed}
    runs = _resume(out, header)
    entries = []
    for p in points:
        old = runs.get(p["name"])
        entry = old if old is not None else {"name": p["name"], "point": _json(p["point"]),
                                             "status": "pending"}
        if entry["status"] != "done" or not (out / str(entry.get("file", ""))).is_file():
            entry = _recovered(out, p, entry)
        entries.append(entry)
    index = {**header, "grid": [{"key": k, "kind": kind, "values": _json(v)}
                                for k, kind, v in axes], "runs": entries}

    def write() -> None:
        write_text_atomic(out / INDEX, json.dumps(index, indent=1) + "\n")
    write()
    todo = [(p, e) for p, e in zip(points, entries, strict=True) if e["status"] != "done"]
    bar = progress_bars.bar(len(points), "sweep", "run", disable=not progress)
    bar.update(len(points) - len(todo))
    stopped = None
    try:
        if todo:
            with opened(choice, workers=workers) as ex:
                stopped = _loop(ex, todo, draws, seed, out, write, bar, recipe_of, signals)
    finally:
        bar.close()
        for e in entries:
            if e["status"] == "running":
                e["status"] = "interrupted"
        write()
    figure = _figure(out / FIGURE, axes, entries, draws) if any(
        e["status"] == "done" for e in entries) else None
    return SweepResult(out=out, index=out / INDEX, figure=figure, runs=entries,
                       interrupted=stopped)
