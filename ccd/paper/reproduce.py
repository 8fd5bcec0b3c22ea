"""The paper's reproduction (``ccd reproduce --out DIR``, ``make run``).

OL CCD, rCCD as in the paper (robust over the horizon, ``tube="horizon"``), rCCD certified
(``tube="mission"``), Case Study 1 (nominal profile), Case Study 2 (Profiles 1 and 2) and the
robustness certificate. Writes DIR/olccd.h5, DIR/rccd.h5, DIR/rccd_certified.h5, DIR/cs1.png,
DIR/cs2.png, DIR/robustness.png, DIR/table1.md and DIR/summary.json, and DIR/designs.png (the
three designs' trajectories by the generic :func:`ccd.plot`). Every file is written whole as
soon as it is ready, so an interrupted run keeps what it found.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import ccd
from ccd.paper.figures import case_study_figure
from ccd.plot import plot, robustness_figure
from ccd.report import design_table
from ccd.result import write_text_atomic

__all__ = ["reproduce", "PAPER_TABLE1"]

# Table 1 of Nash, Pangborn, Jain (values as printed; J* in kg).
PAPER_TABLE1 = {
    "OL CCD": {"C_c": 5.0, "C_h": 5.0, "T_f": 20.0, "R_s": 4.6, "M_f": 0.32, "M_r": 0.10,
               "T_h": 49.9, "T_c": 34.7, "T_r": 19.6, "J": 2.81},
    "rCCD": {"C_c": 5.0, "C_h": 5.0, "T_f": 20.0, "R_s": 4.9, "M_f": 0.35, "M_r": 0.10,
             "T_h": 48.0, "T_c": 7.5, "T_r": 7.5, "J": 2.84},
}

# The certified run starts from the paper-faithful design with a finer initial frame. It makes
# the reservoir flow m_f an expensive feedback actuator (LQR weight x100): reservoir fluid is
# consumed, so feedback on m_f drains the reservoir by amounts the mission tube must budget,
# while m_r returns its fluid to the loop. The mission tube covers the linearised deployed loop;
# the back-off calibration (up to 3 rounds of 300 evaluations, rCCD's default with
# tube="mission") then sizes the room left for the nonlinear plant's linearisation error from
# the adversarial check (docs/scenario.md and docs/robust-mpc.md give the measured trade-off).
CERTIFIED = {"tube": "mission", "lqr_r": {"m_f": 100.0}, "frame": 0.01, "max_evals": 800,
             "calibrate": 3, "calibrate_evals": 300}
DESIGNS = (("olccd", "OL CCD", {}),
           ("rccd", "rCCD (as in the paper)", {"tube": "horizon"}),
           ("rccd_certified", "rCCD certified", CERTIFIED))


def table1_markdown(results: dict) -> str:
    """Table 1 with our columns beside the paper's and the relative gaps over OL CCD."""
    ol = results["olccd"]
    names = [*ol.problem.param_names, *ol.problem.state_names]
    cols = {"OL CCD (Table 1)": [], "rCCD (Table 1)": []}
    for key, paper in (("OL CCD (Table 1)", PAPER_TABLE1["OL CCD"]),
                       ("rCCD (Table 1)", PAPER_TABLE1["rCCD"])):
        cols[key] = [f"{paper[n]:.4g}" for n in names] + [f"{paper['J']:.2f}"]
    labels = [label for key, label, _ in DESIGNS if key in results]
    table = design_table([results[k] for k, _, _ in DESIGNS if k in results], labels,
                         markdown=True, extra=cols)
    lines = ["# Table 1: optimal designs, OL CCD vs rCCD", "", table, ""]
    paper_gap = 0.010  # "just 1.0 % higher" (the paper's text; 2.84/2.81 rounds to 1.1 %)
    for key, label, _ in DESIGNS[1:]:
        if key in results:
            gap = results[key].objective / ol.objective - 1
            lines.append(f"- {label}: J* = {results[key].objective:.4f} kg, "
                         f"{100 * gap:+.2f} % over OL CCD (paper: {100 * paper_gap:+.1f} %).")
    if "rccd_certified" in results and "rccd" in results:
        price = results["rccd_certified"].objective / results["rccd"].objective - 1
        lines.append(f"- The certificate's price over rCCD as in the paper: {100 * price:+.2f} %.")
    lines += ["", "Only J*, C_c, C_h, M_f0 and M_r0 are meaningful to compare: T_f, R_s and the "
              "initial temperatures do not enter the objective and are degenerate "
              "(docs/scenario.md)."]
    return "\n".join(lines) + "\n"


def reproduce(out: Path, n_draws: int = 1000, workers: int | None = None,
              max_evals: int | None = None, progress: bool = True, seed: int = 0,
              reuse: bool = False) -> dict:
    """Run the whole reproduction; returns the summary written to DIR/summary.json.

    With ``reuse``, designs already saved in DIR (from an earlier or interrupted run) are
    loaded instead of solved again; the case studies, figures and tables are redone.
    """
    from ccd.progress import bar
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    problem = ccd.problems.get("dual_tank")
    summary: dict = {"problem": "dual_tank", "timings_s": {}, "designs": {},
                     "case_study_1": {}, "case_study_2": {}, "robustness": {},
                     "adversarial": {}}
    stages = bar(7, "reproduce", "stage", disable=not progress)  # lines in a log
    results: dict = {}

    def write_summary():
        write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, default=float) + "\n")

    try:
        def saved(key):
            path = out / f"{key}.h5"
            if reuse and path.exists():
                r = ccd.load(path)
                if r.status.ok and r.status is not ccd.Status.INTERRUPTED:
                    summary["timings_s"][key] = r.stats.get(
                        "t_total_all_s", r.stats.get("t_total_s", r.stats.get("t_solve_s", 0.0)))
                    summary.setdefault("reused", []).append(key)
                    return r
            return None

        t0 = time.perf_counter()
        results["olccd"] = saved("olccd") or ccd.solve(problem, method="olccd")
        results["olccd"].save(out / "olccd.h5")
        summary["timings_s"].setdefault("olccd", time.perf_counter() - t0)
        stages.update()
        for key, label, extra in DESIGNS[1:]:
            stages.set_description(f"reproduce: {label}")
            again = saved(key)
            if again is not None:
                results[key] = again
                stages.update()
                continue
            t0 = time.perf_counter()
            start = results["rccd"] if key == "rccd_certified" else results["olccd"]
            opts = {"start": start, "progress": progress, **extra}
            if workers:
                opts["workers"] = workers
            if max_evals:
                opts["max_evals"] = max_evals
                opts.pop("calibrate_evals", None)  # rCCD's default: half the budget
            results[key] = ccd.solve(problem, method="rccd", **opts)
            results[key].save(out / f"{key}.h5")
            summary["timings_s"][key] = time.perf_counter() - t0
            stages.update()
            if results[key].status is ccd.Status.INTERRUPTED:
                raise KeyboardInterrupt
        for key, label, _ in DESIGNS:
            r = results[key]
            summary["designs"][key] = {
                "label": label, "status": r.status.value, "objective_kg": r.objective,
                "gap_over_olccd": r.objective / results["olccd"].objective - 1,
                "design": r.design, "initial_state": r.initial_state,
                "evaluations": r.stats.get("evaluations_total", r.stats.get("evaluations"))}
            if key == "rccd_certified" and "rccd" in results:
                # the price of the mission-long guarantee over the paper's per-horizon one
                summary["designs"][key]["gap_over_rccd_paper"] = (
                    r.objective / results["rccd"].objective - 1)
            if "calibration" in r.stats:
                cal = r.stats["calibration"]
                summary["designs"][key]["calibration"] = {
                    "passed": r.stats["calibration_passed"], "rounds": len(cal) - 1,
                    "backoff": cal[-1]["backoff"],
                    "evaluations_total": r.stats["evaluations_total"]}
        write_text_atomic(out / "table1.md", table1_markdown(results))
        write_summary()
        # the generic figure of the design set: every design's own trajectory, overlaid
        shown = [(results[k], label) for k, label, _ in DESIGNS
                 if k == "olccd" or results[k].schedule is not None]
        plot([r for r, _ in shown], labels=[label for _, label in shown],
             out=out / "designs.png")

        stages.set_description("reproduce: case studies")
        t0 = time.perf_counter()
        bounds = (problem.states[2].lb, problem.states[2].ub)
        feasible = {k: r for k, r in results.items() if r.schedule is not None or k == "olccd"}
        cs1 = {label: [ccd.simulate(results[k], "nominal", problem=problem)]
               for k, label, _ in DESIGNS if k in feasible}
        for (k, _, _), sims in zip([d for d in DESIGNS if d[0] in feasible], cs1.values(),
                                       strict=True):
            summary["case_study_1"][k] = _report_summary(sims[0].report)
        case_study_figure(out / "cs1.png", cs1, problem.d_nominal, problem.t, bounds,
                          "Case Study 1: perfect disturbance knowledge (nominal profile)")
        cs2 = {label: [ccd.simulate(results[k], prof, problem=problem)
                       for prof in ("profile1", "profile2")]
               for k, label, _ in DESIGNS if k in feasible}
        for (k, _, _), sims in zip([d for d in DESIGNS if d[0] in feasible], cs2.values(),
                                   strict=True):
            summary["case_study_2"][k] = {s.profile: _report_summary(s.report) for s in sims}
        case_study_figure(out / "cs2.png", cs2, problem.d_nominal, problem.t, bounds,
                          "Case Study 2: unplanned loads (Profile 1 solid, Profile 2 dotted)",
                          profile_styles=("-", ":"), profile_labels=("P1", "P2"))
        summary["timings_s"]["case_studies"] = time.perf_counter() - t0
        write_summary()
        stages.update(2)

        stages.set_description("reproduce: robustness")
        t0 = time.perf_counter()
        reports = {label: ccd.robustness(results[k], n=n_draws, seed=seed, problem=problem)
                   for k, label, _ in DESIGNS if k in feasible}
        for (k, _, _), rep in zip([d for d in DESIGNS if d[0] in feasible], reports.values(),
                                  strict=True):
            summary["robustness"][k] = rep.summary()
        robustness_figure(out / "robustness.png", reports)
        summary["adversarial"] = {k: ccd.adversarial(results[k], problem=problem).summary()
                                  for k, _, _ in DESIGNS if k in feasible}
        summary["timings_s"]["robustness"] = time.perf_counter() - t0
        stages.update(2)
    except KeyboardInterrupt:
        summary["interrupted"] = True
        write_summary()
        raise
    finally:
        stages.close()
    summary["timings_s"]["total"] = sum(v for k, v in summary["timings_s"].items()
                                        if k != "total")
    write_summary()
    return summary


def _report_summary(report) -> dict:
    return {"ok": report.ok, "max_state_violation": report.max_of("state"),
            "max_violation": report.max_violation, "violated": report.violated()}
