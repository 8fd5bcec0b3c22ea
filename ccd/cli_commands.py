"""The subcommands of the ``ccd`` command (``ccd.cli``): what each does with its arguments.

Each ``_cmd_NAME(args)`` runs ``ccd NAME`` on the arguments ``ccd.cli.build_parser`` parsed
and returns the exit status (``ccd.cli`` module docstring). The values of ``-o``, ``--set`` and
``--grid`` (``KEY=VALUE``, a JSON value or a plain word) are parsed here, before any work.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ccd.errors import CCDError

_JSON_START = tuple('{["-0123456789')  # a value starting so must be valid JSON


def _parse_value(text: str, key: str = "", flag: str = "-o"):
    """Parse a JSON value; a plain word (not starting like JSON) is a string.

    Raises
    ------
    CCDError
        For text that starts like JSON (a brace, a bracket, a quote, a digit, a minus) but is
        not valid JSON: rejected before any work.
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        if text.strip().startswith(_JSON_START):
            raise CCDError(
                f"{flag} {key}={text}: the value is not valid JSON ({exc.msg} at character "
                f"{exc.pos}); expected JSON (e.g. {key}='{{\"name\": 1.0}}') or a plain word."
            ) from None
        return text


def _options(pairs: list[str] | None, flag: str = "-o") -> dict:
    out: dict = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise CCDError(f"{flag} {pair!r} is not KEY=VALUE (e.g. {flag} max_evals=200).")
        key, value = pair.split("=", 1)
        key = key.strip()
        if not key:
            raise CCDError(f"{flag} {pair!r} has no name before '='; expected KEY=VALUE.")
        if key in out:
            raise CCDError(f"{flag} {key} is given twice ({out[key]!r} and {value!r}); give it "
                           "once.")
        out[key] = _parse_value(value, key, flag)
    return out


def _cmd_problems(args) -> int:
    from ccd import problems
    for name in problems.names():
        try:
            text = problems.describe(name)
        except CCDError as exc:  # a broken installed plant must not hide the others
            text = f"(cannot be built: {exc})"
        print(f"{name:16s} {text}")
    return 0


def _beside(path: Path, status: str) -> Path:
    """Where a result that must not replace ``path`` goes: ``stem.<status><suffix>``."""
    return path.with_name(f"{path.stem}.{status}{path.suffix or '.h5'}")


def _cmd_solve(args) -> int:
    import ccd
    from ccd import signals
    from ccd.report import design_table
    from ccd.result import Status, check_locked, check_writable
    options = _options(args.option)
    if getattr(args, "scheduler", None) is not None:
        args.executor = args.scheduler
    for key in ("workers", "max_evals", "seed", "checkpoint", "checkpoint_every", "resume",
                "executor"):
        value = getattr(args, key, None)
        if value is not None:
            if key in options:
                raise CCDError(f"option {key} is given twice (-o {key}=... and "
                               f"--{key.replace('_', '-')}); give it once.")
            options[key] = value
    out = Path(args.out) if args.out else None
    if out is not None:  # before any work: a design is never found and then lost
        check_writable(out, "--out")
        check_locked(out)
        for key in ("checkpoint", "resume"):
            if options.get(key) and os.path.abspath(str(options[key])) == os.path.abspath(out):
                raise CCDError(f"--{key} {options[key]} is the --out file; expected another "
                               "file (a checkpoint is JSON, a design HDF5).")
    problem = ccd.problems.get(args.problem, **_options(args.set, "--set"))
    if args.method == "rccd" and not args.quiet:
        options.setdefault("progress", True)
    with signals.handled():
        result = ccd.solve(problem, method=args.method, **options)
        stopped_by = signals.requested()
        print(design_table([result]))
        print(f"status: {result.status.value} ({result.message})")
        seconds = result.stats.get("t_total_all_s", result.stats.get("t_total_s"))
        if seconds is not None:
            print(f"time: {seconds:.1f} s")
        if out is not None:
            target = out
            if out.exists() and result.status not in (Status.SUCCESS, Status.BUDGET) \
                    and not args.force:
                target = _beside(out, result.status.value)
            path = result.save(target)
            if target != out:
                print(f"kept the existing {out} (a {result.status.value} result never replaces "
                      f"a file; --force lets it); saved {path}")
            else:
                print(f"saved {path}")
        stopped_by = stopped_by or signals.requested()  # a signal while saving: saved first
    if stopped_by or result.status is Status.INTERRUPTED:
        where = "saved" if out else "not saved (no --out)"
        print(f"ccd: stopped by {stopped_by or 'an interruption'}; the result "
              f"({result.status.value}) is {where}", file=sys.stderr)
        return signals.exit_code(stopped_by)
    return 0 if result.status in (Status.SUCCESS, Status.BUDGET) else 1


def _problem_args(args):
    """Return the problem given by --problem and --set, or None (the file's own)."""
    if args.problem is None:
        if args.set:
            raise CCDError("--set needs --problem (the overrides apply to the problem given).")
        return None
    import ccd
    return ccd.problems.get(args.problem, **_options(args.set, "--set"))


def _judged(args):
    """Return the design and the problem to judge it against (rebuilt or given)."""
    import ccd
    from ccd.rebuild import problem_for
    result = ccd.load(args.file)
    given = _problem_args(args)
    if given is not None and args.stored:
        raise CCDError("--stored and --problem exclude each other: --stored takes the "
                       "file's arrays over its own rebuilt problem.")
    return result, problem_for(result, given, stored=args.stored)


def _cmd_show(args) -> int:
    import ccd
    from ccd.report import design_table
    result = ccd.load(args.file)
    print(f"{result.method} design of {result.problem.name!r}, status {result.status.value}: "
          f"{result.message}")
    print(design_table([result]))
    try:
        from ccd.rebuild import problem_for
        problem_for(result)
        s = result.problem
        print(f"problem: rebuilt from {s.source or s.name!r}, matches the file")
    except CCDError as exc:  # shown from the file all the same
        print(f"problem: {exc}")
    return 0


def _cmd_simulate(args) -> int:
    import ccd
    result, problem = _judged(args)
    sim = ccd.simulate(result, disturbance=args.profile, integrator=args.integrator,
                       problem=problem)
    print(sim.report.text())
    return 0 if sim.report.ok else 1


def _cmd_certify(args) -> int:
    import ccd
    from ccd.analysis.robustness import MAX_CHUNKED_DRAWS, MAX_DRAWS
    from ccd.options import check_number
    from ccd.parallel import check_executor, opened
    chunked = args.scheduler is not None or args.workers is not None or args.chunk is not None
    check_number("--draws", args.draws, int, lo=1, hi=MAX_CHUNKED_DRAWS if chunked
                 else MAX_DRAWS)
    check_number("--seed", args.seed, int, lo=0, hi=2**63 - 1)
    if args.chunk is not None:
        check_number("--chunk", args.chunk, int, lo=1, hi=MAX_DRAWS)
    check_executor(args.scheduler, "--scheduler", workers=args.workers)
    result, problem = _judged(args)
    if args.scheduler is None and args.workers is None:
        rob = ccd.robustness(result, n=args.draws, seed=args.seed, problem=problem,
                             chunk=args.chunk)
    else:
        with opened(args.scheduler, workers=args.workers) as ex:
            rob = ccd.robustness(result, n=args.draws, seed=args.seed, problem=problem,
                                 executor=ex, chunk=args.chunk)
    adv = ccd.adversarial(result, problem=problem, executor=args.scheduler or (
        "local" if args.workers and args.workers > 1 else None))
    print(rob.text())  # every row, each kind, the objective over the draws
    print(adv.text())  # every row's tube extremes; the rows left, in their units
    ok = rob.worst <= rob.threshold and not adv.excess  # excess: above the rounding tolerance
    return 0 if ok else 1


def _grid(pairs: list[str] | None) -> dict:
    """``KEY=V1,V2,...`` (each a JSON value or a plain word) or ``KEY=[JSON list]``."""
    out: dict = {}
    for pair in pairs or []:
        if "=" not in pair or not pair.split("=", 1)[0].strip():
            raise CCDError(f"--grid {pair!r} is not KEY=V1,V2,... (e.g. --grid "
                           "w_scale=0.5,1,2).")
        key, text = (part.strip() for part in pair.split("=", 1))
        if key in out:
            raise CCDError(f"--grid {key} is given twice; give it once.")
        values = None
        if text.startswith("["):
            try:
                values = json.loads(text)
            except json.JSONDecodeError:
                values = None
        if not isinstance(values, list):
            values = [_parse_value(v.strip(), key, "--grid") for v in text.split(",")]
        out[key] = values
    return out


def _cmd_sweep(args) -> int:
    import ccd
    from ccd import signals
    executor, scheduler = ("dask", None) if args.scheduler == "dask" else (None, args.scheduler)
    done = ccd.sweep(args.problem, args.method, grid=_grid(args.grid),
                     options=_options(args.option), out=args.out,
                     overrides=_options(args.set, "--set"), executor=executor,
                     scheduler=scheduler, workers=args.workers, draws=args.draws,
                     progress=not args.quiet)
    print(done.text())
    print(f"{done.count('done')}/{len(done.runs)} runs done; wrote {done.index}"
          + (f" and {done.figure}" if done.figure else ""))
    if done.interrupted:
        print(f"ccd: sweep stopped by {done.interrupted}; the runs done are saved (run the "
              "same command again to go on)", file=sys.stderr)
        return signals.exit_code(done.interrupted)
    ok = done.complete and all(r.get("result_status") in ("success", "budget")
                               for r in done.runs)
    return 0 if ok else 1


def _cmd_plot(args) -> int:
    import ccd
    from ccd.result import check_writable
    out = Path(args.out) if args.out else Path(args.files[0]).with_suffix(".png")
    check_writable(out, "--out")
    results = [ccd.load(f) for f in args.files]
    if args.profile is not None:  # deployed first: each judged against its own problem
        from ccd.rebuild import problem_for
        given = _problem_args(args)
        for r in results:
            problem_for(r, given, stored=args.stored)
    stems = [Path(f).stem for f in args.files]
    labels = stems if len(set(stems)) == len(stems) else [str(f) for f in args.files]
    ccd.plot(results, profile=args.profile, out=out, labels=labels)
    print(f"wrote {out}")
    return 0


def _cmd_reproduce(args) -> int:
    from ccd.paper.reproduce import reproduce
    summary = reproduce(Path(args.out), n_draws=args.draws, workers=args.workers,
                        max_evals=args.max_evals, progress=not args.quiet, reuse=args.reuse)
    print((Path(args.out) / "table1.md").read_text())
    for key, rob in summary["robustness"].items():
        print(f"robustness {key:15s} {rob['violating']:4d}/{rob['n']} draws violate "
              f"(worst {rob['worst']:+.4f} of range)")
    print(f"wrote {args.out}/ in {summary['timings_s']['total']:.0f} s")
    return 0

