"""The price of robustness against the size of the uncertainty box W (beyond the paper).

For each scale s of W (Q_h +-0.4 s kW, T_s +-1 s K, m_e +-0.2 s g/s): OL CCD, rCCD as in the
paper and rCCD certified (the reproduction's settings), each certified on 1000 draws inside the
scaled W. Writes results/w_sweep/{summary.json, w_sweep.png}; every design is saved as it is
found (an interrupted sweep keeps them; ``--reuse`` loads them).

Run: ``python examples/w_sweep.py [--scales 0.5 1 1.5 2] [--reuse] [--max-evals N]`` (about
2.5 min per scale on 2 cores with the reproduction's budgets).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import ccd  # noqa: E402
from ccd.paper.reproduce import CERTIFIED  # noqa: E402
from ccd.result import write_text_atomic  # noqa: E402

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0, 1.5, 2.0])
parser.add_argument("--out", default="results/w_sweep")
parser.add_argument("--draws", type=int, default=1000)
parser.add_argument("--reuse", action="store_true")
parser.add_argument("--max-evals", type=int, default=None,
                    help="NOMAD budget of each rCCD search (default: the reproduction's)")
args = parser.parse_args()
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
rows = []
budget = {}
if args.max_evals:
    budget = {"max_evals": args.max_evals, "calibrate_evals": max(args.max_evals // 2, 1)}


def solved(path, solve):
    if args.reuse and path.exists():
        return ccd.load(path)
    r = solve()
    r.save(path)
    return r


for s in args.scales:
    problem = ccd.problems.get("dual_tank", w_scale=s)
    ol = solved(out / f"olccd_w{s:g}.h5", lambda p=problem: ccd.solve(p, method="olccd"))
    paper = solved(out / f"rccd_w{s:g}.h5", lambda p=problem, o=ol: ccd.solve(
        p, method="rccd", start=o, tube="horizon", **budget))
    start = paper if paper.status.ok else ol
    cert = solved(out / f"rccd_certified_w{s:g}.h5", lambda p=problem, st=start: ccd.solve(
        p, method="rccd", start=st, **{**CERTIFIED, **budget}))
    row = {"w_scale": s}
    for key, r in (("olccd", ol), ("rccd", paper), ("rccd_certified", cert)):
        entry = {"status": r.status.value, "objective_kg": r.objective,
                 "gap_over_olccd": r.objective / ol.objective - 1}
        if r.status.ok:
            rep = ccd.robustness(r, n=args.draws, seed=0, problem=problem)
            entry.update(violating=int(round(rep.share_violating * rep.n)), worst=rep.worst)
        if "calibration_passed" in r.stats:
            entry["calibration_passed"] = r.stats["calibration_passed"]
        row[key] = entry
    rows.append(row)
    print(json.dumps(row))
    write_text_atomic(out / "summary.json", json.dumps(rows, indent=2) + "\n")

fig, ax = plt.subplots(figsize=(7, 4))
for key, label, style in (("olccd", "OL CCD", "o-"), ("rccd", "rCCD (paper)", "s-"),
                          ("rccd_certified", "rCCD certified", "^-")):
    pts = [(r["w_scale"], r[key]) for r in rows if r[key]["status"] in ("success", "budget")]
    if not pts:
        continue
    xs = [p[0] for p in pts]
    ax.plot(xs, [p[1]["objective_kg"] for p in pts], style, label=label)
    for x, e in pts:
        if "violating" in e:
            ax.annotate(f"{e['violating']}", (x, e["objective_kg"]), textcoords="offset points",
                        xytext=(4, 4), fontsize=8)
ax.set_xlabel("scale of the uncertainty box W (1 = the paper's)")
ax.set_ylabel("working-fluid mass M_sys* (kg)")
ax.set_title(f"Price of robustness (labels: draws of {args.draws} leaving a bound)")
ax.grid(alpha=0.3)
ax.legend()
fig.tight_layout()
tmp = out / ".w_sweep.png.tmp.png"
fig.savefig(tmp, dpi=130)
tmp.replace(out / "w_sweep.png")
print(f"wrote {out}/summary.json and {out}/w_sweep.png")
