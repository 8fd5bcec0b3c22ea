"""The robustness certificate's report (:class:`RobustnessReport`) and its objective spread.

:func:`_report` builds the report from each constraint row's scaled worst per draw, whether
the draws ran in one call or in chunks (``ccd.analysis.robustness``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ccd.analysis.constraints import ROW_KINDS, ConstraintRows

__all__ = ["ObjectiveSpread", "RobustnessReport"]


@dataclass(frozen=True)
class ObjectiveSpread:
    """The objective J over the draws: robust performance beside robust feasibility.

    Attributes
    ----------
    nominal : float
        J of the nominal deployed run (the design's profile, no uncertainty).
    values : ndarray (n,)
        J of each draw's run.
    varies : bool
        False when J has no trajectory terms: it is then J_design(p, x0) on every draw, and
        mean, worst and share say nothing about the draws.
    rel_tol : float
        A draw is "above the nominal" when its J exceeds the nominal's by more than this share.
    """

    nominal: float
    values: np.ndarray
    varies: bool
    rel_tol: float = 0.01

    @property
    def mean(self) -> float:
        """Mean J over the draws."""
        return float(np.mean(self.values))

    @property
    def worst(self) -> float:
        """Largest J over the draws (J is minimised)."""
        return float(np.max(self.values))

    @property
    def share_above(self) -> float:
        """Share of the draws with J > nominal + rel_tol |nominal|."""
        limit = self.nominal + self.rel_tol * abs(self.nominal)
        return float(np.mean(~(self.values <= limit)))  # a NaN J counts as above

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {"varies": self.varies, "nominal": self.nominal, "mean": self.mean,
                "worst": self.worst, "share_above_nominal": self.share_above,
                "rel_tol": self.rel_tol}

    def text(self) -> str:
        """One line."""
        if not self.varies:
            return (f"objective: J = {self.nominal:.6g} on every draw (it has no trajectory "
                    "terms: J_design(p, x0) does not depend on the run)")
        return (f"objective: nominal J {self.nominal:.6g}; over the draws mean "
                f"{self.mean:.6g}, worst {self.worst:.6g}; {100 * self.share_above:.1f} % "
                f"of the draws above the nominal by more than {100 * self.rel_tol:g} %")


@dataclass(frozen=True)
class RobustnessReport:
    """Outcome of :func:`robustness` for one design.

    Attributes
    ----------
    n, seed : int
    threshold : float
        A draw "violates" when some constraint row leaves its bounds by more than this share
        of the row's scale (the ``ccd.analysis.robustness`` module docstring lists the rows
        and their scales).
    share_violating : float
        Share of draws with a violation above the threshold, over every row.
    worst : float
        Largest scaled violation over all draws and rows.
    worst_per_draw : ndarray (n,)
        Largest scaled violation of each draw over every row (<= 0: inside the bounds).
    failures : dict
        Row ("T_h lower", "rate m_r upper", "path loop_flow lower", ...) -> number of draws in
        which it is violated (above the threshold).
    most_failing : str
        The row violated in the most draws ("" when none).
    kinds : dict
        Row kind ("state", "input", "rate", "path", "algebraic", "terminal"; the kinds the
        problem has) -> {"violating": draws, "worst": largest scaled violation,
        "most_failing": its row violated in the most draws, "" when none}.
    worst_per_row : dict
        Row -> largest scaled violation over the draws.
    objective : ObjectiveSpread or None
        J over the draws.
    """

    n: int
    seed: int
    threshold: float
    share_violating: float
    worst: float
    worst_per_draw: np.ndarray
    failures: dict
    most_failing: str
    kinds: dict = field(default_factory=dict)
    worst_per_row: dict = field(default_factory=dict)
    objective: ObjectiveSpread | None = None

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {"n": self.n, "seed": self.seed, "threshold": self.threshold,
                "share_violating": self.share_violating, "violating": int(
                    np.sum(self.worst_per_draw > self.threshold)),
                "worst": self.worst, "failures": self.failures,
                "most_failing": self.most_failing,
                "kinds": {k: dict(v) for k, v in self.kinds.items()},
                "objective": None if self.objective is None else self.objective.summary()}

    def text(self) -> str:
        """Return the certificate in a few lines: all rows, each kind, the objective."""
        violating = int(np.sum(self.worst_per_draw > self.threshold))
        lines = [f"robustness: {violating}/{self.n} draws (seed {self.seed}) leave a "
                 f"constraint row by more than {self.threshold:g} of its scale; worst "
                 f"{self.worst:+.3g}"
                 + (f", most often {self.most_failing}" if self.most_failing else "")]
        for kind, v in self.kinds.items():
            lines.append(f"  {kind:9s} {v['violating']:>{len(str(self.n))}d}/{self.n} draws, "
                         f"worst {v['worst']:+.3g}"
                         + (f", most often {v['most_failing']}" if v["most_failing"] else ""))
        if self.objective is not None:
            lines.append(self.objective.text())
        return "\n".join(lines)


def _report(rows: ConstraintRows, scaled: dict, spread: ObjectiveSpread, n: int, seed: int,
            threshold: float) -> RobustnessReport:
    """Build the report from each row's scaled worst per draw (``scaled``: key -> (n,))."""
    kind_of = {key: kind for key, kind, _ in rows.keys()}
    per_draw = (np.max(np.stack(list(scaled.values())), axis=0) if scaled
                else np.full(n, -np.inf))
    failures = {key: int(np.sum(v > threshold)) for key, v in scaled.items()
                if np.any(v > threshold)}
    most = max(failures, key=failures.get) if failures else ""
    kinds = {}
    for kind in ROW_KINDS:
        keys = [key for key in scaled if kind_of[key] == kind]
        if not keys:
            continue
        worst_k = np.max(np.stack([scaled[key] for key in keys]), axis=0)
        fails = {key: failures[key] for key in keys if key in failures}
        kinds[kind] = {"violating": int(np.sum(worst_k > threshold)),
                       "worst": float(np.max(worst_k)),
                       "most_failing": max(fails, key=fails.get) if fails else ""}
    return RobustnessReport(n=n, seed=seed, threshold=threshold,
                            share_violating=float(np.mean(per_draw > threshold)),
                            worst=float(np.max(per_draw)), worst_per_draw=per_draw,
                            failures=failures, most_failing=most, kinds=kinds,
                            worst_per_row={key: float(np.max(v)) for key, v in scaled.items()},
                            objective=spread)
