"""The paper's own figures (PNG, legible at paper size).

Case Studies 1 and 2 (the paper's Figs. 3 and 4) know the dual tank's channels (Q_h, m_e, m_f,
m_r, T_h). The generic pieces (drawing bounds, the Agg figure, atomic saving) and the robustness
histogram, which holds for any problem, live in :mod:`ccd.plot`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ccd.plot import COLORS, draw_bounds, new_figure, robustness_figure, save_figure

__all__ = ["case_study_figure", "robustness_figure"]


def case_study_figure(path, runs: Mapping[str, Sequence], planned: np.ndarray, t: np.ndarray,
                      T_h_bounds: tuple[float, float], title: str,
                      profile_styles: Sequence[str] = ("-",),
                      profile_labels: Sequence[str] = ("",)) -> Path:
    """Four panels as in the paper: (a) Q_h and m_e, (b) m_f, (c) m_r, (d) T_h.

    Parameters
    ----------
    path : path-like
        PNG to write (whole or not at all).
    runs : mapping design label -> sequence of Simulation (one per profile)
    planned : ndarray (n_steps, 3)
        The profile the designs were computed for (dashed in panel a when it differs).
    t : ndarray (n_steps + 1,)
        Sample instants (s).
    T_h_bounds : (float, float)
        T_h's bounds (red dashed in panel d).
    title : str
        Figure title.
    profile_styles, profile_labels : sequences
        Line style and label of each profile (solid, dotted, ...).

    Returns
    -------
    Path
        The file written.
    """
    fig = new_figure((10, 6.5))
    axes = fig.subplots(2, 2, sharex=True)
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
    draw_bounds(ax_th, *T_h_bounds)
    ax_th.set_ylabel("T_h (C)")
    ax_th.set_title("(d) heater temperature (red dashed: bounds)")
    for ax in (ax_mf, ax_mr, ax_th):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    for ax in (ax_mr, ax_th):
        ax.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)
