"""Plain-text tables in the layout of the paper's Table 1."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ccd.result import Result

__all__ = ["design_table"]


def _fmt(v: float) -> str:
    if not np.isfinite(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.3e}"


def design_table(results: Sequence[Result], labels: Sequence[str] | None = None,
                 markdown: bool = False, extra: dict[str, Sequence[str]] | None = None) -> str:
    """Table 1 layout: design variables and initial state with units, bounds and values.

    Parameters
    ----------
    results : sequence of Result
        One column each (all for the same problem).
    labels : sequence of str, optional
        Column headers (default: each result's method).
    markdown : bool
        Markdown table instead of aligned text.
    extra : dict, optional
        Further columns (header -> one string per row, design rows then initial state then
        the objective row), e.g. the paper's values.
    """
    if not results:
        return ""
    s = results[0].problem
    labels = list(labels or [r.method for r in results])
    header = ["Design variable", "Units", "Lower", "Upper", *labels, *(extra or {})]
    rows = []
    for i, name in enumerate(s.param_names):
        rows.append([name, s.param_units[i], _fmt(s.p_lb[i]), _fmt(s.p_ub[i]),
                     *(f"{r.p[i]:.3f}" for r in results)])
    for i, name in enumerate(s.state_names):
        rows.append([f"{name},0", s.state_units[i], _fmt(s.x0_lb[i]), _fmt(s.x0_ub[i]),
                     *(f"{r.x0[i]:.3f}" for r in results)])
    rows.append(["J*", "", "", "", *(f"{r.objective:.4f}" for r in results)])
    for key, col in (extra or {}).items():
        if len(col) != len(rows):
            raise ValueError(f"extra column {key!r} has {len(col)} rows; expected {len(rows)}.")
        for row, v in zip(rows, col, strict=True):
            row.append(v)
    if markdown:
        out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        out += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(out)
    widths = [max(len(str(r[j])) for r in [header, *rows]) for j in range(len(header))]
    def line(r):
        return "  ".join(str(v).ljust(w) for v, w in zip(r, widths, strict=True)).rstrip()
    sep = "-" * len(line(header))
    return "\n".join([line(header), sep, *(line(r) for r in rows[:-1]), sep, line(rows[-1])])
