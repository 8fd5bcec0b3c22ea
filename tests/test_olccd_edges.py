"""OL CCD on small plants at the edges of what a Problem may declare.

Several path rows that bind together, failed and infeasible solves (the result must stay inside
its bounds and be what its design does), fixed initial states and fixed design parameters, a
single input without path rows or uncertainty, no disturbance at all.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import ccd
from ccd import Problem, Signal
from ccd.methods.olccd import _clip_to_bounds
from ccd.model.plant import one_step_map, path_function, rollout
from ccd.transcription import ScenarioShooting, TranscriptionSolution


def _cart(x, u, d, p):
    """A damped cart with a mildly nonlinear drag: q' = v, v' = -v - 0.1 v^3 + u + f."""
    return [x[1], -x[1] - 0.1 * x[1] ** 3 + u[0] + d[0]]


def two_sided_actuator(*, n_steps: int = 16, a_ub: float = 5.0) -> Problem:
    """Size the push and pull capacities a_plus, a_minus of a cart's actuator.

    The load pushes with +1 N for the first half and pulls with -2 N for the second, so the
    position bound needs the actuator to pull and then to push: both path rows
    ``a_plus - u >= 0`` and ``a_minus + u >= 0`` bind at the optimum.
    """
    d = np.where(np.arange(n_steps) < n_steps // 2, 1.0, -2.0)[:, None]
    return Problem(
        name="two_sided_actuator",
        states=(Signal("q", "m", -0.05, 0.05, init_lb=0.0, init_ub=0.0),
                Signal("v", "m/s", -1.0, 1.0, init_lb=0.0, init_ub=0.0)),
        inputs=(Signal("u", "N", -5.0, 5.0),),
        disturbances=(Signal("f", "N"),),
        params=(Signal("a_plus", "N", 0.0, a_ub), Signal("a_minus", "N", 0.0, a_ub)),
        dynamics=_cart, objective=lambda p, x0: p[0] + p[1], dt=0.1, n_steps=n_steps,
        d_nominal=d, w_lb=np.array([-0.05]), w_ub=np.array([0.05]),
        path=lambda x, u, d, p: [p[0] - u[0], p[1] + u[0]], path_names=("push", "pull"),
    )


def spring_damper(*, n_steps: int = 12) -> Problem:
    """A spring-damper whose stiffness is fixed (lb == ub) and whose q0 is fixed."""
    return Problem(
        name="spring_damper",
        states=(Signal("q", "m", -0.05, 0.05, init_lb=0.01, init_ub=0.01),
                Signal("v", "m/s", -1.0, 1.0)),
        inputs=(Signal("u", "N", -0.5, 0.5, rate=0.2),),
        disturbances=(Signal("f", "N"),),
        params=(Signal("b", "N s/m", 0.1, 5.0), Signal("k", "N/m", 4.0, 4.0)),
        dynamics=lambda x, u, d, p: [x[1], -p[1] * x[0] - p[0] * x[1] + u[0] + d[0]],
        objective=lambda p, x0: p[0] + x0[1] ** 2, dt=0.1, n_steps=n_steps,
        d_nominal=np.full((n_steps, 1), 0.3), w_lb=np.array([-0.01]), w_ub=np.array([0.01]),
    )


def tank(*, n_steps: int = 15, disturbed: bool = True) -> Problem:
    """A tank draining into a second one; one pump, no path rows, no uncertainty (w = 0).

    Minimise the first tank's initial level while keeping both levels above their floors
    against a planned outflow. ``disturbed=False`` declares no disturbance at all.
    """
    def dynamics(x, u, d, p):
        out = d[0] if disturbed else 0.05
        return [u[0] - p[0] * x[0] - out, p[0] * x[0] - 0.1 * x[1]]

    n_d = 1 if disturbed else 0
    return Problem(
        name="tank",
        states=(Signal("h1", "m", 0.2, 2.0), Signal("h2", "m", 0.3, 2.0, init_lb=0.5,
                                                     init_ub=2.0)),
        inputs=(Signal("pump", "m/s", 0.0, 0.3),),
        disturbances=(Signal("m_e", "m/s", 0.0, 1.0),) if disturbed else (),
        params=(Signal("c", "1/s", 0.05, 0.5),),
        dynamics=dynamics, objective=lambda p, x0: x0[0] + x0[1] + 0.1 * p[0], dt=0.5,
        n_steps=n_steps, d_nominal=np.full((n_steps, n_d), 0.05), w_lb=np.zeros(n_d),
        w_ub=np.zeros(n_d),
    )


def _check_inside(problem: Problem, r: ccd.Result, tol: float = 0.0) -> None:
    """The design, initial state and inputs of ``r`` lie inside their bounds."""
    for name, value, lb, ub in (
            ("p", r.p, problem.lb("params"), problem.ub("params")),
            ("x0", r.x0, problem.x0_lb, problem.x0_ub),
            ("u0", r.u0, problem.lb("inputs"), problem.ub("inputs")),
            ("u", r.u, problem.lb("inputs"), problem.ub("inputs"))):
        assert np.all(np.isfinite(value)), name
        assert np.all(value >= lb - tol) and np.all(value <= ub + tol), (name, value, lb, ub)


def _check_consistent(problem: Problem, r: ccd.Result, tol: float) -> None:
    """The stored trajectory is what the stored design does under the stored inputs."""
    X = rollout(one_step_map(problem), r.x0, r.u, r.d, r.p)
    assert np.max(np.abs(X - r.x)) <= tol
    assert np.array_equal(r.x[0], r.x0)
    assert abs(r.objective - float(problem.objective(r.p, r.x0))) <= 1e-12


def _solve_expecting_warning(problem: Problem, **options) -> ccd.Result:
    """Solve, check that one non-convergence warning was issued at this file's call."""
    with pytest.warns(RuntimeWarning, match="olccd did not converge") as record:
        r = ccd.solve(problem, method="olccd", **options)
    ours = [w for w in record if "olccd did not converge" in str(w.message)]
    assert len(ours) == 1
    assert ours[0].filename == __file__, ours[0].filename  # the caller's line, not ccd's
    return r


# ---------------------------------------------------------------- 1. several path rows
def test_two_path_rows_both_bind():
    problem = two_sided_actuator()
    r = ccd.solve(problem, method="olccd")
    assert r.status is ccd.Status.SUCCESS, r.message
    n = problem.n_steps
    h = np.array(path_function(problem).map(n)(r.x[:-1].T, r.u.T, r.d.T,
                                               np.repeat(r.p[:, None], n, axis=1)))
    assert h.shape == (2, n)
    assert h.min() >= -1e-7                      # both rows hold at every step
    assert np.all(h.min(axis=1) <= 1e-6)         # and both bind somewhere
    assert np.all(r.p > 0.1)                     # genuinely: neither capacity at its bound
    assert r.u.min() <= -r.p[1] + 1e-6 and r.u.max() >= r.p[0] - 1e-6
    _check_inside(problem, r, tol=1e-9)
    x_lb, x_ub = problem.lb("states"), problem.ub("states")
    assert np.all(r.x >= x_lb - 1e-7) and np.all(r.x <= x_ub + 1e-7)
    _check_consistent(problem, r, tol=1e-6)


def test_three_path_rows_one_slack():
    """A third row that never binds changes nothing."""
    base = two_sided_actuator()
    three = base.replace(path=lambda x, u, d, p: [p[0] - u[0], p[1] + u[0], 10.0 - x[1]],
                         path_names=("push", "pull", "speed"))
    r2 = ccd.solve(base, method="olccd")
    r3 = ccd.solve(three, method="olccd")
    assert r3.status is ccd.Status.SUCCESS, r3.message
    assert abs(r3.objective - r2.objective) < 1e-6


# ---------------------------------------------------------------- 2. failed solves
def test_infeasible_solve_returns_design_inside_bounds():
    """An actuator too weak to hold the cart inside its bound: IPOPT reports infeasible."""
    problem = two_sided_actuator(a_ub=0.1)
    r = _solve_expecting_warning(problem)
    assert r.status in (ccd.Status.INFEASIBLE, ccd.Status.FAILED)
    assert not r.status.ok
    _check_inside(problem, r)
    _check_consistent(problem, r, tol=1e-12)
    assert "last iterate clipped to the bounds" in r.message
    assert "\n" not in r.message
    # what the design does leaves the state bounds: that is why it is infeasible
    assert np.max(np.abs(r.x[:, 0])) > 0.05


def test_iteration_limit_returns_design_inside_bounds():
    problem = two_sided_actuator()
    r = _solve_expecting_warning(problem, max_iter=2)
    assert r.status is ccd.Status.FAILED
    _check_inside(problem, r)
    _check_consistent(problem, r, tol=1e-12)
    assert "Maximum_Iterations_Exceeded" in r.message
    assert "last iterate clipped to the bounds" in r.message
    assert set(r.stats["last_iterate_moved"]) == {"p", "x0", "u0", "u"}


def test_failure_raises_on_request():
    with warnings.catch_warnings():
        warnings.simplefilter("error")           # no warning on the raising path
        with pytest.raises(ccd.SolverFailure, match="clipped to the bounds"):
            ccd.solve(two_sided_actuator(), method="olccd", max_iter=2, on_failure="raise")


def test_clip_to_bounds_repairs_any_iterate():
    """Out-of-bounds and non-finite iterates become the guess or the nearest bound."""
    problem = two_sided_actuator()
    n = problem.n_steps
    F = one_step_map(problem)
    guess = ScenarioShooting(problem, F, [problem.d_nominal]).default_guess()
    u = np.full((n, 1), 7.0)
    u[3] = -math.inf
    sol = TranscriptionSolution(
        success=False, return_status="Restoration_Failed", objective=math.nan,
        p=np.array([math.nan, -1.0]), x=np.full((n + 1, 2), 0.3), u=u,
        u0=np.array([math.nan]), stats={})
    p, x0, u0, x, u_new, objective, note, moved = _clip_to_bounds(
        problem, F, problem.d_nominal, sol, guess)
    assert np.array_equal(p, [guess["p"][0], 0.0])
    assert np.array_equal(x0, [0.0, 0.0]) and np.array_equal(u0, guess["u0"])
    assert u_new[3, 0] == guess["u"][3, 0]                       # -inf: the guess
    assert np.all(np.delete(u_new[:, 0], 3) == 5.0)              # 7: the upper bound
    assert np.array_equal(x, rollout(F, x0, u_new, problem.d_nominal, p))
    assert objective == pytest.approx(float(p.sum()))
    assert moved["p"] == math.inf and moved["u"] == math.inf
    assert moved["x0"] == pytest.approx(0.3)
    assert note.startswith("last iterate clipped to the bounds")


# ---------------------------------------------------------------- 3. fixed values
def test_fixed_initial_state_and_fixed_parameter():
    problem = spring_damper()
    r = ccd.solve(problem, method="olccd")
    assert r.status is ccd.Status.SUCCESS, r.message
    assert r.design["k"] == pytest.approx(4.0, abs=1e-12)
    assert r.initial_state["q"] == pytest.approx(0.01, abs=1e-12)
    assert r.design["b"] == pytest.approx(0.1, abs=1e-7)       # the cheapest damper suffices
    assert abs(r.initial_state["v"]) < 1e-6                     # x0[1]^2 is penalised
    _check_inside(problem, r, tol=1e-9)
    du = np.diff(np.vstack([r.u0, r.u]), axis=0)
    assert np.all(np.abs(du) <= problem.du_max * (1 + 1e-7))
    _check_consistent(problem, r, tol=1e-6)


def test_everything_fixed_but_the_inputs():
    """Every design parameter and every initial state fixed: only the inputs are free."""
    base = spring_damper()
    problem = base.replace(
        params=(Signal("b", "N s/m", 1.0, 1.0), Signal("k", "N/m", 4.0, 4.0)),
        states=(base.states[0], Signal("v", "m/s", -1.0, 1.0, init_lb=0.0, init_ub=0.0)))
    r = ccd.solve(problem, method="olccd")
    assert r.status is ccd.Status.SUCCESS, r.message
    assert r.objective == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(r.p, [1.0, 4.0], atol=1e-12) and np.allclose(r.x0, [0.01, 0.0], atol=1e-12)
    _check_consistent(problem, r, tol=1e-6)


# ---------------------------------------------------------------- 4. minimal problems
@pytest.mark.parametrize("disturbed", [True, False], ids=["w_zero", "no_disturbance"])
def test_single_input_no_path_no_uncertainty(disturbed, tmp_path):
    problem = tank(disturbed=disturbed)
    assert problem.n_u == 1 and problem.n_path == 0 and not np.any(problem.w_ub - problem.w_lb)
    r = ccd.solve(problem, method="olccd")
    assert r.status is ccd.Status.SUCCESS, r.message
    assert r.u.shape == (problem.n_steps, 1) and r.u0.shape == (1,)
    assert r.d.shape == (problem.n_steps, problem.n_d)
    _check_inside(problem, r, tol=1e-9)
    x_lb, x_ub = problem.lb("states"), problem.ub("states")
    assert np.all(r.x >= x_lb - 1e-7) and np.all(r.x <= x_ub + 1e-7)
    assert np.min(r.x[:, 0]) == pytest.approx(0.2, abs=1e-6)    # the floor binds
    _check_consistent(problem, r, tol=1e-6)
    again = ccd.load(r.save(tmp_path / "tank.h5"))
    assert again.status is r.status and np.array_equal(again.x, r.x)
