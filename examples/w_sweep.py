"""The price of robustness against the size of the uncertainty box W (beyond the paper).

For each scale s of W (Q_h +-0.4 s kW, T_s +-1 s K, m_e +-0.2 s g/s): OL CCD, rCCD as in the
paper and rCCD certified (the reproduction's settings), each certified on 1000 draws inside the
scaled W, and the clairvoyant scenario design (``method="scenario"``), a lower bound on the
objective of any design robust to W. It is one ``ccd.sweep`` call: the grid is ``w_scale``, the
designs are its variants, and the runs go to local processes (``--workers``) or a Dask scheduler
(``--scheduler tcp://HOST:PORT``, docs/scaling.md). Each rCCD run starts from its own OL CCD
solve (the certified design too, where the reproduction starts it from the paper's design).

Writes results/w_sweep/: a design per run (``olccd_w0.5.h5``, ``rccd_w0.5.h5``,
``rccd_certified_w0.5.h5``, ``scenario_w0.5.h5``, ...), the sweep's index and figure
(``sweep.json``, ``sweep.png``), and ``summary.json`` and ``w_sweep.png`` (the price of
robustness). An interrupted sweep keeps its designs; the same command goes on from them.

Run: ``python examples/w_sweep.py [--scales 0.5 1 1.5 2] [--max-evals N] [--workers N |
--scheduler ADDR]`` (about 2.5 min per scale and core with the reproduction's budgets). The
rCCD part alone from the command line::

    ccd sweep dual_tank --grid w_scale=0.5,1,1.5,2 --grid tube=horizon,mission --out DIR
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import ccd
import ccd.methods.scenario  # noqa: F401  (registers method="scenario")
from ccd.paper.reproduce import CERTIFIED
from ccd.plot import new_figure, save_figure
from ccd.result import write_text_atomic

LABELS = {"olccd": "OL CCD", "rccd": "rCCD (paper)", "rccd_certified": "rCCD certified",
          "scenario": "scenario lower bound"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0, 1.5, 2.0])
    parser.add_argument("--out", default="results/w_sweep")
    parser.add_argument("--draws", type=int, default=1000)
    parser.add_argument("--reuse", action="store_true",
                        help="(kept for old command lines: a sweep always reuses its designs)")
    parser.add_argument("--max-evals", type=int, default=None,
                        help="NOMAD budget of each rCCD search (default: the reproduction's)")
    parser.add_argument("--workers", type=int, default=None, help="local processes")
    parser.add_argument("--scheduler", default=None, help="a Dask scheduler tcp://HOST:PORT")
    args = parser.parse_args()
    out = Path(args.out)
    budget = {}
    if args.max_evals:
        budget = {"max_evals": args.max_evals, "calibrate_evals": max(args.max_evals // 2, 1)}
    variants = {"olccd": {"method": "olccd"},
                "rccd": {"method": "rccd", "tube": "horizon", **budget},
                "rccd_certified": {"method": "rccd", **CERTIFIED, **budget},
                "scenario": {"method": "scenario"}}
    done = ccd.sweep("dual_tank", grid={"w_scale": args.scales}, variants=variants,
                     name="{variant}_w{w_scale:g}", out=out, draws=args.draws,
                     workers=args.workers, scheduler=args.scheduler)
    print(done.text())
    rows = []
    for s in args.scales:
        row = {"w_scale": s}
        runs = {r["point"]["variant"]: r for r in done.runs if r["point"]["w_scale"] == s}
        ol = runs["olccd"].get("objective")
        for key, r in runs.items():
            entry = {"status": r.get("result_status", r["status"]),
                     "objective_kg": r.get("objective")}
            if ol and r.get("objective") is not None:
                entry["gap_over_olccd"] = r["objective"] / ol - 1
            if r.get("certificate"):
                entry.update(violating=r["certificate"]["violating"],
                             worst=r["certificate"]["worst"])
            if r.get("error"):
                entry["error"] = r["error"]
            if r.get("file"):
                stats = ccd.load(out / r["file"]).stats
                if "calibration_passed" in stats:
                    entry["calibration_passed"] = stats["calibration_passed"]
            row[key] = entry
        rows.append(row)
        print(json.dumps(row))
    write_text_atomic(out / "summary.json", json.dumps(rows, indent=2) + "\n")
    figure(out / "w_sweep.png", rows, args.draws)
    print(f"wrote {out}/summary.json, {out}/w_sweep.png and {out}/sweep.json")


def figure(path: Path, rows: list, draws: int) -> None:
    fig = new_figure((7, 4), layout="constrained")
    ax = fig.subplots()
    for (key, label), style in zip(LABELS.items(), ("o-", "s-", "^-", "k--"), strict=True):
        pts = [(r["w_scale"], r[key]) for r in rows
               if key in r and r[key]["status"] in ("success", "budget")]
        if not pts:
            continue
        ax.plot([p[0] for p in pts], [p[1]["objective_kg"] for p in pts], style, label=label)
        for x, e in pts:
            if "violating" in e and key != "scenario":
                ax.annotate(f"{e['violating']}", (x, e["objective_kg"]),
                            textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("scale of the uncertainty box W (1 = the paper's)")
    ax.set_ylabel("working-fluid mass M_sys* (kg)")
    ax.set_title(f"Price of robustness (labels: draws of {draws} leaving a bound)")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path, dpi=130)


if __name__ == "__main__":  # guarded: Dask's worker processes import this file
    main()
