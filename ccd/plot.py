"""Generic figures of designs, for any problem (PNG, legible at paper size).

:func:`plot` draws every state, input and disturbance of one design or several overlaid, with
the bounds of each signal; :func:`robustness_figure` draws the distribution of the worst state
violation per draw of :func:`ccd.robustness`. The helpers (:func:`new_figure`,
:func:`draw_bounds`, :func:`draw_signal`, :func:`save_figure`) are shared with the paper's own
figures (``ccd.paper.figures``). Figures are drawn with matplotlib's Agg canvas, never through
pyplot's global state, and files are written whole or not at all.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ccd.errors import ProblemDefinitionError

__all__ = ["plot", "robustness_figure", "new_figure", "save_figure", "draw_bounds",
           "draw_signal", "axis_label", "COLORS"]

# design colours (red is kept for the bounds)
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink",
          "tab:olive", "tab:cyan", "tab:gray")
FONT_SIZE = 8  # smallest text on a figure, in points
_BOUND_STYLE = {"color": "red", "ls": "--", "lw": 1}


def new_figure(figsize: tuple[float, float], **kwargs):
    """Return a matplotlib Figure drawn on the Agg canvas (no pyplot, no global backend).

    Parameters
    ----------
    figsize : (float, float)
        Width and height in inches.
    **kwargs
        Passed to :class:`matplotlib.figure.Figure` (e.g. ``layout="constrained"``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize, **kwargs)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: str | os.PathLike, dpi: int = 150) -> Path:
    """Write a figure as PNG, whole or not at all.

    The PNG is written under a temporary name in the target folder, then renamed into place;
    on any error the temporary file is removed and the target is untouched.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : path-like
        Target file (its folder is created if needed).
    dpi : int
        Resolution.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    if path.is_dir():
        raise ProblemDefinitionError(f"figure path {str(path)!r} is a folder; expected a file.")
    from ccd.result import atomic_path  # the user's umask, removed on any error
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path


def draw_bounds(ax, lb: float, ub: float) -> None:
    """Draw a signal's finite bounds as red dashed horizontal lines (infinite ones skipped)."""
    for b in (lb, ub):
        if b is not None and math.isfinite(b):
            ax.axhline(b, **_BOUND_STYLE)


def draw_signal(ax, t: np.ndarray, values: np.ndarray, *, step: bool = False,
                lb: float = -math.inf, ub: float = math.inf, **style) -> None:
    """Draw one signal over time, with its bounds.

    Parameters
    ----------
    ax : matplotlib Axes
    t : ndarray
        Sample instants: n+1 for a state (``values`` has n+1 points), the n+1 edges of the n
        samples of a piecewise-constant signal with ``step=True``.
    values : ndarray
        The signal.
    step : bool
        Zero-order hold (inputs, disturbances): drawn as stairs over ``t``.
    lb, ub : float
        Bounds (red dashed; infinite ones skipped).
    **style
        Line style (``color``, ``ls``, ``label``, ...).
    """
    if step:
        ax.stairs(np.asarray(values, float), np.asarray(t, float), baseline=None, **style)
    else:
        ax.plot(t, values, **style)
    draw_bounds(ax, lb, ub)


def axis_label(name: str, unit: str) -> str:
    """Return ``"name (unit)"``, or the name alone for a signal without unit."""
    return f"{name} ({unit})" if unit else name


def _labels(results: Sequence, labels: Sequence[str] | None) -> list[str]:
    if labels is not None:
        labels = [str(v) for v in labels]
        if len(labels) != len(results):
            raise ProblemDefinitionError(
                f"labels has {len(labels)} entries; expected {len(results)}, one per result."
            )
        return labels
    methods = [r.method for r in results]
    return [m if methods.count(m) == 1 else f"{m} ({i + 1})" for i, m in enumerate(methods)]


def _check(results) -> list:
    from ccd.result import Result
    items = [results] if isinstance(results, Result) else list(results)
    if not items:
        raise ProblemDefinitionError("results is empty; expected one Result or more.")
    for i, r in enumerate(items):
        if not isinstance(r, Result):
            raise ProblemDefinitionError(
                f"results[{i}] is a {type(r).__name__}; expected a ccd Result."
            )
    first = items[0].problem
    for i, r in enumerate(items[1:], start=1):
        for group in ("state", "input", "disturbance"):
            a, b = getattr(first, f"{group}_names"), getattr(r.problem, f"{group}_names")
            if a != b:
                raise ProblemDefinitionError(
                    f"results[{i}] has {group}s {list(b)}; expected {list(a)} as results[0] "
                    "(designs overlaid must be of one problem)."
                )
    return items


def _layout(counts: Sequence[int]) -> tuple[int, list[tuple[int, int]]]:
    """Columns and the (row, column) cell of every panel; each group starts a new row."""
    total = sum(counts)
    ncols = 1 if total <= 4 else min(3, max(counts))
    cells, row = [], 0
    for n in counts:
        for i in range(n):
            cells.append((row + i // ncols, i % ncols))
        row += -(-n // ncols) if n else 0
    return ncols, cells


def plot(results, profile: str | None = None, out: str | os.PathLike | None = None,
         labels: Sequence[str] | None = None):
    """Draw every state, input and disturbance of one or several designs of any problem.

    One small panel per state and per input with its bounds (red dashed; infinite bounds are
    skipped) and one per disturbance (the profile used, over the uncertainty box W around the
    plan). Several designs are overlaid in distinct colours, with one legend.

    Parameters
    ----------
    results : Result or sequence of Result
        Designs of one problem.
    profile : str, optional
        None: each design's stored trajectory (what it was computed for). A profile name
        (``"nominal"``, ``"profile1"``, ...): each design deployed on the nonlinear plant with
        :func:`ccd.simulate` first.
    out : path-like, optional
        PNG to write (whole or not at all).
    labels : sequence of str, optional
        One legend label per design (default: the method, numbered when repeated).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ProblemDefinitionError
        If ``results`` is empty, holds something other than a Result, mixes problems, or
        ``labels`` has the wrong length.
    UnknownNameError
        If ``profile`` is not a profile of the problem.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    items = _check(results)
    names = _labels(items, labels)
    s = items[0].problem
    if profile is None:
        runs = [(r.t, r.x, r.u, r.d) for r in items]
        what = "design trajectories"
    else:
        from ccd.analysis.simulate import simulate
        sims = [simulate(r, profile) for r in items]
        runs = [(sim.t, sim.x, sim.u, sim.d) for sim in sims]
        what = f"deployed on profile {profile!r}"
    groups = (("state", s.state_names, s.state_units, s.x_lb, s.x_ub),
              ("input", s.input_names, s.input_units, s.u_lb, s.u_ub),
              ("disturbance", s.disturbance_names, s.disturbance_units, None, None))
    counts = [len(g[1]) for g in groups]
    ncols, cells = _layout(counts)
    nrows = max(r for r, _ in cells) + 1
    fig = new_figure((3.2 * ncols + 0.5, 1.7 * nrows + 0.9), layout="constrained")
    grid = fig.add_gridspec(nrows, ncols)
    axes, first = [], None
    for row, col in cells:
        ax = fig.add_subplot(grid[row, col], sharex=first)
        if first is None:
            first = ax
        axes.append(ax)
    colors = [COLORS[i % len(COLORS)] for i in range(len(items))]
    same_d = all(np.array_equal(run[3], runs[0][3]) for run in runs)
    panel = iter(axes)
    for kind, sig_names, units, lbs, ubs in groups:
        for j, (name, unit) in enumerate(zip(sig_names, units, strict=True)):
            ax = next(panel)
            if kind == "disturbance":
                t = runs[0][0]
                lo = np.append(s.d_nominal[:, j] + s.w_lb[j], s.d_nominal[-1, j] + s.w_lb[j])
                hi = np.append(s.d_nominal[:, j] + s.w_ub[j], s.d_nominal[-1, j] + s.w_ub[j])
                if np.any(hi > lo):
                    ax.fill_between(t, lo, hi, step="post", color="0.85", lw=0)
                for (t, _, _, d), color in zip(runs[:1] if same_d else runs,
                                               ["k"] if same_d else colors, strict=True):
                    draw_signal(ax, t, d[:, j], step=True, color=color, lw=1.2)
            else:
                for (t, x, u, _), color in zip(runs, colors, strict=True):
                    values = x[:, j] if kind == "state" else u[:, j]
                    draw_signal(ax, t, values, step=kind == "input", color=color, lw=1.2)
                draw_bounds(ax, lbs[j], ubs[j])
            ax.set_ylabel(axis_label(name, unit), fontsize=FONT_SIZE + 1)
            ax.set_title(kind, fontsize=FONT_SIZE, loc="left", color="0.35")
            ax.tick_params(labelsize=FONT_SIZE)
            ax.grid(alpha=0.3)
    occupied = set(cells)
    for ax, (row, col) in zip(axes, cells, strict=True):
        below = any((r, col) in occupied for r in range(row + 1, nrows))
        ax.tick_params(labelbottom=not below)
        if not below:
            ax.set_xlabel("time (s)", fontsize=FONT_SIZE + 1)
    handles = [Line2D([], [], color=c, lw=1.5, label=n) for c, n in zip(colors, names,
                                                                         strict=True)]
    handles.append(Line2D([], [], label="bounds", **_BOUND_STYLE))
    if same_d:
        handles.append(Line2D([], [], color="k", lw=1.2, label="disturbance"))
    handles.append(Patch(color="0.85", label="plan + W"))
    fig.legend(handles=handles, loc="outside lower center",
               ncol=min(len(handles), 4 if ncols > 1 else 2), fontsize=FONT_SIZE, frameon=False)
    fig.suptitle(f"{s.name}: {what}", fontsize=FONT_SIZE + 2)
    if out is not None:
        save_figure(fig, out)
    return fig


def robustness_figure(path, reports: Mapping[str, object], threshold: float = 1e-3) -> Path:
    """Distribution of the worst constraint-row violation per draw, one histogram per design.

    Parameters
    ----------
    path : path-like
        PNG to write (whole or not at all).
    reports : mapping label -> robustness report
        Reports of :func:`ccd.robustness` (``worst_per_draw``, ``n``), for any problem.
    threshold : float
        Share of a bound's range above which a draw counts as violating (red dashed line).

    Returns
    -------
    Path
        The file written.
    """
    fig = new_figure((7, 4))
    ax = fig.subplots()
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
    ax.set_xlabel("worst constraint-row violation per draw (share of its scale; <= 0: inside)")
    ax.set_ylabel("draws")
    n = next(iter(reports.values())).n
    ax.set_title(f"Robustness over {n} disturbance draws inside W")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
