"""A co-design problem through the whole chain, in one call (``ccd study PROBLEM --out DIR``).

Stages, each written to DIR as soon as it is done (designs as HDF5, figures as PNG,
DIR/summary.json and DIR/table.md rewritten whole after every stage, so an interrupted study
keeps what it found):

1. OL CCD (Eq. 6, full preview of the nominal profile);
2. rCCD as in the paper (``tube="horizon"``), started from the OL CCD design;
3. certified rCCD (``tube="mission"`` with the back-off calibration), started from the
   paper-faithful design when it is feasible, else from OL CCD;
4. the scenario bound (``method="scenario"``: the nominal profile and the constant vertices of
   W, clairvoyant, one design): a lower bound on any causal design that holds W; and the same
   bound with each rCCD design's hardware held (its p and x_0), which splits a design's gap over
   the bound into its hardware's share and its controller's;
5. the certificate (``ccd.robustness``: 1000 seeded draws, every row) and the adversarial check
   (``ccd.adversarial``) of each design, and the generic figures (``ccd.plot``).

Per-problem settings (options of each method: a discretisation, an inner-loop linearisation, a
budget) come from the problem module's ``STUDY`` mapping, if it has one, and from
``settings=``; the keys are ``"all"`` (every method), ``"olccd"``, ``"rccd"`` (both rCCD
runs), ``"paper"``, ``"certified"`` and ``"scenario"``. The values used are in
summary.json.

The entries of summary.json and the text of DIR/table.md are ``ccd/study_report.py``'s.
"""

from __future__ import annotations

import copy
import inspect
import json
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ccd.study_report import (
    DESIGNS,
    _bound_summary,
    _design_summary,
    _elapsed,
    _gap,
    _json,
    table_markdown,
)

__all__ = ["study", "DESIGNS", "settings_for", "add_subcommand"]

SETTING_KEYS = ("all", "olccd", "rccd", "paper", "certified", "scenario")
STAGES = 7  # OL CCD, rCCD, certified, bound, hardware bounds, certificates, figures

# settings of the problems whose modules this package does not own (the paper's dual tank):
# the reproduction's certified run (ccd.paper.reproduce.CERTIFIED, docs/scenario.md)
_BUILTIN: dict[str, dict] = {}


def _builtin_settings(name: str) -> dict:
    if name in ("dual_tank", "dual_tank_dae") and name not in _BUILTIN:
        from ccd.paper.reproduce import CERTIFIED
        _BUILTIN[name] = {"certified": {k: v for k, v in CERTIFIED.items() if k != "tube"}}
    return copy.deepcopy(_BUILTIN.get(name, {}))


def settings_for(problem, spec: str | None = None, given: Mapping | None = None) -> dict:
    """Return the study's options per method: the problem module's ``STUDY``, then ``given``.

    Parameters
    ----------
    problem : Problem
    spec : str, optional
        How the problem was named (default ``problem.source`` or its name).
    given : mapping, optional
        Overrides with the keys of :data:`SETTING_KEYS` (each a mapping of options).

    Returns
    -------
    dict
        key -> options (every key of :data:`SETTING_KEYS` present).

    Raises
    ------
    ProblemDefinitionError
        For an unknown key or a value that is not a mapping.
    """
    from ccd.errors import ProblemDefinitionError, unknown_name
    from ccd.problems import resolve
    out: dict[str, dict] = {k: {} for k in SETTING_KEYS}
    spec = spec or problem.source or problem.name
    found = _builtin_settings(problem.name)
    try:
        _, factory, _ = resolve(spec)
        module = inspect.getmodule(factory)
        found = {**found, **copy.deepcopy(dict(getattr(module, "STUDY", {}) or {}))}
    except Exception:  # a problem built by hand: no module settings
        pass
    for source in (found, dict(given or {})):
        for key, value in source.items():
            if key not in SETTING_KEYS:
                raise unknown_name("study setting", key, SETTING_KEYS)
            if not isinstance(value, Mapping):
                raise ProblemDefinitionError(
                    f"study setting {key!r} = {value!r}; expected a mapping of options.")
            out[key].update(dict(value))
    return out


def _options(settings: dict, *keys: str) -> dict:
    opts: dict = {}
    for key in keys:
        opts.update(settings.get(key, {}))
    return opts



def study(problem, out, *, draws: int = 1000, seed: int = 0, workers: int | None = None,
          max_evals: int | None = None, calibrate_evals: int | None = None,
          settings: Mapping | None = None, overrides: Mapping | None = None,
          hardware_bounds: bool = True, progress: bool = True, reuse: bool = False) -> dict:
    """Run a problem through the whole chain and write DIR (the module docstring).

    Parameters
    ----------
    problem : str or Problem
        A registered name, ``FILE.py:FACTORY``, ``module:FACTORY`` or a Problem.
    out : path-like
        The folder to write (created if needed).
    draws : int
        Draws of each certificate (default 1000).
    seed : int
        Seed of the draws and of the searches.
    workers : int, optional
        rCCD's worker processes (default: its own, every core).
    max_evals : int, optional
        Budget of each rCCD search (default: the settings', else rCCD's 1000).
    calibrate_evals : int, optional
        Budget of each back-off round of the certified run (default: the settings', else half
        of its search budget).
    settings : mapping, optional
        Options per method (:func:`settings_for`), over the problem module's ``STUDY``.
    overrides : mapping, optional
        Overrides of the problem's factory (a string ``problem`` only).
    hardware_bounds : bool
        Also solve the bound at each rCCD design's hardware (stage 4).
    progress : bool
        A progress bar over the stages (and rCCD's own over its evaluations).
    reuse : bool
        Load the designs and bounds already in DIR (from an interrupted or earlier study)
        instead of solving them again; the certificates and figures are redone.

    Returns
    -------
    dict
        The summary written to DIR/summary.json.
    """
    import ccd
    import ccd.methods.scenario  # noqa: F401  (registers method "scenario")
    from ccd import progress as bars
    from ccd.errors import ProblemDefinitionError
    from ccd.options import check_number
    from ccd.result import write_text_atomic
    draws = check_number("draws", draws, int, lo=1, hi=100_000)
    seed = check_number("seed", seed, int, lo=0, hi=2**63 - 1)
    for name, value in (("workers", workers), ("max_evals", max_evals),
                        ("calibrate_evals", calibrate_evals)):
        if value is not None:
            check_number(name, value, int, lo=1)
    if isinstance(problem, str):
        spec = problem
        problem = ccd.problems.get(problem, **dict(overrides or {}))
    elif overrides:
        raise ProblemDefinitionError("overrides need a problem given by name; got a Problem.")
    else:
        spec = None
    cfg = settings_for(problem, spec, settings)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    summary: dict[str, Any] = {
        "problem": problem.name, "source": problem.source or problem.name,
        "overrides": dict(problem.build_options), "draws": draws, "seed": seed,
        "settings": cfg, "timings_s": {}, "designs": {}, "bound": None,
        "hardware_bounds": {}, "robustness": {}, "adversarial": {}, "complete": False}
    results: dict[str, Any] = {}
    bar = bars.bar(STAGES, f"study {problem.name}", "stage") if progress else None

    def write():
        summary["timings_s"]["total"] = time.perf_counter() - t_start
        write_text_atomic(out / "summary.json",
                          json.dumps(summary, indent=2, default=_json) + "\n")
        write_text_atomic(out / "table.md", table_markdown(summary, results))

    def stage_done(label: str):
        write()
        if bar is not None:
            bar.set_postfix(done=label)
            bar.update(1)

    def saved(key: str):
        path = out / f"{key}.h5"
        if reuse and path.exists():
            r = ccd.load(path)
            if r.status is not ccd.Status.INTERRUPTED:
                summary.setdefault("reused", []).append(key)
                return r
        return None

    def solve(key: str, method: str, **opts):
        t0 = time.perf_counter()
        r = saved(key)
        if r is None:
            r = ccd.solve(problem, method=method, **opts)
            r.save(out / f"{key}.h5")
            summary["timings_s"][key] = time.perf_counter() - t0
        else:
            summary["timings_s"][key] = _elapsed(r)
        results[key] = r
        if r.status is ccd.Status.INTERRUPTED:
            raise KeyboardInterrupt
        return r

    budget = {}
    if max_evals is not None:
        budget["max_evals"] = max_evals
    if workers is not None:
        budget["workers"] = workers
    rccd_common = {"seed": seed, "progress": progress, **budget}
    try:
        # 1. OL CCD
        ol = solve("olccd", "olccd", **_options(cfg, "all", "olccd"))
        summary["designs"]["olccd"] = _design_summary(ol, "OL CCD")
        stage_done("OL CCD")
        # 2. rCCD as in the paper
        paper = solve("rccd", "rccd", **{
            "start": ol, **_options(cfg, "all", "rccd", "paper"), **rccd_common,
            "tube": "horizon"})
        summary["designs"]["rccd"] = _design_summary(paper, "rCCD (paper)")
        stage_done("rCCD (paper)")
        # 3. certified rCCD
        opts = {"start": paper if paper.status.ok else ol,
                **_options(cfg, "all", "rccd", "certified"), **rccd_common, "tube": "mission"}
        if calibrate_evals is not None:
            opts["calibrate_evals"] = calibrate_evals
        elif max_evals is not None:
            opts.pop("calibrate_evals", None)  # rCCD's default: half the search's budget
        cert = solve("rccd_certified", "rccd", **opts)
        summary["designs"]["rccd_certified"] = _design_summary(cert, "rCCD certified")
        stage_done("rCCD certified")
        # 4. the scenario bound
        sc_opts = _options(cfg, "all", "scenario")
        bound = solve("scenario", "scenario", **{"start": ol, **sc_opts})
        summary["bound"] = _bound_summary(bound)
        for key in summary["designs"]:
            d = summary["designs"][key]
            d["gap_over_olccd"] = _gap(d["objective"], ol.objective if ol.status.ok else None)
            d["gap_over_bound"] = _gap(d["objective"], bound.objective if bound.status.ok
                                       else None)
        stage_done("scenario bound")
        # 4b. the bound of each rCCD design's hardware: the hardware's share of its gap
        if hardware_bounds:
            for key in ("rccd", "rccd_certified"):
                r = results[key]
                if not r.status.ok:
                    continue
                hb = solve(f"scenario_{key}", "scenario",
                           **{"start": r, **sc_opts, "fixed": r})
                entry = _bound_summary(hb)
                if bound.status.ok and hb.status.ok:
                    entry["hardware_share"] = _gap(hb.objective, bound.objective)
                    entry["controller_share"] = _gap(r.objective, hb.objective)
                summary["hardware_bounds"][key] = entry
        stage_done("hardware bounds")
        # 5. certificates and adversarial checks
        t0 = time.perf_counter()
        reports = {}
        for key, label, _ in DESIGNS:
            r = results[key]
            if r.policy is None:
                summary["robustness"][key] = summary["adversarial"][key] = None
                continue
            rep = ccd.robustness(r, n=draws, seed=seed, problem=problem)
            reports[label] = rep
            summary["robustness"][key] = rep.summary()
            adv = ccd.adversarial(r, problem=problem)
            summary["adversarial"][key] = {**adv.summary(), "passed": not adv.excess}
            write()
        summary["timings_s"]["certificates"] = time.perf_counter() - t0
        stage_done("certificates")
        # 6. figures
        t0 = time.perf_counter()
        from ccd.plot import robustness_figure
        shown = [(results[k], label) for k, label, _ in DESIGNS if results[k].policy is not None]
        if bound.status.ok:
            shown.append((bound, "scenario bound (nominal)"))
        if shown:
            ccd.plot([r for r, _ in shown], labels=[label for _, label in shown],
                     out=out / "designs.png")
        if reports:
            robustness_figure(out / "robustness.png", reports)
        summary["figures"] = [p.name for p in (out / "designs.png", out / "robustness.png")
                              if p.exists()]
        summary["timings_s"]["figures"] = time.perf_counter() - t0
        summary["complete"] = True
        stage_done("figures")
    except KeyboardInterrupt:
        summary["interrupted"] = True
        write()
        raise
    finally:
        if bar is not None:
            bar.close()
    write()
    return summary



# ---------------------------------------------------------------------- command line
def add_subcommand(sub) -> None:
    """Add ``ccd study PROBLEM --out DIR`` to the ``ccd`` command's subparsers."""
    p = sub.add_parser("study", help="a problem through OL CCD, rCCD, certified rCCD, the "
                       "scenario bound, certificates and figures")
    p.add_argument("problem", help="registered name, entry point, FILE.py:FACTORY or "
                   "module:FACTORY")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--draws", type=int, default=1000, help="certificate draws (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--max-evals", dest="max_evals", type=int, default=None,
                   help="budget of each rCCD search")
    p.add_argument("--calibrate-evals", dest="calibrate_evals", type=int, default=None,
                   help="budget of each back-off round")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="problem override (JSON value), repeatable")
    p.add_argument("-s", "--setting", action="append", metavar="METHOD.OPTION=VALUE",
                   help="option of one method of the study (METHOD: all, olccd, rccd, paper, "
                   "certified, scenario), repeatable")
    p.add_argument("--no-hardware-bounds", dest="hardware_bounds", action="store_false",
                   help="skip the bounds at the rCCD designs' hardware")
    p.add_argument("--reuse", action="store_true",
                   help="load the designs already in OUT instead of solving them again")
    p.set_defaults(func=run_cli)


def run_cli(args) -> int:
    """``ccd study``: run the study, print its table and time; 130 when interrupted."""
    from ccd.cli import _options
    from ccd.errors import CCDError
    settings: dict = {}
    for key, value in _options(args.setting, "-s").items():
        method, _, name = key.partition(".")
        if not name:
            raise CCDError(f"-s {key}=...: expected METHOD.OPTION (e.g. -s rccd.horizon=12).")
        settings.setdefault(method, {})[name] = value
    t0 = time.perf_counter()
    try:
        summary = study(args.problem, args.out, draws=args.draws, seed=args.seed,
                        workers=args.workers, max_evals=args.max_evals,
                        calibrate_evals=args.calibrate_evals, settings=settings,
                        overrides=_options(args.set, "--set"),
                        hardware_bounds=args.hardware_bounds, progress=not args.quiet,
                        reuse=args.reuse)
    except KeyboardInterrupt:
        print(f"ccd: study interrupted after {time.perf_counter() - t0:.0f} s; {args.out}/ "
              "keeps what it found (summary.json, table.md, the designs)", file=sys.stderr)
        return 130
    print((Path(args.out) / "table.md").read_text())
    print(f"wrote {args.out}/ in {summary['timings_s']['total']:.0f} s")
    return 0
