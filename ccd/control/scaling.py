"""Signal ranges and Bryson-scaled weights shared by the inner controllers."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ccd.errors import ProblemDefinitionError, unknown_name
from ccd.model.problem import Problem

__all__ = ["signal_ranges", "weights"]


def signal_ranges(lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """Range of each signal (ub - lb; its magnitude when one side is infinite; 1 if none)."""
    rng = ub - lb
    mag = np.maximum(np.where(np.isfinite(lb), abs(lb), 0), np.where(np.isfinite(ub), abs(ub), 0))
    out = np.where(np.isfinite(rng), rng, np.where(mag > 0, mag, 1.0))
    return np.where(out > 0, out, 1.0)


def weights(problem: Problem, group: str, given: Mapping[str, float] | None,
            ranges: np.ndarray, bryson: bool, label: str) -> np.ndarray:
    """Diagonal weights: multipliers (default 1) over range^2 with Bryson's rule.

    Raises
    ------
    UnknownNameError
        For a multiplier naming no signal of the group.
    ProblemDefinitionError
        For a negative or non-finite multiplier.
    """
    names = problem.names(group)
    mult = np.ones(len(names))
    for key, value in dict(given or {}).items():
        if key not in names:
            raise unknown_name(f"{label} signal", key, names)
        if not (np.isfinite(value) and value >= 0):
            raise ProblemDefinitionError(f"{label}[{key!r}] = {value!r}; expected >= 0.")
        mult[names.index(key)] = value
    return mult / ranges**2 if bryson else mult
