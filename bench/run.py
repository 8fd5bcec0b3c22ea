"""Benchmarks of ccd, printed as JSON. Rerun: ``make bench`` or ``python bench/run.py``.

Timings are medians of repeated runs on this machine (shared, noisy): compare ratios measured
side by side in one run, not absolute numbers across runs. ``--only NAME`` runs one section.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import ccd  # noqa: E402
from ccd.plant import one_step_map  # noqa: E402

SECTIONS = {}


def section(fn):
    SECTIONS[fn.__name__] = fn
    return fn


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


@section
def olccd(out: dict) -> None:
    problem = ccd.problems.get("dual_tank")
    objs = []

    def run():
        objs.append(ccd.solve(problem, method="olccd").objective)
    out["olccd_solve_s"] = median_time(run, 5)
    out["olccd_objective_kg"] = objs[-1]


@section
def one_step(out: dict) -> None:
    problem = ccd.problems.get("dual_tank")
    F = one_step_map(problem)
    x = np.array([0.3, 0.1, 47.0, 35.0, 30.0])
    u = np.array([0.003, 0.15])
    d = problem.d_nominal[0]
    p = np.array([5.0, 5.0, 25.0, 4.5])
    n = 2000

    def run():
        for _ in range(n):
            F(x, u, d, p)
    out["one_step_map_us"] = median_time(run, 5) / n * 1e6
    Fc = one_step_map(problem, "cvodes")

    def run_c():
        for _ in range(50):
            Fc(x, u, d, p)
    out["one_step_map_cvodes_us"] = median_time(run_c, 5) / 50 * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--only", action="append", choices=sorted(SECTIONS))
    args = parser.parse_args()
    out = {"machine": {"cores": os.cpu_count(), "python": platform.python_version(),
                       "ccd": ccd.__version__}}
    for name in args.only or SECTIONS:
        SECTIONS[name](out)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
