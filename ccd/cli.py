"""The ``ccd`` command.

    ccd problems                                  list the problems (registry, entry points)
    ccd solve PROBLEM --method olccd --out FILE   co-design and save (prints Table 1 layout)
    ccd show FILE                                 print a saved design
    ccd simulate FILE --profile NAME              deploy a design, print its constraint report
    ccd certify FILE [--draws N]                  robustness draws and the adversarial check
    ccd plot FILE... [--profile NAME] [--out PNG] every state, input and disturbance
    ccd reproduce --out DIR                       the paper's reproduction (make run)

PROBLEM is a registered name, an entry point of the group ``ccd.problems``, a file and its
factory (``path/to/plant.py:make``) or a module and its factory (``package.module:make``).

Errors print one line and exit with status 2 (1 for a failed solve); ``--debug`` shows the
traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from ccd.errors import CCDError

log = logging.getLogger("ccd")


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _options(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise CCDError(f"option {pair!r} is not KEY=VALUE (e.g. -o max_evals=200).")
        key, value = pair.split("=", 1)
        out[key.strip()] = _parse_value(value)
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


def _cmd_solve(args) -> int:
    import ccd
    from ccd.report import design_table
    options = _options(args.option)
    for key in ("workers", "max_evals", "seed"):
        value = getattr(args, key, None)
        if value is not None:
            options[key] = value
    problem = ccd.problems.get(args.problem, **_options(args.set))
    if args.method == "rccd" and not args.quiet:
        options.setdefault("progress", True)
    result = ccd.solve(problem, method=args.method, **options)
    print(design_table([result]))
    print(f"status: {result.status.value} ({result.message})")
    seconds = result.stats.get("t_total_all_s", result.stats.get("t_total_s"))
    if seconds is not None:
        print(f"time: {seconds:.1f} s")
    if args.out:
        path = result.save(args.out)
        print(f"saved {path}")
    return 0 if result.status.ok else 1


def _cmd_show(args) -> int:
    import ccd
    from ccd.report import design_table
    result = ccd.load(args.file)
    print(f"{result.method} design of {result.problem.name!r}, status {result.status.value}: "
          f"{result.message}")
    print(design_table([result]))
    return 0


def _cmd_simulate(args) -> int:
    import ccd
    result = ccd.load(args.file)
    sim = ccd.simulate(result, disturbance=args.profile, integrator=args.integrator)
    print(sim.report.text())
    return 0 if sim.report.ok else 1


def _cmd_certify(args) -> int:
    import ccd
    result = ccd.load(args.file)
    rob = ccd.robustness(result, n=args.draws, seed=args.seed)
    adv = ccd.adversarial(result)
    print(f"robustness: {rob.summary()['violating']}/{rob.n} draws (seed "
          f"{rob.seed}) leave a state bound by more than {rob.threshold:g} of its range; "
          f"worst {rob.worst:+.3g}" + (f", most often {rob.most_failing}" if rob.most_failing
                                       else ""))
    print(f"adversarial: {adv.n_sequences} worst-case load sequences of the linear tube; "
          f"worst {adv.worst:+.3g} of a range on the nonlinear plant, {adv.linear_worst:+.3g} "
          "on the linearised loop")
    for key, value in adv.excess.items():
        print(f"  {key}: out by {value:.4g}")
    ok = rob.worst <= rob.threshold and adv.worst <= 0
    return 0 if ok else 1


def _cmd_plot(args) -> int:
    import ccd
    results = [ccd.load(f) for f in args.files]
    stems = [Path(f).stem for f in args.files]
    labels = stems if len(set(stems)) == len(stems) else [str(f) for f in args.files]
    out = Path(args.out) if args.out else Path(args.files[0]).with_suffix(".png")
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


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of the ``ccd`` command."""
    parser = argparse.ArgumentParser(prog="ccd", description="Control co-design with CasADi.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    sub = parser.add_subparsers(dest="command", required=True)

    sub.add_parser("problems", help="list registered problems").set_defaults(func=_cmd_problems)

    p = sub.add_parser("solve", help="co-design a problem")
    p.add_argument("problem", help="registered name, entry point, FILE.py:FACTORY or "
                   "module:FACTORY")
    p.add_argument("--method", default="rccd", help="olccd or rccd (default rccd)")
    p.add_argument("--out", help="HDF5 file to write")
    p.add_argument("-o", "--option", action="append", metavar="KEY=VALUE",
                   help="method option (JSON value), repeatable")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="problem override (JSON value), repeatable, e.g. --set w_scale=0.5")
    p.add_argument("--workers", type=int, help="rccd: parallel evaluations")
    p.add_argument("--max-evals", dest="max_evals", type=int, help="rccd: NOMAD budget")
    p.add_argument("--seed", type=int, help="rccd: NOMAD seed")
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("show", help="print a saved design")
    p.add_argument("file")
    p.set_defaults(func=_cmd_show)

    p = sub.add_parser("simulate", help="deploy a saved design on the nonlinear plant")
    p.add_argument("file")
    p.add_argument("--profile", default="nominal", help="disturbance profile name")
    p.add_argument("--integrator", default="cvodes", choices=("cvodes", "rk4"))
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("certify", help="robustness draws and adversarial check of a design")
    p.add_argument("file")
    p.add_argument("--draws", type=int, default=1000, help="number of draws (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    p.set_defaults(func=_cmd_certify)

    p = sub.add_parser("plot", help="plot the states, inputs and disturbances of designs")
    p.add_argument("files", nargs="+", metavar="FILE", help="saved designs, overlaid")
    p.add_argument("--profile", default=None,
                   help="deploy on this profile first (default: the designs' own trajectories)")
    p.add_argument("--out", help="PNG to write (default: the first FILE with suffix .png)")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("reproduce", help="reproduce the paper: Table 1, case studies, figures")
    p.add_argument("--out", default="results")
    p.add_argument("--draws", type=int, default=1000, help="robustness draws (default 1000)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--max-evals", dest="max_evals", type=int, default=None)
    p.add_argument("--reuse", action="store_true",
                   help="load designs already saved in OUT instead of solving them again")
    p.set_defaults(func=_cmd_reproduce)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ccd`` command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("ccd: interrupted", file=sys.stderr)
        return 130
    except (CCDError, TypeError, FileNotFoundError, OSError) as exc:
        if args.debug:
            raise
        print(f"ccd: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
