"""Figures of the reproduction (PNG, legible at paper size).

Case Studies 1 and 2 (the paper's Figs. 3 and 4) and the robustness certificate.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["case_study_figure", "robustness_figure"]

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple")


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=150)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        fig.clf()
    return path


def case_study_figure(path, runs: Mapping[str, Sequence], planned: np.ndarray, t: np.ndarray,
                      T_h_bounds: tuple[float, float], title: str,
                      profile_styles: Sequence[str] = ("-",),
                      profile_labels: Sequence[str] = ("",)) -> Path:
    """Four panels as in the paper: (a) Q_h and m_e, (b) m_f, (c) m_r, (d) T_h.

    Parameters
    ----------
    runs : mapping design label -> sequence of Simulation (one per profile)
    planned : ndarray (n_steps, 3)
        The profile the designs were computed for (dashed in panel a when it differs).
    profile_styles, profile_labels : sequences
        Line style and label of each profile (solid, dotted, ...).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    (ax_d, ax_mf), (ax_mr, ax_th) = axes
    tk = t[:-1]
    first = next(iter(runs.values()))
    ax_me = ax_d.twinx()
    if any(not np.array_equal(s.d, planned) for s in first):
        ax_d.step(tk, planned[:, 0], "k--", where="post", lw=1, label="Q_h planned")
        ax_me.step(tk, 1e3 * planned[:, 2], "--", color="tab:red", where="post", lw=1,
                   label="m_e planned")
    for sim, style, lab in zip(first, profile_styles, profile_labels, strict=False):
        ax_d.step(tk, sim.d[:, 0], "k", ls=style, where="post", lw=1.2,
                  label=f"Q_h {lab}".strip())
        ax_me.step(tk, 1e3 * sim.d[:, 2], color="tab:red", ls=style, where="post", lw=1.2,
                   label=f"m_e {lab}".strip())
    ax_d.set_ylabel("Q_h (kW)")
    ax_me.set_ylabel("m_e (g/s)", color="tab:red")
    ax_d.set_title("(a) heat load and exit flow")
    h1, l1 = ax_d.get_legend_handles_labels()
    h2, l2 = ax_me.get_legend_handles_labels()
    ax_d.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper center", ncol=3,
                bbox_to_anchor=(0.5, -0.08), frameon=False)
    for (label, sims), color in zip(runs.items(), COLORS, strict=False):
        for sim, style, lab in zip(sims, profile_styles, profile_labels, strict=False):
            name = f"{label} {lab}".strip()
            ax_mf.step(tk, 1e3 * sim.u[:, 0], color=color, ls=style, where="post", label=name)
            ax_mr.step(tk, sim.u[:, 1], color=color, ls=style, where="post", label=name)
            ax_th.plot(t, sim.x[:, 2], color=color, ls=style, label=name)
    ax_mf.set_ylabel("m_f (g/s)")
    ax_mf.set_title("(b) reservoir tank flow")
    ax_mr.set_ylabel("m_r (kg/s)")
    ax_mr.set_title("(c) recirculation tank flow")
    for b in T_h_bounds:
        ax_th.axhline(b, color="red", ls="--", lw=1)
    ax_th.set_ylabel("T_h (C)")
    ax_th.set_title("(d) heater temperature (red dashed: bounds)")
    for ax in (ax_mf, ax_mr, ax_th):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    for ax in (ax_mr, ax_th):
        ax.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def robustness_figure(path, reports: Mapping[str, object], threshold: float = 1e-3) -> Path:
    """Distribution of the worst state violation per draw, one histogram per design."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    values = {k: np.asarray(r.worst_per_draw) for k, r in reports.items()}
    finite = np.concatenate([v[np.isfinite(v)] for v in values.values()])
    lo = min(finite.min(), -1e-3) if finite.size else -1e-2
    hi = max(finite.max(), 10 * threshold) if finite.size else 0.1
    # symmetric-log axis: the draws inside the bounds and the small and large violations
    # all stay visible
    lin = 1e-5
    bins = np.concatenate([-np.geomspace(-lo, lin, 15), np.linspace(-lin, lin, 3)[1:-1],
                           np.geomspace(lin, hi * 1.05, 40)])
    ax.set_xscale("symlog", linthresh=lin)
    for (label, v), color in zip(values.items(), COLORS, strict=False):
        r = reports[label]
        ax.hist(v, bins=bins, alpha=0.55, color=color,
                label=f"{label}: {np.sum(v > threshold)}/{r.n} draws violate")
    ax.axvline(threshold, color="red", ls="--", lw=1, label=f"threshold {threshold:g}")
    ax.set_xlabel("worst state violation per draw (share of the bound's range; <= 0: inside)")
    ax.set_ylabel("draws")
    n = next(iter(reports.values())).n
    ax.set_title(f"Robustness over {n} disturbance draws inside W")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out
