"""DAE plants, trajectory objectives, terminal rows and the time-varying linearisation
(issue: modelling power)."""

import runpy
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings

import ccd
from ccd.methods.evaluation import Evaluator
from ccd.methods.rccd import RCCDOptions
from ccd.model.plant import Discretisation, SampledPlant, linearization, linearize
from tests.strategies import dual_tank_points

ROOT = Path(__file__).resolve().parents[1]
ODE = ccd.problems.get("dual_tank")
DAE = ccd.problems.get("dual_tank_dae")
Z = np.array([5.0, 5.0, 26.967, 5.0, 0.37, 0.1, 49.514, 42.409, 32.782, 0.02688, 0.25878])
PLANTS = {m: SampledPlant(DAE, Discretisation(m)) for m in ("rk4", "collocation", "idas")}
TIGHT = SampledPlant(DAE, Discretisation("idas", rtol=1e-12, atol=1e-12))


def _flowing(point):
    """Keep the mixed flow m_f + m_r above m_e (the loop-flow path row's domain)."""
    x, u, d, p = point
    return x, np.array([max(u[0], 0.005), max(u[1], 0.02)]), d, p


@settings(max_examples=15, deadline=None)
@given(dual_tank_points(DAE))
def test_the_dae_one_step_maps_agree_with_idas(point):
    x, u, d, p = _flowing(point)
    ref = np.array(TIGHT.F(x, u, d, p)).ravel()
    scale = np.maximum(np.abs(ref), 1e-3)
    for method in ("rk4", "collocation"):
        got = np.array(PLANTS[method].F(x, u, d, p)).ravel()
        assert np.max(np.abs(got - ref) / scale) < 1e-6, method
    # and the algebraic state is the mixing temperature at the sample
    z, residual = (np.array(v).ravel() for v in PLANTS["rk4"].Z(x, u, d, p))
    assert abs(z[0] - (u[0] * p[2] + u[1] * x[4]) / (u[0] + u[1])) < 1e-10 and residual < 1e-9


@settings(max_examples=15, deadline=None)
@given(dual_tank_points(DAE))
def test_the_implicit_function_linearisation_matches_central_differences(point):
    """A, B, E of the DAE's map (z eliminated through g = 0) and of the path rows, which
    read z, against central differences."""
    x, u, d, p = _flowing(point)
    plant = PLANTS["rk4"]
    lin = linearize(plant.lin, x, u, d, p)

    def fd(fn, which, base):
        cols = []
        for j in range(base.size):
            h = 1e-6 * max(1.0, abs(base[j]))
            args_p, args_m = [x, u, d, p], [x, u, d, p]
            args_p[which] = base + h * np.eye(base.size)[j]
            args_m[which] = base - h * np.eye(base.size)[j]
            cols.append((np.array(fn(*args_p)) - np.array(fn(*args_m))).ravel() / (2 * h))
        return np.column_stack(cols)
    for fn, mats in ((plant.F, (lin.A, lin.B, lin.E)), (plant.path, (lin.Hx, lin.Hu, lin.Hd))):
        for which, base, J in zip((0, 1, 2), (x, u, d), mats, strict=True):
            num = fd(fn, which, base)
            scale = np.maximum(np.abs(J), 1e-3 * max(np.abs(J).max(), 1e-12))
            assert np.max(np.abs(num - J) / scale) < 1e-4, (which, num, J)


def test_a_singular_algebraic_block_is_an_error_at_construction():
    with pytest.raises(ccd.ProblemDefinitionError, match="singular"):
        DAE.replace(alg=lambda x, z, u, d, p: [x[4] - 30.0 + 0 * z[0]])
    with pytest.raises(ccd.ProblemDefinitionError, match="algebraic and alg go together"):
        DAE.replace(alg=None)
    with pytest.raises(ccd.ProblemDefinitionError, match="integrates ODEs only"):
        SampledPlant(DAE, Discretisation("cvodes"))


def test_dual_tank_dae_gives_the_ode_forms_designs(olccd_result):
    ol = ccd.solve(DAE, method="olccd")
    assert ol.status is ccd.Status.SUCCESS
    assert abs(ol.objective - olccd_result.objective) < 1e-6
    a = ccd.solve(ODE, method="rccd", start=olccd_result, max_evals=24, workers=1)
    b = ccd.solve(DAE, method="rccd", start=olccd_result, max_evals=24, workers=1)
    assert abs(a.objective - b.objective) < 1e-6 and a.status == b.status
    # the same design runs the same on both forms, to rounding
    ea = Evaluator(ODE, RCCDOptions.of()).evaluate(Z, record=True)
    eb = Evaluator(DAE, RCCDOptions.of()).evaluate(Z, record=True)
    assert ea.feasible and eb.feasible
    assert np.max(np.abs(ea.x - eb.x)) < 1e-9 and np.max(np.abs(ea.u - eb.u)) < 1e-12


@pytest.mark.slow
def test_dual_tank_dae_full_solves_equal_the_ode_forms(olccd_result):
    """OL CCD, rCCD and certified rCCD with the reproduction's options and seed."""
    from ccd.paper.reproduce import CERTIFIED
    for method, opts in (("rccd", {}), ("rccd", CERTIFIED)):
        a = ccd.solve(ODE, method=method, start=olccd_result, **opts)
        b = ccd.solve(DAE, method=method, start=olccd_result, **opts)
        assert abs(a.objective - b.objective) < 1e-6, (opts, a.objective, b.objective)


def _lq(terminal_ub: float, weight: float, n_steps: int = 10):
    """x' = u on [0, 1] s from x0 = 0: min sum u^2 dt + weight (x_N - 2)^2, x_N <= ub."""
    return ccd.Problem(
        name="lq", states=(ccd.Signal("x", "m", -10, 10, init_lb=0.0, init_ub=0.0),),
        inputs=(ccd.Signal("u", "m/s", -100, 100),), disturbances=(ccd.Signal("d", "-"),),
        params=(ccd.Signal("unused", "-", 0.0, 0.0),),
        dynamics=lambda x, u, d, p: [u[0]], objective=lambda p, x0: p[0],
        stage_cost=lambda x, u, d, p: u[0] ** 2,
        terminal_cost=lambda x, p: weight * (x[0] - 2.0) ** 2,
        terminal=lambda x, p: [x[0]], terminal_rows=(ccd.Signal("x_end", "m", -10,
                                                                terminal_ub),),
        dt=1.0 / n_steps, n_steps=n_steps, d_nominal=np.zeros((n_steps, 1)),
        w_lb=np.zeros(1), w_ub=np.zeros(1))


@pytest.mark.parametrize("ub, weight, x_end, J", [
    (1.5, 5.0, 1.5, 1.5**2 + 5 * 0.5**2),      # the terminal row binds
    (10.0, 1.0, 1.0, 1.0 + 1.0),               # free end: x_N = 2w/(1 + w) = 1
])
def test_ol_ccd_with_lagrange_mayer_and_a_terminal_row_reaches_the_closed_form(ub, weight,
                                                                             x_end, J):
    """With u constant (the optimum of sum u^2 dt for a given x_N: Cauchy-Schwarz),
    sum u^2 dt = x_N^2 / T with T = 1 s; J(x_N) = x_N^2 + w (x_N - 2)^2 on x_N <= ub."""
    r = ccd.solve(_lq(ub, weight), method="olccd")
    assert r.status is ccd.Status.SUCCESS
    assert abs(r.x[-1, 0] - x_end) < 1e-6 and abs(r.objective - J) < 1e-6
    assert np.allclose(r.u, x_end, atol=1e-6)


def test_rccd_evaluates_the_trajectory_terms_and_the_terminal_row_on_its_run():
    pr = _lq(1.5, 5.0)
    ev = Evaluator(pr, RCCDOptions.of(horizon=3)).evaluate(np.array([0.0, 0.0, 0.5]),
                                                          record=True)
    assert ev.feasible, ev.reason
    # independent arithmetic on the recorded run: sum u^2 dt + 5 (x_N - 2)^2
    J = float(np.sum(ev.u[:, 0] ** 2) * pr.dt + 5.0 * (ev.x[-1, 0] - 2.0) ** 2)
    assert abs(ev.objective - J) < 1e-12
    assert ev.x[-1, 0] <= 1.5 + 1e-9  # the inner MPC imposes the terminal row
    tight = _lq(-5.0, 5.0)  # an end below -5 m within 1 s from rest at |u| <= 100: fine
    ok = Evaluator(tight, RCCDOptions.of(horizon=3)).evaluate(np.array([0.0, 0.0, 0.0]))
    assert ok.feasible, ok.reason
    slow = tight.replace(inputs=(ccd.Signal("u", "m/s", -1, 1),))  # now unreachable
    bad = Evaluator(slow, RCCDOptions.of(horizon=3)).evaluate(np.array([0.0, 0.0, 0.0]))
    assert not bad.feasible and "x_end" in bad.reason


def test_the_trajectory_linearisation_holds_a_design_the_step_one_rejects():
    """The supply tank (examples/supply_tank.py): its outflow's slope changes threefold with
    the level. A design rCCD found with linearization="trajectory" (J = 0.4495; the best
    found with "step" from three starts was 0.4586, docs/robust-mpc.md) is infeasible for
    the step linearisation and feasible for the trajectory one."""
    runpy.run_path(str(ROOT / "examples" / "supply_tank.py"), run_name="example")
    pr = ccd.problems.get("supply_tank")
    z = np.array([0.05, 0.00039950534235, 0.03735827, 0.00039678])
    step = Evaluator(pr, RCCDOptions.of(linearization="step")).evaluate(z)
    trajectory = Evaluator(pr, RCCDOptions.of(linearization="trajectory")).evaluate(z)
    assert trajectory.feasible, trajectory.reason
    assert not step.feasible and "band" in step.reason


def test_on_a_linear_plant_the_trajectory_rows_have_the_step_rows_margins():
    """A linear plant has one model everywhere: along a mission, the trajectory
    linearisation's rows have exactly the step linearisation's robust margins (|Z_w| r) and
    their sensitivity to C; only the nominal part's reference (the plan, not x_k) differs."""
    from ccd.control.rmpc import RMPCOptions, RobustMPC
    from ccd.control.rows import step_parameters_tv
    from tests.test_rmpc import linear_problem
    pr = linear_problem(11, 3, 2, 2, 0.03)
    pr = pr.replace(states=tuple(ccd.Signal(f"x{i}", "-", -0.25, 0.25) for i in range(3)),
                    d_nominal=np.tile([0.5, -0.3], (pr.n_steps, 1)))  # loads push outwards
    p = np.array([0.5])
    step = RobustMPC(pr, RMPCOptions(horizon=3, compile=False))
    traj = RobustMPC(pr, RMPCOptions(horizon=3, linearization="trajectory", compile=False))
    x, u = np.array([0.24, -0.24, 0.24]), np.zeros(2)
    s_step, s_traj = step.initial_state(x, u, p), traj.initial_state(x, u, p)
    binding = 0.0
    for k in range(pr.n_steps):
        preview = pr.d_nominal[np.minimum(np.arange(k, k + 3), pr.n_steps - 1)]
        lins, x_bar, u_bar, end = traj._plan(k, x, u, preview, p, s_traj.plan)
        out, s_step = step.step(k, x, u, preview, p, s_step)
        out_t, s_traj = traj.step(k, x, u, preview, p, s_traj)
        assert out.feasible and out_t.feasible, (out.reason, out_t.reason)
        Zc, _, Zw, _, _ = step.row_maps(lins[0], out.K, preview, x, u, preview[0])
        Zc_t, _, Zw_t, _, _ = traj.qp.row_maps(traj.qp.args(
            step_parameters_tv(pr, lins, out.K, x_bar, u_bar, u, end)))
        assert np.allclose(Zw, Zw_t, atol=1e-12) and np.allclose(Zc, Zc_t, atol=1e-12)
        binding = max(binding, np.max(np.abs(out.info["C"])))
        x = np.array(step.plant.F(x, out.u, pr.d_nominal[k], p)).ravel()
        u = out.u
    assert binding > 1e-3  # the rows bind: C is not trivially zero


def test_linearization_of_a_dae_map_is_built_from_mx():
    lin = linearization(DAE, PLANTS["idas"].F)
    assert lin.n_out() == 12 and not PLANTS["idas"].F.is_a("SXFunction")
    assert PLANTS["rk4"].F.is_a("SXFunction") and PLANTS["collocation"].F.is_a("SXFunction")
    assert isinstance(ca.Function, type)


def test_an_output_cost_in_the_inner_mpc_follows_the_named_row():
    """output_cost: a quadratic stage cost on a named row beside the effort cost. Weighting
    the mass-spring-damper's position lowers the design run's sum of q^2; a bad name or the
    NLP reference are errors."""
    runpy.run_path(str(ROOT / "examples" / "new_plant.py"), run_name="example")
    pr = ccd.problems.get("msd")
    z = np.array([25.5, 0.2, 0.0, 0.0, 0.0])
    runs = {w: Evaluator(pr, RCCDOptions.of(output_cost=None if w is None else {"q": w}))
            .evaluate(z, record=True) for w in (None, 10.0, 50.0)}
    assert all(r.feasible for r in runs.values())
    sq = {w: float(np.sum(r.x[:, 0] ** 2)) for w, r in runs.items()}
    assert sq[None] > 1.2 * max(sq[10.0], sq[50.0])  # measured: 0.0211 against 0.0137
    with pytest.raises(ccd.UnknownNameError, match="output_cost row 'qq'"):
        Evaluator(pr, RCCDOptions.of(output_cost={"qq": 1.0}))
    with pytest.raises(ccd.ProblemDefinitionError, match="output_cost"):
        ccd.solve(pr, method="rccd", output_cost={"q": -1.0})


def test_trajectory_linearisation_with_a_terminal_row_far_from_the_end():
    """linearization="trajectory" on a plant with a terminal row, while the mission's end is
    past the horizon (the terminal rows inactive): the run goes on, its end is checked."""
    import tests.certify_plants as cp
    from ccd.methods.evaluation import Evaluator, decision_bounds
    from ccd.methods.rccd import RCCDOptions
    pr = cp.make(terminal=lambda x, p: [x[1]],
                 terminal_rows=(ccd.Signal("h2_end", "m", 0.9, 1.0),))
    ev = Evaluator(pr, RCCDOptions.of(horizon=5, linearization="trajectory"))
    lb, ub = decision_bounds(pr)
    out = ev.evaluate((lb + ub) / 2)
    assert out.k_fail == pr.n_steps, out.reason


def test_path_rows_checked_over_the_run_as_step_by_step():
    """The evaluator's path-row check over a whole run (one mapped call through buffers)
    names the first step and row a step-by-step check of the path function finds, with
    its graded amount; a run inside the rows passes."""
    import tests.certify_plants as cp
    from ccd.methods.evaluation import PATH_TOL, Evaluator
    from ccd.methods.rccd import RCCDOptions
    pr = cp.make(path=cp.rating, path_names=("rating",))
    ev = Evaluator(pr, RCCDOptions.of())
    n, p = pr.n_steps, np.array([1.0])
    X = np.full((n + 1, 2), 1.0)
    U = np.linspace(0.0, 1.5, n)[:, None]  # the draw u + u^2 / 2 passes P = 1 kW on the way
    draw = [float(p[0] - (u + 0.5 * u ** 2)) for u in U[:, 0]]  # the row h >= 0, per step
    k = next(j for j, h in enumerate(draw) if -h / ev._h_scale[0] > PATH_TOL)
    got_k, v, reason = ev._path_violation(X, U, p)
    assert got_k == k and v == -draw[k] / ev._h_scale[0] and "rating" in reason
    assert ev._path_violation(X, U * 0.2, p) is None
