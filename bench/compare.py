"""Side by side: this checkout's benchmarks against another checkout's, in one run (JSON).

Runs ``bench/run.py --only SECTION`` of both checkouts alternately (``--rounds`` times, each in
its own process, so neither profits from the other's warm caches or the machine's quieter
moments) and prints, for every timing key both report (names ending in ``_s`` or ``_us``), the
median of each side and the ratio this/other (> 1: this checkout is slower).

Run: ``python bench/compare.py --base PATH_TO_OTHER_CHECKOUT [--only rmpc --only olccd]``
(``git worktree add /tmp/base COMMIT`` makes one).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def run(checkout: Path, sections: list[str]) -> dict:
    args = [sys.executable, str(checkout / "bench" / "run.py")]
    for name in sections:
        args += ["--only", name]
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    out = subprocess.run(args, capture_output=True, text=True, env=env, cwd=checkout,
                         check=True).stdout
    return json.loads(out[out.index("{"):])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, type=Path)
    parser.add_argument("--only", action="append", default=None)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    sections = args.only or ["one_step", "rmpc", "olccd"]
    runs: dict[str, list[dict]] = {"this": [], "base": []}
    for _ in range(args.rounds):
        runs["this"].append(run(HERE, sections))
        runs["base"].append(run(args.base.resolve(), sections))
    keys = sorted(set(runs["this"][0]) & set(runs["base"][0]))
    out = {"sections": sections, "rounds": args.rounds, "base": str(args.base), "figures": {}}
    for key in keys:
        if not key.endswith(("_s", "_us")):
            continue
        this = statistics.median(r[key] for r in runs["this"])
        base = statistics.median(r[key] for r in runs["base"])
        out["figures"][key] = {"this": this, "base": base, "this_over_base": this / base}
    worst = max(out["figures"].items(), key=lambda kv: kv[1]["this_over_base"], default=None)
    out["slowest_ratio"] = None if worst is None else {worst[0]: worst[1]["this_over_base"]}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
