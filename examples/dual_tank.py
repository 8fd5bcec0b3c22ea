"""The dual-tank thermal-management system, the whole story through the Python API.

1. OL CCD (Eq. 6): open-loop co-design with full preview of the load profile.
2. rCCD (Alg. 1): robust CCD with the receding-horizon robust MPC in the loop, as in the paper
   (robust over each horizon) and certified (robust over the whole deployed mission).
3. Deployment without optimisation on the planned and on unplanned loads (Case Studies 1, 2).
4. A robustness certificate over many disturbance draws inside W.

Run: ``python examples/dual_tank.py [--quick]`` (``--quick``: small budgets, a minute or so).
"""

from __future__ import annotations

import sys
from pathlib import Path

import ccd
from ccd.paper.reproduce import CERTIFIED  # tube="mission" and its weights (docs/scenario.md)
from ccd.report import design_table

quick = "--quick" in sys.argv
out = Path("results/example")
out.mkdir(parents=True, exist_ok=True)
problem = ccd.problems.get("dual_tank")
budget = {"max_evals": 150} if quick else {}
calibration = {"calibrate_evals": 75} if quick else {}

# 1. open-loop CCD: the lower bound (it knows the future exactly)
ol = ccd.solve(problem, method="olccd")
ol.save(out / "olccd.h5")

# 2. robust CCD: NOMAD outside, robust MPC inside; start from the OL design
paper = ccd.solve(problem, method="rccd", start=ol, tube="horizon", **budget)
certified = ccd.solve(problem, method="rccd", start=paper,
                      **{**CERTIFIED, **budget, **calibration})
for name, r in (("rccd", paper), ("rccd_certified", certified)):
    r.save(out / f"{name}.h5")

designs = {"OL CCD": ol, "rCCD (paper)": paper, "rCCD certified": certified}
print(design_table(list(designs.values()), list(designs)))
for label, r in list(designs.items())[1:]:
    print(f"{label}: {100 * (r.objective / ol.objective - 1):+.2f} % mass over OL CCD "
          f"({r.status.value}, {r.stats.get('evaluations_total', r.stats['evaluations'])} "
          f"evaluations; {r.message})")

# 3. deployment: stored inputs (OL) or stored schedule u = c + K (x - x_e) + u_e (rCCD)
for profile in ("nominal", "profile1", "profile2"):
    for label, r in designs.items():
        if r.status.ok:
            rep = ccd.simulate(r, profile).report
            verdict = "all constraints hold" if rep.ok else f"violates {rep.violated()}"
            print(f"{profile:9s} {label:15s} worst state violation "
                  f"{rep.max_of('state'):+.4f} of range: {verdict}")

# 4. robustness certificate: the same 1000 (or 200) draws for every design
n = 200 if quick else 1000
for label, r in designs.items():
    if r.status.ok:
        rep = ccd.robustness(r, n=n, seed=0)
        print(f"{label:15s} {rep.share_violating:6.1%} of {n} draws violate a state bound "
              f"(worst {rep.worst:+.4f} of range; most often {rep.most_failing or 'none'})")

# A saved design is all a controller needs online: no optimisation.
again = ccd.load(out / "rccd_certified.h5")
if again.schedule is not None:
    print("schedule stored:", {k: getattr(again.schedule, k).shape for k in ("c", "K", "x_e",
                                                                              "u_e")})
