"""What a study (``ccd.study``) writes about its designs: the summaries and DIR/table.md.

Each design's and each bound's entry of DIR/summary.json, the gaps between objectives, and
:func:`table_markdown` (one row per method, then the designs in Table 1's layout).
"""

from __future__ import annotations

import numpy as np

# key, label, method (the study's designs, in order)
DESIGNS = (("olccd", "OL CCD", "olccd"),
           ("rccd", "rCCD (paper)", "rccd"),
           ("rccd_certified", "rCCD certified", "rccd"))


def _elapsed(r) -> float:
    stats = r.stats
    return float(stats.get("t_total_all_s", stats.get("t_total_s", 0.0)))


def _gap(value: float, base: float | None) -> float | None:
    if base is None or not np.isfinite(base) or base == 0 or not np.isfinite(value):
        return None
    return float(value / base - 1)



def _json(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)


def _design_summary(r, label: str) -> dict:
    out = {"label": label, "method": r.method, "status": r.status.value, "message": r.message,
           "objective": float(r.objective), "design": r.design,
           "initial_state": r.initial_state, "time_s": _elapsed(r),
           "evaluations": r.stats.get("evaluations_total", r.stats.get("evaluations"))}
    if "calibration" in r.stats:
        cal = r.stats["calibration"]
        out["calibration"] = {"passed": r.stats.get("calibration_passed"),
                              "rounds": len(cal) - 1, "backoff": cal[-1]["backoff"]}
    return out


def _bound_summary(r) -> dict:
    return {"status": r.status.value, "message": r.message, "objective": float(r.objective),
            "design": r.design, "initial_state": r.initial_state, "time_s": _elapsed(r),
            "n_scenarios": r.stats.get("n_scenarios"), "scenarios": r.stats.get("scenarios"),
            "trajectory_term": r.stats.get("trajectory_term")}


def _fmt(v, spec: str = ".4f") -> str:
    return "" if v is None else format(v, spec)


def _pct(v) -> str:
    return "" if v is None else f"{100 * v:+.2f} %"


def table_markdown(summary: dict, results: dict) -> str:
    """Return DIR/table.md.

    One row per method (J, gaps, certificate, adversarial check, time), then the designs in
    Table 1's layout.
    """
    lines = [f"# Study of `{summary['problem']}`", "",
             "| method | status | J | over OL CCD | over the scenario bound | draws violating "
             f"(of {summary['draws']}, all rows) | adversarial worst | solve time (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for key, label, _ in DESIGNS:
        d = summary["designs"].get(key)
        if d is None:
            continue
        rob = summary["robustness"].get(key)
        adv = summary["adversarial"].get(key)
        lines.append(
            f"| {label} | {d['status']} | {d['objective']:.6g} | {_pct(d.get('gap_over_olccd'))}"
            f" | {_pct(d.get('gap_over_bound'))} | "
            + ("" if rob is None else f"{rob['violating']}")
            + " | " + ("" if adv is None else f"{adv['worst']:+.3g}"
                       + (" (passes)" if adv.get("passed") else " (fails)"))
            + f" | {d['time_s']:.1f} |")
    b = summary.get("bound")
    if b is not None:
        ol = summary["designs"].get("olccd", {}).get("objective")
        lines.append(f"| scenario bound ({b['n_scenarios']} scenarios) | {b['status']} | "
                     f"{b['objective']:.6g} | {_pct(_gap(b['objective'], ol))} | | | | "
                     f"{b['time_s']:.1f} |")
    hb = summary.get("hardware_bounds") or {}
    if hb:
        lines += ["", "Each rCCD design's gap over the bound, split: the bound with its hardware "
                  "(p, x_0) held, over the bound (the hardware's share), and the design over "
                  "that (its controller's share: causality, the affine policy, the back-off).",
                  "", "| design | bound at its hardware | hardware's share | controller's share |",
                  "|---|---|---|---|"]
        for key, label, _ in DESIGNS:
            if key in hb:
                e = hb[key]
                value = (f"{e['objective']:.6g}" if e["status"] in ("success", "budget")
                         else f"none ({e['status']})")
                lines.append(f"| {label} | {value} | "
                             f"{_pct(e.get('hardware_share'))} | "
                             f"{_pct(e.get('controller_share'))} |")
    shown = [results[k] for k, _, _ in DESIGNS if k in results]
    if shown:
        from ccd.report import design_table
        labels = [label for k, label, _ in DESIGNS if k in results]
        if "scenario" in results:
            shown.append(results["scenario"])
            labels.append("scenario bound")
        lines += ["", design_table(shown, labels, markdown=True)]
    lines += ["", f"Total time {summary['timings_s'].get('total', 0.0):.0f} s"
              + ("" if summary.get("complete") else " (incomplete)") + "."]
    return "\n".join(lines) + "\n"
