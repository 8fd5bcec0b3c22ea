"""What a sweep reports: :class:`SweepResult` and the figure ``OUT/sweep.png``.

The figure draws the objective and the certificate's failures against the first swept key,
with ``ccd.plot``'s helpers.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

from ccd.errors import UnknownNameError
from ccd.sweep_spec import _fmt


@dataclass(frozen=True)
class SweepResult:
    """What :func:`sweep` did.

    Attributes
    ----------
    out : Path
        The sweep's folder.
    index : Path
        ``out/sweep.json``.
    figure : Path or None
        ``out/sweep.png`` (None when no run is done).
    runs : list of dict
        The index's entries, in grid order (the ``ccd.sweep`` docstring).
    interrupted : str or None
        The signal that stopped the sweep.
    """

    out: Path
    index: Path
    figure: Path | None
    runs: list
    interrupted: str | None = None

    def count(self, status: str) -> int:
        """Return the number of runs with this status (``"done"``, ``"failed"``, ...)."""
        return sum(1 for r in self.runs if r["status"] == status)

    @property
    def complete(self) -> bool:
        """Whether every point is done."""
        return all(r["status"] == "done" for r in self.runs)

    def load(self, name: str):
        """Return the saved design of the run ``name``."""
        from ccd.result import load
        entry = next((r for r in self.runs if r["name"] == name), None)
        if entry is None or not entry.get("file"):
            raise UnknownNameError(f"sweep run {name!r} has no design; runs with one: "
                                   f"{[r['name'] for r in self.runs if r.get('file')]}.")
        return load(self.out / entry["file"])

    def text(self) -> str:
        """Return one line per run: its point, status, objective, certificate and worker."""
        lines = []
        width = max([len(r["name"]) for r in self.runs] + [5])
        for r in self.runs:
            line = f"{r['name']:{width}s}  {r['status']:11s}"
            if r["status"] == "done":
                line += f" {r.get('result_status', ''):10s} J = {r.get('objective', math.nan):.6g}"
                cert = r.get("certificate")
                if cert:
                    line += f", {cert['violating']}/{cert['n']} draws violate"
                w = r.get("worker") or {}
                if w:
                    line += f"  [{w.get('host', '?')} pid {w.get('pid', '?')}, " \
                            f"{r.get('times', {}).get('run_s', math.nan):.1f} s]"
            elif r.get("error"):
                line += f" {r['error']}"
            lines.append(line)
        return "\n".join(lines)


# ------------------------------------------------------------------ the figure
def _figure(path: Path, axes, entries: list, draws: int) -> Path:
    """Objective and certificate failures against the first swept key (``ccd.sweep`` docs)."""
    from ccd.plot import COLORS, FONT_SIZE, new_figure, save_figure
    keys = [k for k, _, _ in axes]
    xkey = keys[0] if keys else ("variant" if any("variant" in e["point"] for e in entries)
                                 else None)
    xs_all = [e["point"].get(xkey) if xkey else e["name"] for e in entries]
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in xs_all)
    order = list(dict.fromkeys(_fmt(v) for v in xs_all))

    def where(v):
        return float(v) if numeric else order.index(_fmt(v))
    series: dict[str, list] = {}
    for e, x in zip(entries, xs_all, strict=True):
        rest = [f"{k}={_fmt(v)}" for k, v in e["point"].items() if k != xkey]
        series.setdefault(", ".join(rest), []).append((where(x), e))
    panels = 2 if draws else 1
    fig = new_figure((7, 2.6 * panels + 0.8), layout="constrained")
    axs = fig.subplots(panels, 1, sharex=True, squeeze=False)[:, 0]
    for (label, pts), color in zip(series.items(), itertools.cycle(COLORS), strict=False):
        pts.sort(key=lambda t: t[0])
        good = [(x, e) for x, e in pts if e["status"] == "done"
                and e.get("result_status") in ("success", "budget")]
        bad = [(x, e) for x, e in pts if e["status"] == "done" and (x, e) not in good]
        failed = [(x, e) for x, e in pts if e["status"] == "failed"]
        kw = {"color": color, "label": label or None}
        axs[0].plot([x for x, _ in good], [e["objective"] for _, e in good], "o-", **kw)
        if bad:
            axs[0].plot([x for x, _ in bad], [e["objective"] for _, e in bad], "x",
                        color=color, ms=8)
        for x, _ in failed:
            axs[0].axvline(x, color=color, ls=":", lw=1)
        if draws:
            cert = [(x, e["certificate"]) for x, e in pts if e["status"] == "done"
                    and e.get("certificate")]
            axs[1].plot([x for x, _ in cert], [100 * c["share_violating"] for _, c in cert],
                        "s-", **kw)
    axs[0].set_ylabel("objective J", fontsize=FONT_SIZE + 1)
    axs[0].set_title("objective (x: no feasible design; dotted: run failed)",
                     fontsize=FONT_SIZE + 1, loc="left")
    if draws:
        axs[1].set_ylabel(f"draws violating (% of {draws})", fontsize=FONT_SIZE + 1)
        axs[1].set_title("certificate: robustness draws leaving a constraint row",
                         fontsize=FONT_SIZE + 1, loc="left")
    for ax in axs:
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=FONT_SIZE)
    if not numeric:
        axs[-1].set_xticks(range(len(order)), order, rotation=30, ha="right")
    axs[-1].set_xlabel(xkey or "run", fontsize=FONT_SIZE + 1)
    if any(label for label in series):
        axs[0].legend(fontsize=FONT_SIZE, frameon=False)
    return save_figure(fig, path)
