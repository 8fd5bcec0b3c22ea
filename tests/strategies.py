"""Hypothesis strategies: points inside the dual tank's bounds, bounded sequences, and small
linear plants drawn entry by entry (so that a failure shrinks to a small, readable system)."""

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays


def _vec(lo, hi):
    return st.tuples(*(st.floats(float(a), float(b), allow_nan=False)
                       for a, b in zip(lo, hi, strict=True)))


def unit_floats(lo: float = -1.0, hi: float = 1.0):
    """Finite floats in [lo, hi], no subnormals (numbers a plant could hold)."""
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=False)


def matrices(rows: int, cols: int, lo: float = -1.0, hi: float = 1.0):
    """A (rows, cols) float array with every entry in [lo, hi]."""
    return arrays(np.float64, (rows, cols), elements=unit_floats(lo, hi))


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


def boxed_sequences(n: int, lo, hi):
    """(n, len(lo)) array whose column j lies in [lo_j, hi_j] at every row (finite bounds)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return st.tuples(*(arrays(np.float64, (n,), elements=unit_floats(float(a), float(b)))
                       for a, b in zip(lo, hi, strict=True))
                     ).map(lambda cols: np.column_stack(cols))


def dual_tank_inputs(problem, n: int):
    """An input sequence (n, n_u) inside the input bounds (rates not enforced)."""
    return boxed_sequences(n, problem.lb("inputs"), problem.ub("inputs"))


def dual_tank_loads(problem, n: int):
    """A load sequence (n, n_d): the nominal profile plus, at every step, a point of W."""
    return boxed_sequences(n, problem.w_lb, problem.w_ub).map(
        lambda w: problem.d_nominal[:n] + w)


@st.composite
def linear_plants(draw, n: int, m: int, nd: int):
    """Continuous-time (Ac, Bc, Ec, d_nominal) of ``tests.test_rmpc.linear_problem_of``.

    The bounded counterpart of ``linear_problem(seed, ...)``'s normal draws: Ac = 0.5 M - I,
    Bc, Ec = 0.5 E and d_nominal = 0.1 D with M, Bc, E, D entries in [-1, 1] (6 samples).
    """
    M = draw(matrices(n, n))
    Bc = draw(matrices(n, m))
    E = draw(matrices(n, nd))
    D = draw(matrices(6, nd))
    return 0.5 * M - np.eye(n), Bc, 0.5 * E, 0.1 * D


def assert_same_design(a, b) -> None:
    """Two results hold bitwise the same design, run and schedule (status and objective too)."""
    assert a.status == b.status and a.objective == b.objective
    for key in ("p", "x0", "u0", "x", "u"):
        assert np.array_equal(getattr(a, key), getattr(b, key), equal_nan=True), key
    assert (a.schedule is None) == (b.schedule is None)
    if a.schedule is not None:
        for key in ("c", "K", "x_e", "u_e"):
            assert np.array_equal(getattr(a.schedule, key), getattr(b.schedule, key)), key
