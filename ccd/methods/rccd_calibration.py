"""The back-off calibration of rCCD (the ``calibrate`` option of ``ccd.methods.rccd``).

After the search, every bound an adversarial sequence (:func:`ccd.adversarial`) leaves gets a
back-off of ``calibrate_safety`` times that excess, and the search is re-run from the design,
until the check passes or the rounds are spent.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from ccd.methods import warn_user
from ccd.model.problem import Problem
from ccd.result import Result, Status

if TYPE_CHECKING:
    from ccd.methods.rccd import RCCDOptions

log = logging.getLogger("ccd")


def _calibrate(problem: Problem, options: RCCDOptions, result: Result, t0: float,
               search: Callable[..., Result]) -> Result:
    """Grow the back-offs until the adversarial check passes (``calibrate`` option).

    ``search(problem, options, label=...)`` is the search each round re-runs
    (``ccd.methods.rccd._search``, looked up by the caller at the call).
    """
    from ccd.analysis.adversarial import adversarial
    backoff = {k: list(v) for k, v in options.controller.backoffs(problem).items()}
    budget = options.calibrate_evals or max(options.search.max_evals // 2, 1)
    rounds, evals = [], 0
    for rnd in range(options.calibrate_rounds + 1):
        evals += int(result.stats.get("evaluations", 0))
        interrupted = result.status is Status.INTERRUPTED  # Ctrl-C: keep it, check nothing
        check = None if interrupted else adversarial(
            result, problem, integrator=options.discretisation)
        rounds.append({"round": rnd, "objective": result.objective,
                       "backoff": {k: [float(v[0]), float(v[1])] for k, v in backoff.items()},
                       "adversarial": None if check is None else check.summary()})
        if check is None or not check.excess or rnd == options.calibrate_rounds:
            break
        log.info("rccd calibration round %d: J = %.6g, adversarial worst %.3g of a range",
                 rnd, result.objective, check.worst)
        for key, excess in check.excess.items():  # "GROUP lower" / "GROUP upper", row units
            group, side = key.rsplit(" ", 1)
            pair = backoff.setdefault(group, [0.0, 0.0])
            pair[0 if side == "lower" else 1] += options.calibrate_safety * min(excess, 1e300)
        nxt = search(problem, dataclasses.replace(
            options, controller=dataclasses.replace(
                options.controller, backoff={k: tuple(v) for k, v in backoff.items()}),
            search=dataclasses.replace(options.search, max_evals=budget), start=result,
            calibrate=0), label=f"rccd back-off round {rnd + 1}")
        if not nxt.status.ok:  # keep the last design that the search could hold
            evals += int(nxt.stats.get("evaluations", 0))
            rounds[-1]["next"] = f"re-solve failed: {nxt.message}"
            break
        result = nxt
    last = rounds[-1]["adversarial"]
    passed = last is not None and not last["excess"]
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
        warn_user(f"rccd: {note}")
    stats = {**result.stats, "calibration": rounds, "calibration_passed": passed,
             "evaluations_total": evals, "t_total_all_s": time.perf_counter() - t0,
             "options": options.effective()}
    return dataclasses.replace(result, stats=stats, message=f"{result.message}; {note}")

