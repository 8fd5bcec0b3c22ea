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
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import inspect
import itertools
import json
import math
import os
import re
import threading
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ccd.errors import CCDError, ProblemDefinitionError, UnknownNameError

__all__ = ["sweep", "SweepResult", "point_name", "SWEEP_FORMAT", "SWEEP_VERSION", "INDEX",
           "FIGURE"]

SWEEP_FORMAT = "ccd-sweep"
SWEEP_VERSION = 1
INDEX = "sweep.json"
FIGURE = "sweep.png"
# options that belong to the sweep, not to a run (each run is one task and evaluates serially)
RUN_OWNED = ("workers", "executor", "checkpoint", "resume", "progress")
_WAIT_S = 0.5
_RUN_LOCK = threading.Lock()  # one run at a time per worker process (NOMAD is not re-entrant)
_NAME_OK = re.compile(r"[^A-Za-z0-9._=+-]")


@dataclass(frozen=True)
class SweepResult:
    """What :func:`sweep` did.

    Attributes
    ----------
    out : Path
        The sweep's folder.
    index : Path
        ``out/sweep.json``.
    figure : Path or None
        ``out/sweep.png`` (None when no run is done).
    runs : list of dict
        The index's entries, in grid order (module docstring).
    interrupted : str or None
        The signal that stopped the sweep.
    """

    out: Path
    index: Path
    figure: Path | None
    runs: list
    interrupted: str | None = None

    def count(self, status: str) -> int:
        """Return the number of runs with this status (``"done"``, ``"failed"``, ...)."""
        return sum(1 for r in self.runs if r["status"] == status)

    @property
    def complete(self) -> bool:
        """Whether every point is done."""
        return all(r["status"] == "done" for r in self.runs)

    def load(self, name: str):
        """Return the saved design of the run ``name``."""
        from ccd.result import load
        entry = next((r for r in self.runs if r["name"] == name), None)
        if entry is None or not entry.get("file"):
            raise UnknownNameError(f"sweep run {name!r} has no design; runs with one: "
                                   f"{[r['name'] for r in self.runs if r.get('file')]}.")
        return load(self.out / entry["file"])

    def text(self) -> str:
        """Return one line per run: its point, status, objective, certificate and worker."""
        lines = []
        width = max([len(r["name"]) for r in self.runs] + [5])
        for r in self.runs:
            line = f"{r['name']:{width}s}  {r['status']:11s}"
            if r["status"] == "done":
                line += f" {r.get('result_status', ''):10s} J = {r.get('objective', math.nan):.6g}"
                cert = r.get("certificate")
                if cert:
                    line += f", {cert['violating']}/{cert['n']} draws violate"
                w = r.get("worker") or {}
                if w:
                    line += f"  [{w.get('host', '?')} pid {w.get('pid', '?')}, " \
                            f"{r.get('times', {}).get('run_s', math.nan):.1f} s]"
            elif r.get("error"):
                line += f" {r['error']}"
            lines.append(line)
        return "\n".join(lines)


# ------------------------------------------------------------------ points
def _fmt(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return format(value, ".12g")
    if isinstance(value, str):
        return value
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def point_name(point: Mapping[str, Any], template: str | None = None) -> str:
    """Return the file stem of a point: ``KEY=VALUE`` pairs joined by ``__`` (or ``template``).

    ``template`` is a ``str.format`` text over the point's values (dots in keys become
    underscores: ``"w{w_scale:g}_N{controller_horizon}"``; ``{variant}`` for the variant).
    Characters other than letters, digits and ``._=+-`` become ``_``.
    """
    if template is not None:
        values = {str(k).replace(".", "_"): v for k, v in point.items()}
        try:
            text = template.format(**values)
        except (KeyError, IndexError, ValueError) as exc:
            raise ProblemDefinitionError(
                f"name = {template!r} does not format the point {dict(point)} "
                f"({type(exc).__name__}: {exc}); expected fields among {sorted(values)}."
            ) from None
    else:
        parts = [_fmt(point["variant"])] if "variant" in point else []
        parts += [f"{k}={_fmt(v)}" for k, v in point.items() if k != "variant"]
        text = "__".join(parts) or "run"
    text = _NAME_OK.sub("_", text).strip(".") or "run"
    return text[:200]


def _factory_params(spec: str) -> tuple[set[str], bool]:
    from ccd import problems
    _, factory, _ = problems.resolve(spec)
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return set(), True
    return set(params), any(p.kind is p.VAR_KEYWORD for p in params.values())


def _is_option(method: str, key: str, value) -> bool:
    from ccd.methods import make_options
    try:
        make_options(method, **{key: value})
    except UnknownNameError:
        return False
    except CCDError:  # a known option with a value it refuses: checked per point below
        return True
    return True


def _grid(grid, spec: str, methods: dict[str, str]) -> list[tuple[str, str, list]]:
    """Return (key, kind "problem"/"option", values) per grid key, checked."""
    if grid is None:
        grid = {}
    if not isinstance(grid, Mapping):
        raise ProblemDefinitionError(f"grid = {grid!r}; expected a mapping KEY -> values.")
    params, accepts_any = _factory_params(spec)
    out = []
    for key, values in grid.items():
        if not isinstance(key, str) or not key:
            raise ProblemDefinitionError(f"grid key {key!r}; expected a name.")
        if isinstance(values, str | bytes) or not isinstance(values, Sequence):
            raise ProblemDefinitionError(
                f"grid {key} = {values!r}; expected a list of values (e.g. [0.5, 1, 2]).")
        values = list(values)
        if not values:
            raise ProblemDefinitionError(f"grid {key} = []; expected one value at least.")
        shown = [json.dumps(v, sort_keys=True, default=repr) for v in values]
        if len(set(shown)) != len(shown):
            raise ProblemDefinitionError(f"grid {key} = {values!r} repeats a value; expected "
                                         "each value once.")
        if key.startswith("problem."):
            name = key[len("problem."):]
            if name not in params and not accepts_any:
                raise ProblemDefinitionError(
                    f"grid key {key!r}: problem {spec!r} has no override {name!r}; expected "
                    f"one of {sorted(params)}.")
            out.append((name, "problem", values))
            continue
        as_option = {m: _is_option(m, key, values[0]) for m in set(methods.values())}
        is_param = key in params
        if is_param and any(as_option.values()):
            raise ProblemDefinitionError(
                f"grid key {key!r} is both an override of problem {spec!r} and an option of "
                f"{sorted(m for m, v in as_option.items() if v)}; write 'problem.{key}' for "
                "the override.")
        if is_param or (accepts_any and not any(as_option.values())):
            out.append((key, "problem", values))
            continue
        missing = sorted(m for m, v in as_option.items() if not v)
        if missing:
            raise UnknownNameError(
                f"grid key {key!r} is neither an override of problem {spec!r} (expected one "
                f"of {sorted(params)}) nor an option of method {', '.join(missing)}.")
        if key in RUN_OWNED:
            raise ProblemDefinitionError(
                f"grid key {key!r} belongs to the sweep, not to a run; expected a problem "
                "override or a method option.")
        out.append((key, "option", values))
    names = [k for k, _, _ in out]
    if len(set(names)) != len(names):
        raise ProblemDefinitionError(f"grid names the override or option of {names} twice; "
                                     "expected each once.")
    return out


def _variants(method: str, variants) -> dict[str, tuple[str, dict]]:
    """Label -> (method, options); one unnamed variant (label "") without ``variants``."""
    if variants is None:
        return {"": (method, {})}
    if not isinstance(variants, Mapping) or not variants:
        raise ProblemDefinitionError(
            f"variants = {variants!r}; expected a mapping LABEL -> {{'method': ..., options}}.")
    out = {}
    for label, spec in variants.items():
        if not isinstance(label, str) or not label or _NAME_OK.search(label):
            raise ProblemDefinitionError(
                f"variant label {label!r}; expected letters, digits and ._=+- only.")
        if not isinstance(spec, Mapping):
            raise ProblemDefinitionError(
                f"variant {label!r} = {spec!r}; expected a mapping of options (with 'method').")
        spec = dict(spec)
        out[label] = (spec.pop("method", method), spec)
    return out


def _utc(t: float | None = None) -> str:
    when = _dt.datetime.fromtimestamp(time.time() if t is None else t, _dt.UTC)
    return when.isoformat(timespec="seconds")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}"[:500] if text else type(exc).__name__


def _json(value) -> Any:
    """Return a JSON-ready copy (numbers as they are, anything else as its repr)."""
    return json.loads(json.dumps(value, default=repr))


# ------------------------------------------------------------------ the task
def _run(recipe, method: str, module: str, options: dict, draws: int, seed: int,
         name: str) -> dict:
    """One run on a worker: build the problem, solve, certify; return the result (module).

    ``module`` defines the method's options (imported first: it registers the method).
    """
    import importlib

    import ccd
    from ccd.parallel import worker_info
    started, t0 = time.time(), time.perf_counter()
    with _RUN_LOCK, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if module and module != "__main__":
            importlib.import_module(module)
        problem = recipe.build()
        result = ccd.solve(problem, method=method, **options)
        cert = None
        if draws and result.policy is not None:
            rep = ccd.robustness(result, n=draws, seed=seed, problem=problem)
            cert = {"n": rep.n, "seed": rep.seed, "threshold": rep.threshold,
                    "violating": int((rep.worst_per_draw > rep.threshold).sum()),
                    "share_violating": rep.share_violating, "worst": rep.worst,
                    "most_failing": rep.most_failing}
    info = worker_info()
    run_s = time.perf_counter() - t0
    result = dataclasses.replace(result, stats={
        **result.stats, "sweep": {"name": name, "worker": info, "certificate": cert,
                                  "run_s": run_s}})
    said = []
    for w in caught:
        text = " ".join(str(w.message).split())
        if text not in said:
            said.append(text)
    return {"result": result, "worker": info, "certificate": cert, "started": started,
            "run_s": run_s, "warnings": said[:20]}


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


def _loop(ex, todo, draws, seed, out, write, bar, recipe_of, signals) -> str | None:
    """Submit the runs, then record each as it comes back; return the signal that stopped."""
    in_process = ex.kind == "local" and ex.workers == 1
    futures = {}
    stopped = None
    with signals.handled():
        try:
            for p, e in todo:
                recipe = recipe_of(p["problem"])
                fut = ex.submit(_run, recipe, p["method"], p["module"], p["options"], draws,
                                seed, p["name"])
                futures[fut] = (p, e)
                e.update(status="running", times={"submitted": _utc()})
                e.pop("error", None)
            write()
            pending = list(futures)
            while pending and not signals.requested():
                if in_process:  # the run handles a signal itself: best design so far
                    done = ex.wait(pending, _WAIT_S)
                else:
                    with signals.interruptible():
                        done = ex.wait(pending, _WAIT_S)
                for fut in done:
                    pending.remove(fut)
                    _record(fut, *futures[fut], out)
                    write()
                    bar.set_postfix(done=sum(1 for _, e in futures.values()
                                             if e["status"] == "done"),
                                    failed=sum(1 for _, e in futures.values()
                                               if e["status"] == "failed"))
                    bar.update(1)
        except KeyboardInterrupt:
            pass
        stopped = signals.requested()
        for fut in futures:
            if not fut.done():
                fut.cancel()
    return stopped


def _record(fut, p: dict, entry: dict, out: Path) -> None:
    from ccd.result import Status
    times = entry.setdefault("times", {})
    times["finished"] = _utc()
    try:
        got = fut.result()
    except BaseException as exc:  # the run's error, or its worker lost every time
        if isinstance(exc, KeyboardInterrupt | SystemExit):
            raise
        entry.update(status="failed", error=_one_line(exc))
        return
    result = got["result"]
    times.update(started=_utc(got["started"]), run_s=got["run_s"])
    entry.update(worker=got["worker"], certificate=_json(got["certificate"]),
                 warnings=got["warnings"], result_status=result.status.value,
                 objective=float(result.objective), message=result.message)
    if result.status is Status.INTERRUPTED:  # a signal reached the worker: run it again
        entry["status"] = "interrupted"
        return
    file = f"{p['name']}.h5"
    result.save(out / file)
    entry.update(status="done", file=file)
    entry.pop("error", None)


def _resume(out: Path, header: dict) -> dict:
    """Return the runs of an earlier sweep in ``out`` (by name), checking its settings."""
    path = out / INDEX
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CCDError(f"out = {str(out)!r}: {INDEX} is not readable ({type(exc).__name__}); "
                       "remove it or use another folder.") from exc
    if not isinstance(doc, dict) or doc.get("format") != SWEEP_FORMAT:
        raise CCDError(f"out = {str(out)!r}: {INDEX} is not a ccd sweep index; use another "
                       "folder.")
    for key in ("source", "method", "variants", "overrides", "options", "draws", "seed"):
        if doc.get(key) != header[key]:
            raise ProblemDefinitionError(
                f"out = {str(out)!r} holds a sweep with {key} = {doc.get(key)!r}; this one has "
                f"{header[key]!r}; use another folder, or the same settings to resume it.")
    return {r["name"]: r for r in doc.get("runs", []) if isinstance(r, dict) and "name" in r}


def _recovered(out: Path, p: dict, entry: dict) -> dict:
    """Return the entry of a point, done when its design file is in ``out`` (recovered)."""
    file = out / f"{p['name']}.h5"
    if not file.is_file():
        if entry["status"] == "done":
            entry = {**entry, "status": "pending"}
        return entry
    from ccd.result import Status, load
    try:
        r = load(file)
    except CCDError:
        return entry
    if r.status is Status.INTERRUPTED:
        return entry
    cert = (r.stats.get("sweep") or {}).get("certificate")
    return {**entry, "status": "done", "file": file.name, "result_status": r.status.value,
            "objective": float(r.objective), "message": r.message, "certificate": cert,
            "worker": (r.stats.get("sweep") or {}).get("worker")}


# ------------------------------------------------------------------ the figure
def _figure(path: Path, axes, entries: list, draws: int) -> Path:
    """Objective and certificate failures against the first swept key (module docstring)."""
    from ccd.plot import COLORS, FONT_SIZE, new_figure, save_figure
    keys = [k for k, _, _ in axes]
    xkey = keys[0] if keys else ("variant" if any("variant" in e["point"] for e in entries)
                                 else None)
    xs_all = [e["point"].get(xkey) if xkey else e["name"] for e in entries]
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in xs_all)
    order = list(dict.fromkeys(_fmt(v) for v in xs_all))

    def where(v):
        return float(v) if numeric else order.index(_fmt(v))
    series: dict[str, list] = {}
    for e, x in zip(entries, xs_all, strict=True):
        rest = [f"{k}={_fmt(v)}" for k, v in e["point"].items() if k != xkey]
        series.setdefault(", ".join(rest), []).append((where(x), e))
    panels = 2 if draws else 1
    fig = new_figure((7, 2.6 * panels + 0.8), layout="constrained")
    axs = fig.subplots(panels, 1, sharex=True, squeeze=False)[:, 0]
    for (label, pts), color in zip(series.items(), itertools.cycle(COLORS), strict=False):
        pts.sort(key=lambda t: t[0])
        good = [(x, e) for x, e in pts if e["status"] == "done"
                and e.get("result_status") in ("success", "budget")]
        bad = [(x, e) for x, e in pts if e["status"] == "done" and (x, e) not in good]
        failed = [(x, e) for x, e in pts if e["status"] == "failed"]
        kw = {"color": color, "label": label or None}
        axs[0].plot([x for x, _ in good], [e["objective"] for _, e in good], "o-", **kw)
        if bad:
            axs[0].plot([x for x, _ in bad], [e["objective"] for _, e in bad], "x",
                        color=color, ms=8)
        for x, _ in failed:
            axs[0].axvline(x, color=color, ls=":", lw=1)
        if draws:
            cert = [(x, e["certificate"]) for x, e in pts if e["status"] == "done"
                    and e.get("certificate")]
            axs[1].plot([x for x, _ in cert], [100 * c["share_violating"] for _, c in cert],
                        "s-", **kw)
    axs[0].set_ylabel("objective J", fontsize=FONT_SIZE + 1)
    axs[0].set_title("objective (x: no feasible design; dotted: run failed)",
                     fontsize=FONT_SIZE + 1, loc="left")
    if draws:
        axs[1].set_ylabel(f"draws violating (% of {draws})", fontsize=FONT_SIZE + 1)
        axs[1].set_title("certificate: robustness draws leaving a constraint row",
                         fontsize=FONT_SIZE + 1, loc="left")
    for ax in axs:
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=FONT_SIZE)
    if not numeric:
        axs[-1].set_xticks(range(len(order)), order, rotation=30, ha="right")
    axs[-1].set_xlabel(xkey or "run", fontsize=FONT_SIZE + 1)
    if any(label for label in series):
        axs[0].legend(fontsize=FONT_SIZE, frameon=False)
    return save_figure(fig, path)
