"""The ``ccd`` command.

    ccd problems                                  list the problems (registry, entry points)
    ccd solve PROBLEM --method olccd --out FILE   co-design and save (prints Table 1 layout)
    ccd show FILE                                 print a saved design
    ccd simulate FILE --profile NAME              deploy a design, print its constraint report
    ccd certify FILE [--draws N]                  robustness draws and the adversarial check
    ccd sweep PROBLEM --grid K=V1,V2 --out DIR    one run per grid point (docs/scaling.md)
    ccd plot FILE... [--profile NAME] [--out PNG] every state, input and disturbance
    ccd reproduce --out DIR                       the paper's reproduction (make run)

PROBLEM is a registered name, an entry point of the group ``ccd.problems``, a file and its
factory (``path/to/plant.py:make``) or a module and its factory (``package.module:make``).

Exit status: 0 done; 1 a solve that found no feasible design, or a design that violates a
constraint (``simulate``, ``certify``); 2 any error, printed as one line (``--debug`` shows
the traceback); 128 + the signal's number (130 for SIGINT, 143 for SIGTERM) for a solve
stopped by a signal, after saving the best design so far. ``ccd solve`` checks ``--out`` is
writable before it starts and never replaces an existing file with a failed, infeasible or
interrupted result: that one is written beside it (``rccd.infeasible.h5``) unless ``--force``.

This module builds the argument parser and runs a command (:func:`main`); what each command
does is in ``ccd.cli_commands``.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import warnings

from ccd.cli_commands import (  # noqa: F401 (_grid, _options, _parse_value: parsing helpers)
    _cmd_certify,
    _cmd_plot,
    _cmd_problems,
    _cmd_reproduce,
    _cmd_show,
    _cmd_simulate,
    _cmd_solve,
    _cmd_sweep,
    _grid,
    _options,
    _parse_value,
)
from ccd.errors import CCDError

log = logging.getLogger("ccd")


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit status 2."""

    def error(self, message: str):  # noqa: D102 (argparse's hook)
        self.exit(2, f"ccd: error: {message} (ccd {self.prog.split(' ', 1)[-1]} --help)\n"
                  if " " in self.prog else f"ccd: error: {message} (ccd --help)\n")


def _judge_flags(p) -> None:
    p.add_argument("--problem", help="judge against this problem (as for solve) instead of "
                   "the file's own, rebuilt and checked against the file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override of --problem (JSON value), repeatable")
    p.add_argument("--stored", action="store_true",
                   help="rebuild the file's dynamics but take its stored bounds, W, profiles")


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of the ``ccd`` command."""
    parser = _Parser(prog="ccd", description="Control co-design with CasADi.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sub.add_parser("problems", help="list registered problems").set_defaults(func=_cmd_problems)

    p = sub.add_parser("solve", help="co-design a problem")
    p.add_argument("problem", help="registered name, entry point, FILE.py:FACTORY or "
                   "module:FACTORY")
    p.add_argument("--method", default="rccd", help="olccd or rccd (default rccd)")
    p.add_argument("--out", help="HDF5 file to write (checked writable before the solve)")
    p.add_argument("--force", action="store_true",
                   help="let a failed, infeasible or interrupted result replace --out")
    p.add_argument("-o", "--option", action="append", metavar="KEY=VALUE",
                   help="method option (JSON value), repeatable")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="problem override (JSON value), repeatable, e.g. --set w_scale=0.5")
    p.add_argument("--workers", type=int, help="rccd: parallel evaluations")
    p.add_argument("--max-evals", dest="max_evals", type=int, help="rccd: NOMAD budget")
    p.add_argument("--seed", type=int, help="rccd: NOMAD seed")
    p.add_argument("--checkpoint", metavar="FILE",
                   help="rccd: write the search state to FILE as it goes (JSON)")
    p.add_argument("--checkpoint-every", dest="checkpoint_every", type=int, metavar="N",
                   help="rccd: evaluations between two writes of the checkpoint (50)")
    p.add_argument("--resume", metavar="FILE",
                   help="rccd: continue the run checkpointed in FILE (same problem, options)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="rccd: evaluate on the Dask scheduler at tcp://HOST:PORT ('dask': a "
                   "LocalCluster of --workers processes)")
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("show", help="print a saved design")
    p.add_argument("file")
    p.set_defaults(func=_cmd_show)

    p = sub.add_parser("simulate", help="deploy a saved design on the nonlinear plant")
    p.add_argument("file")
    p.add_argument("--profile", default="nominal", help="disturbance profile name")
    p.add_argument("--integrator", default="cvodes", choices=("cvodes", "rk4"))
    _judge_flags(p)
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("certify", help="robustness draws and adversarial check of a design")
    p.add_argument("file")
    p.add_argument("--draws", type=int, default=1000, help="number of draws (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="run the draws in chunks on the Dask scheduler at tcp://HOST:PORT "
                   "('dask': a LocalCluster)")
    p.add_argument("--workers", type=int, help="run the draws in chunks on N local processes")
    p.add_argument("--chunk", type=int, help="draws per chunk (default n/16, 100 to 2000)")
    _judge_flags(p)
    p.set_defaults(func=_cmd_certify)

    p = sub.add_parser("sweep", help="one run per point of a grid of overrides and options")
    p.add_argument("problem", help="as for solve")
    p.add_argument("--method", default="rccd", help="olccd or rccd (default rccd)")
    p.add_argument("--grid", action="append", metavar="KEY=V1,V2,...", required=True,
                   help="a problem override or a method option and its values, repeatable "
                   "(the cartesian product is run)")
    p.add_argument("-o", "--option", action="append", metavar="KEY=VALUE",
                   help="method option of every run (JSON value), repeatable")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="problem override of every run (JSON value), repeatable")
    p.add_argument("--out", required=True, help="folder: a design per point, sweep.json, "
                   "sweep.png (a sweep there already is resumed)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="run on the Dask scheduler at tcp://HOST:PORT ('dask': a LocalCluster)")
    p.add_argument("--workers", type=int, help="local processes (default: the cores)")
    p.add_argument("--draws", type=int, default=1000,
                   help="robustness draws certifying each design (default 1000; 0: none)")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("plot", help="plot the states, inputs and disturbances of designs")
    p.add_argument("files", nargs="+", metavar="FILE", help="saved designs, overlaid")
    p.add_argument("--profile", default=None,
                   help="deploy on this profile first (default: the designs' own trajectories)")
    p.add_argument("--out", help="PNG to write (default: the first FILE with suffix .png)")
    _judge_flags(p)
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("reproduce", help="reproduce the paper: Table 1, case studies, figures")
    p.add_argument("--out", default="results")
    p.add_argument("--draws", type=int, default=1000, help="robustness draws (default 1000)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--max-evals", dest="max_evals", type=int, default=None)
    p.add_argument("--reuse", action="store_true",
                   help="load designs already saved in OUT instead of solving them again")
    p.set_defaults(func=_cmd_reproduce)

    from ccd.study import add_subcommand  # ccd study PROBLEM --out DIR (ccd/study.py)
    add_subcommand(sub)
    return parser


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())  # a message over several lines, on one
    return text or type(exc).__name__


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line each on stderr (``ccd: warning: ...``)."""
    try:
        print(f"ccd: warning: {_one_line(message) if isinstance(message, Warning) else message}",
              file=sys.stderr if file is None else file)
    except (OSError, ValueError):
        pass


def _quiet_stdout() -> None:
    """Stdout's reader went away (``ccd show f.h5 | head -1``): drop the rest silently."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ccd`` command (exit status: the module docstring)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error already printed on one line
        return exc.code if isinstance(exc.code, int) else 2
    logging.basicConfig(level=logging.WARNING, format="ccd: %(levelname)s: %(message)s")
    previous = warnings.showwarning
    if not args.debug:
        warnings.showwarning = _show_warning
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        _quiet_stdout()
        return 0
    except KeyboardInterrupt:
        print("ccd: interrupted (nothing to save yet)", file=sys.stderr)
        return 130
    except (CCDError, OSError) as exc:
        if args.debug:
            raise
        if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in str(exc):
            exc = OSError(f"{exc.strerror or exc}: {exc.filename!r}")
        _error(f"ccd: error: {_one_line(exc)}")
        return 2
    except Exception as exc:  # a bug or an unforeseen input: still one line, exit 2
        if args.debug:
            raise
        _error(f"ccd: internal error: {type(exc).__name__}: {_one_line(exc)[:300]} (run "
               "`ccd --debug ...` for the traceback)")
        return 2
    finally:
        warnings.showwarning = previous


def _error(text: str) -> None:
    try:
        print(text, file=sys.stderr)
    except (OSError, ValueError):
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
