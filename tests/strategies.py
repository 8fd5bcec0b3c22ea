"""Hypothesis strategies drawing points inside the dual tank's bounds."""

import numpy as np
from hypothesis import strategies as st


def _vec(lo, hi):
    return st.tuples(*(st.floats(float(a), float(b), allow_nan=False)
                       for a, b in zip(lo, hi, strict=True)))


def dual_tank_points(problem):
    """(x, u, d, p) inside bounds; masses 0.1..1 kg (the plant's working range)."""
    x_lo = problem.lb("states").copy()
    x_hi = problem.ub("states").copy()
    x_hi[:2] = 1.0
    w_lo = problem.d_nominal.min(axis=0) + problem.w_lb
    w_hi = problem.d_nominal.max(axis=0) + problem.w_ub
    return st.tuples(_vec(x_lo, x_hi), _vec(problem.lb("inputs"), problem.ub("inputs")),
                     _vec(w_lo, w_hi), _vec(problem.lb("params"), problem.ub("params"))
                     ).map(lambda t: tuple(np.array(v) for v in t))
