"""The robust MPC's QP against independent constructions (docs/robust-mpc.md, "One step")."""

import itertools

import casadi as ca
import numpy as np
import pytest
import scipy.optimize
from hypothesis import event, given, reject, settings
from hypothesis import strategies as st

import ccd
from ccd.control.rmpc import RMPCOptions, RobustMPC
from ccd.model.plant import linearize
from ccd.model.problem import Problem, Signal
from tests.strategies import linear_plants, matrices


def linear_problem_of(Ac, Bc, Ec, d_nominal, w: float, x_bound=1.0) -> Problem:
    """A continuous-time linear plant dx/dt = Ac x + Bc u + Ec d with box bounds (one-step
    map: RK4, exact enough; the robust MPC works on its linearisation, which is the map
    itself). States in [-x_bound, x_bound] (a float or one per state), inputs in [-1, 1],
    input rates 0.6, W = [-w, w]^nd, the mission as long as ``d_nominal`` (n_steps, nd)."""
    Ac, Bc, Ec = (np.asarray(a, float) for a in (Ac, Bc, Ec))
    d_nominal = np.asarray(d_nominal, float)
    n, m, nd = Ac.shape[0], Bc.shape[1], Ec.shape[1]
    xb = np.broadcast_to(np.asarray(x_bound, float), (n,))

    def dynamics(x, u, d, p):
        return ca.mtimes(ca.DM(Ac), x) + ca.mtimes(ca.DM(Bc), u) + ca.mtimes(ca.DM(Ec), d)

    return Problem(
        name="linear",
        states=tuple(Signal(f"x{i}", "-", -float(xb[i]), float(xb[i])) for i in range(n)),
        inputs=tuple(Signal(f"u{i}", "-", -1.0, 1.0, rate=0.6) for i in range(m)),
        disturbances=tuple(Signal(f"d{i}", "-") for i in range(nd)),
        params=(Signal("unused", "-", 0.0, 1.0),),
        dynamics=dynamics, objective=lambda p, x0: p[0], dt=0.2,
        n_steps=d_nominal.shape[0], d_nominal=d_nominal, w_lb=-w * np.ones(nd),
        w_ub=w * np.ones(nd),
    )


def linear_problem(seed: int, n: int, m: int, nd: int, w: float) -> Problem:
    """A fixed random linear plant (numpy seed) for the example-based tests; the property
    tests draw theirs with ``tests.strategies.linear_plants``."""
    rng = np.random.default_rng(seed)
    Ac = rng.normal(size=(n, n)) * 0.5 - np.eye(n)
    Bc = rng.normal(size=(n, m))
    Ec = rng.normal(size=(n, nd)) * 0.5
    return linear_problem_of(Ac, Bc, Ec, 0.1 * rng.normal(size=(6, nd)), w)


def simulate_rows(mpc, lin, K, preview, x_e, u_e, C, W):
    """Rows z (states i=1..N, inputs, rates, path) by plain simulation, in mpc.rows order."""
    pr, N = mpc.problem, mpc.N
    C = C.reshape(N, pr.n_u)
    W = W.reshape(N, pr.n_d)
    dx = np.zeros(pr.n_x)
    xs, us, rates = [None], [], []
    u_last = u_e.copy()
    for i in range(N):
        du = C[i] + K @ dx
        u = u_e + du
        us.append(u)
        rates.append(u - u_last)
        u_last = u
        dx = lin.A @ dx + lin.B @ du + lin.E @ (preview[i] - preview[0] + W[i]) + lin.g
        xs.append(x_e + dx)
    groups = (xs, us, rates)
    return np.array([groups[k][i][j] for k, j, i in
                     zip(mpc.rows.kind, mpc.rows.signal, mpc.rows.step, strict=True)])


def scenario_qp(mpc, lin, K, preview, x_e, u_e, vertices):
    """min C'RC s.t. every row inside its bounds for every disturbance sequence given."""
    N, m = mpc.N, mpc.problem.n_u
    n_c = N * m
    rows = mpc.rows
    zero = np.zeros(n_c)
    A_rows, lo, hi = [], [], []
    for W in vertices:
        z0 = simulate_rows(mpc, lin, K, preview, x_e, u_e, zero, W)
        Zc = np.column_stack([simulate_rows(mpc, lin, K, preview, x_e, u_e, e, W) - z0
                              for e in np.eye(n_c)])
        A_rows.append(Zc)
        lo.append(rows.lb - z0)
        hi.append(rows.ub - z0)
    A = np.vstack(A_rows)
    lo, hi = np.concatenate(lo), np.concatenate(hi)
    keep_lo, keep_hi = np.isfinite(lo), np.isfinite(hi)
    R = np.tile(mpc.R_cost, N)
    cons = [{"type": "ineq", "fun": lambda c: (A @ c - lo)[keep_lo] / 1.0,
             "jac": lambda c: A[keep_lo]},
            {"type": "ineq", "fun": lambda c: (hi - A @ c)[keep_hi],
             "jac": lambda c: -A[keep_hi]}]
    res = scipy.optimize.minimize(lambda c: c @ (R * c), np.zeros(n_c),
                                  jac=lambda c: 2 * R * c, constraints=cons, method="SLSQP",
                                  options={"ftol": 1e-14, "maxiter": 500})
    viol = max(np.max(lo[keep_lo] - A[keep_lo] @ res.x, initial=0),
               np.max(A[keep_hi] @ res.x - hi[keep_hi], initial=0))
    return res.x, viol < 1e-7 and res.success


def controllable_gain(mpc, lin):
    """The step's LQR gain; a drawn plant with no controllable direction (B = 0, which the
    controller reports as an infeasible step, not a QP) is rejected."""
    try:
        return mpc.gain(lin)[0]
    except ccd.NotStabilizableError:
        reject()


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_tightened_qp_equals_vertex_enumeration(data):
    """The tightened QP's feasibility and minimiser are those of the scenario QP over every
    vertex sequence of W. The state bounds cut a drawn share into the worst case that C = 0
    reaches (so that the robust rows bind: with fixed bounds C = 0 is nearly always optimal)."""
    n, m, nd = data.draw(st.integers(2, 3)), data.draw(st.integers(1, 2)), data.draw(
        st.integers(1, 2))
    w = data.draw(st.sampled_from([0.02, 0.1, 0.3]))
    horizon = data.draw(st.sampled_from([2, 3]))
    plant = data.draw(linear_plants(n, m, nd))
    x = data.draw(matrices(1, n, -0.5, 0.5))[0]
    u_prev = data.draw(matrices(1, m, -0.3, 0.3))[0]
    p = np.array([0.5])
    preview = plant[3][:horizon]
    # the worst |x_i| over W with C = 0, per state, under the unit box (Bryson's weights, and
    # so K, change a little with the bounds: the cut is approximate)
    probe = RobustMPC(linear_problem_of(*plant, w), RMPCOptions(horizon=horizon, compile=False))
    lin = linearize(probe.lin, x, u_prev, preview[0], p)
    _, z0, Zw, _, _ = probe.row_maps(lin, controllable_gain(probe, lin), preview, x, u_prev,
                                     preview[0])
    worst = np.abs(z0) + np.abs(Zw) @ np.tile(probe.w_r, horizon)
    rows = probe.rows
    reach = np.array([worst[(rows.kind == 0) & (rows.signal == j)].max() for j in range(n)])
    cut = data.draw(st.floats(0.6, 1.0))
    pr = linear_problem_of(*plant, w, x_bound=np.maximum(cut * reach, 1e-3))
    mpc = RobustMPC(pr, RMPCOptions(horizon=horizon, compile=False))
    lin = linearize(mpc.lin, x, u_prev, preview[0], p)
    K = controllable_gain(mpc, lin)
    out, _ = mpc.step(0, x, u_prev, preview, p, mpc.initial_state(x, u_prev, p))
    assert np.array_equal(out.K, K)  # the step's gain: the reference rows use the same K
    corners = [np.array(v) for v in itertools.product(*[(lo, hi) for lo, hi in
               zip(np.tile(pr.w_lb, horizon), np.tile(pr.w_ub, horizon), strict=True)])]
    C_ref, feasible_ref = scenario_qp(mpc, lin, K, preview, x, u_prev, corners)
    assert out.feasible == feasible_ref, out.reason
    event("feasible, C != 0" if out.feasible and np.max(np.abs(C_ref)) > 1e-7 else
          "feasible" if out.feasible else "infeasible")
    if out.feasible:
        assert np.allclose(out.info["C"], C_ref, atol=1e-6), (out.info["C"], C_ref)


@settings(max_examples=10, deadline=None)
@given(linear_plants(3, 2, 2))
def test_margin_is_the_lp_maximum_per_row(plant):
    pr = linear_problem_of(*plant, 0.2)
    mpc = RobustMPC(pr, RMPCOptions(horizon=3, compile=False))
    x, u = np.full(3, 0.1), np.zeros(2)
    lin = linearize(mpc.lin, x, u, pr.d_nominal[0], np.array([0.5]))
    try:
        K = mpc.gain(lin)[0]
    except ccd.NotStabilizableError:  # B = 0: any gain has these margins, K = 0 too
        K = np.zeros((2, 3))
    Zc, z0, Zw, Ze, Zu = mpc.row_maps(lin, K, pr.d_nominal[:3], x, u, pr.d_nominal[0])
    bounds = list(zip(np.tile(pr.w_lb, 3), np.tile(pr.w_ub, 3), strict=True))
    margin = np.abs(Zw) @ np.tile(mpc.w_r, 3) + Zw @ np.tile(mpc.w_c, 3)
    # HiGHS's default dual tolerance (1e-7) leaves a variable with a tiny cost at either
    # bound: a drawn E with an entry ~1e-7 moves the "optimum" by ~1e-8; ask for its tightest
    highs = {"dual_feasibility_tolerance": 1e-10, "primal_feasibility_tolerance": 1e-10}
    for r in range(Zw.shape[0]):
        lp = scipy.optimize.linprog(-Zw[r], bounds=bounds, method="highs", options=highs)
        assert lp.status == 0 and abs(-lp.fun - margin[r]) < 1e-10


def test_zero_uncertainty_gives_the_nominal_mpc():
    pr = linear_problem(7, 3, 2, 1, 0.0)
    mpc = RobustMPC(pr, RMPCOptions(horizon=3))
    x, u = np.array([0.6, -0.4, 0.2]), np.zeros(2)
    p = np.array([0.5])
    out, _ = mpc.step(0, x, u, pr.d_nominal[:3], p, mpc.initial_state(x, u, p))
    lin = linearize(mpc.lin, x, u, pr.d_nominal[0], p)
    C_nom, ok = scenario_qp(mpc, lin, out.K, pr.d_nominal[:3], x, u, [np.zeros(3)])
    assert ok and out.feasible
    assert np.allclose(out.info["C"], C_nom, atol=1e-7)


@pytest.fixture(scope="module")
def tank_states(dual_tank):
    """A few (x, u_prev) points along a feasible design run of the dual tank."""
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    ev = Evaluator(dual_tank, RCCDOptions.of())
    z = np.array([5.0, 5.0, 26.967, 5.0, 0.37, 0.1, 49.514, 42.409, 32.782, 0.02688, 0.25878])
    run = ev.evaluate(z, record=True)
    assert run.feasible, run.reason
    return run, ev


def test_qp_and_nlp_paths_agree_on_dual_tank_steps(dual_tank, tank_states):
    run, ev = tank_states
    p = ev.split(np.array([5.0, 5.0, 26.967, 5.0]))[0]
    qp = RobustMPC(dual_tank, RMPCOptions(solver="qpoases"))
    nlp = RobustMPC(dual_tank, RMPCOptions(solver="ipopt"))
    for k in (0, 15, 40, 95):
        u_prev = run.u[k - 1] if k else np.array([0.02688, 0.25878])
        preview = ev._previews[k]
        a, _ = qp.step(k, run.x[k], u_prev, preview, p, qp.initial_state(None, None, p))
        b, _ = nlp.step(k, run.x[k], u_prev, preview, p, nlp.initial_state(None, None, p))
        assert a.feasible and b.feasible, (a.reason, b.reason)
        assert np.max(np.abs(a.info["C"] - b.info["C"]) / qp.u_range[0]) < 1e-6


def test_too_large_uncertainty_is_an_infeasible_step_not_an_exception():
    big = ccd.problems.get("dual_tank", w_scale=10.0)
    mpc = RobustMPC(big, RMPCOptions())
    x = np.array([0.4, 0.15, 47.5, 35.0, 30.0])
    u = np.array([0.01, 0.15])
    p = np.array([5.0, 5.0, 25.0, 4.5])
    out, _ = mpc.step(0, x, u, big.d_nominal[:10], p, mpc.initial_state(x, u, p))
    assert not out.feasible
    assert "W is too large" in out.reason or "infeasible" in out.reason


def test_gain_has_zeros_on_the_uncontrollable_direction(dual_tank, tank_states):
    run, _ = tank_states
    K = run.schedule.K
    # u does not react to moving mass between nothing: K (e_Mf - ... ) on the total mass
    # direction of the decomposition; for the dual tank K[:, M_f] = -K[:, M_r]
    assert np.allclose(K[:, :, 0], -K[:, :, 1], atol=1e-9 * np.abs(K).max())


def test_bad_options_are_named():
    with pytest.raises(ccd.ProblemDefinitionError, match="horizon"):
        RMPCOptions(horizon=0)
    with pytest.raises(ccd.ProblemDefinitionError, match="Did you mean 'qpoases'"):
        RMPCOptions(solver="qpoase")
    with pytest.raises(ccd.UnknownNameError, match="lqr_q signal 'T_x'"):
        RobustMPC(ccd.problems.get("dual_tank"), RMPCOptions(lqr_q={"T_x": 1.0}))


_GAIN_MPC = {}


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_reused_decomposition_gives_the_gain_of_a_fresh_one(data):
    """The gain reuses the last step's decomposition while it holds: same gain as a fresh
    staircase and SLICOT Riccati solve at the new point."""
    from tests.strategies import dual_tank_points
    pr = ccd.problems.get("dual_tank")
    if not _GAIN_MPC:
        _GAIN_MPC["mpc"] = RobustMPC(pr, RMPCOptions())
    mpc = _GAIN_MPC["mpc"]
    first = data.draw(dual_tank_points(pr))
    second = data.draw(dual_tank_points(pr))
    lin1 = linearize(mpc.lin, *first)
    lin2 = linearize(mpc.lin, *second)
    _, _, kept = mpc.gain(lin1)
    K, nc, used = mpc.gain(lin2, kept)  # the first point's decomposition, if it still holds
    dec = ccd.linalg.controllable_decomposition(lin2.A, lin2.B, mpc.x_range, mpc.u_range)
    assert nc == dec.n_controllable
    A_cc, _, _, B_c = dec.blocks(lin2.A, lin2.B)
    T_c = dec.T[:, :nc]
    K_c, _ = ccd.linalg.dlqr(A_cc, B_c, T_c.T @ mpc.Q @ T_c, mpc.R, check=False)
    K_ref = -K_c @ dec.T_inv[:nc]
    assert np.max(np.abs(K - K_ref)) <= 1e-7 * (1 + np.max(np.abs(K_ref)))
    if nc == kept.n_controllable == 4:  # the total mass is uncontrollable everywhere
        assert used is kept


def test_backoff_tightens_only_its_state_rows_and_the_step_respects_it():
    pr = ccd.problems.get("dual_tank")
    plain = RobustMPC(pr, RMPCOptions())
    backed = RobustMPC(pr, RMPCOptions(backoff={"T_h": (0.0, 0.5), "M_r": 0.01}))
    rows = plain.rows
    names = pr.names("states")
    states = rows.kind == 0  # finite bounds: their differences are the back-offs
    d_lb = np.where(states, backed.rows.lb - np.where(states, rows.lb, 0), 0)
    d_ub = np.where(states, np.where(states, rows.ub, 0) - backed.rows.ub, 0)
    for j, (lo, hi) in enumerate(((0.0, 0.0), (0.01, 0.01), (0.0, 0.5), (0.0, 0.0), (0.0, 0.0))):
        sel = (rows.kind == 0) & (rows.signal == j)
        assert np.allclose(d_lb[sel], lo) and np.allclose(d_ub[sel], hi), names[j]
    other = rows.kind != 0
    assert np.array_equal(backed.rows.lb[other], rows.lb[other])
    assert np.array_equal(backed.rows.ub[other], rows.ub[other])
    # one step from a point with room: the predicted worst-case T_h stays 0.5 K below 50 C
    x = np.array([0.37, 0.1, 48.0, 42.4, 32.8])
    u = np.array([0.027, 0.26])
    p = np.array([5.0, 5.0, 26.967, 5.0])
    preview = pr.d_nominal[:backed.N]
    out, _ = backed.step(0, x, u, preview, p, backed.initial_state(x, u, p))
    assert out.feasible, out.reason
    lin = linearize(backed.lin, x, u, preview[0], p)
    Zc, z0, Zw, _, _ = backed.row_maps(lin, out.K, preview, x, u, preview[0])
    worst = Zc @ out.info["C"] + z0 + Zw @ np.tile(backed.w_c, backed.N) + np.abs(Zw) @ np.tile(
        backed.w_r, backed.N)
    sel = (rows.kind == 0) & (rows.signal == 2)
    assert np.max(worst[sel]) <= 50.0 - 0.5 + 1e-7


@pytest.mark.parametrize("value", [-1.0, (0.1, 0.2, 0.3), "abc", (0.1, float("nan"))])
def test_bad_backoff_is_named(value):
    with pytest.raises(ccd.ProblemDefinitionError, match=r"backoff\['T_h'\]"):
        RMPCOptions(backoff={"T_h": value})


@pytest.fixture(scope="module")
def pump():
    return ccd.problems.get("tests/certify_plants.py:make_pump")


@pytest.mark.parametrize("tube", ["horizon", "mission"])
def test_the_fused_step_gives_the_step_by_step_numbers(dual_tank, pump, tube):
    """One compiled call per step (ccd.control.fused) against the pieces one by one, on the
    dual tank and on a plant with a path row: the same runs to round-off."""
    from ccd.methods.evaluation import Evaluator, decision_bounds
    from ccd.methods.rccd import RCCDOptions
    lb, ub = decision_bounds(pump)
    rng = np.random.default_rng(3)
    cases = [(dual_tank, 10, [np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0,
                                        0.005, 0.1])]),
             (pump, 5, [lb + (ub - lb) * rng.random(lb.size) for _ in range(6)])]
    for problem, horizon, zs in cases:
        fused, pieces = (Evaluator(problem, RCCDOptions.of(tube=tube, horizon=horizon))
                         for _ in range(2))
        pieces.controller._fusable = False
        assert fused.controller._fusable
        n_feasible = 0
        for z in zs:
            a, b = fused.evaluate(z, record=True), pieces.evaluate(z, record=True)
            assert (a.k_fail, a.feasible) == (b.k_fail, b.feasible), (a.reason, b.reason)
            assert a.objective == pytest.approx(b.objective, rel=1e-12, abs=1e-12)
            if a.feasible:
                n_feasible += 1
                assert np.max(np.abs(a.x - b.x)) < 1e-10
                assert np.max(np.abs(a.schedule.K - b.schedule.K)) < 1e-8
        assert n_feasible >= 1
        assert fused.controller._fused  # the fused call did serve these runs


def test_daqp_and_qpoases_give_the_same_mission(dual_tank, tank_states):
    """The default QP solver (DAQP) against qpOASES on one whole evaluation."""
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    z = np.array([5.0, 5.0, 26.967, 5.0, 0.37, 0.1, 49.514, 42.409, 32.782, 0.02688, 0.25878])
    a, b = (Evaluator(dual_tank, RCCDOptions.of(solver=s)).evaluate(z, record=True)
            for s in ("daqp", "qpoases"))
    assert a.feasible and b.feasible
    assert a.objective == b.objective
    assert np.max(np.abs(a.schedule.c - b.schedule.c)) < 1e-9


def test_one_daqp_instance_keeps_nothing_between_solves(dual_tank, tank_states):
    """DAQP serves every mission from one instance: a QP solved after any others gives the
    bits of a fresh instance (so evaluations stay pure, tests/test_purity.py)."""
    from ccd.control.qp import QPSolver
    run, ev = tank_states
    mpc = ev.controller
    p = np.array([5.0, 5.0, 26.967, 5.0])
    state = mpc.initial_state(None, None, p)
    qps = []
    for k in range(0, 60, 3):
        u_prev = run.u[k - 1] if k else np.array([0.02688, 0.25878])
        out, state = mpc.step(k, run.x[k], u_prev, ev._previews[k], p, state)
        assert out.feasible
        arrays = state.qp.arrays
        qps.append((arrays["a"].reshape((mpc.qp.n_rows, mpc.qp.n_var), order="F").copy(),
                    arrays["lba"].copy(), arrays["uba"].copy(), out.info["C"]))
    shared = QPSolver(mpc.qp.H, mpc.qp.n_rows, plugin="daqp")
    for i in np.random.default_rng(0).permutation(len(qps)):
        A, lba, uba, C = qps[i]
        x_shared = shared.solve(A, lba, uba)
        x_fresh = QPSolver(mpc.qp.H, mpc.qp.n_rows, plugin="daqp").solve(A, lba, uba)
        assert np.array_equal(x_shared, x_fresh)
        assert np.max(np.abs(x_shared - C)) < 1e-12


def _same_evaluation(a, b) -> bool:
    """Bit for bit: the result fields, and the run and its schedule when recorded."""
    if (a.objective, a.design_objective, a.violation, a.k_fail, a.reason) != (
            b.objective, b.design_objective, b.violation, b.k_fail, b.reason):
        return False
    if a.x is None or b.x is None:
        return a.x is None and b.x is None
    return all(np.array_equal(u, v) for u, v in (
        (a.x, b.x), (a.u, b.u), *((getattr(a.schedule, f), getattr(b.schedule, f))
                                  for f in ("c", "K", "x_e", "u_e"))))


def test_unrolled_steps_give_the_step_by_step_bits(dual_tank, pump):
    """Several steps as one call (ccd.control.unrolled) against the controller's step one at
    a time: the same evaluations bit for bit, feasible or failing at any step, on the dual
    tank, on a one-input plant with a path row and on one with a terminal row."""
    import tests.certify_plants as cp
    from ccd.methods.evaluation import Evaluator, decision_bounds
    from ccd.methods.rccd import RCCDOptions
    terminal = cp.make(terminal=lambda x, p: [x[1]],
                       terminal_rows=(ccd.Signal("h2_end", "m", 0.94, 0.96),))
    rng = np.random.default_rng(5)
    feasible = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    for problem, horizon, centre, spread, n in ((dual_tank, 10, feasible, 0.3, 12),
                                               (pump, 5, None, 1.0, 8),
                                               (terminal, 5, None, 1.0, 8)):
        lb, ub = decision_bounds(problem)
        centre = (lb + ub) / 2 if centre is None else centre
        zs = [np.clip(centre + spread * (ub - lb) * (rng.random(lb.size) - 0.5), lb, ub)
              for _ in range(n)]
        unrolled, stepwise = (Evaluator(problem, RCCDOptions.of(horizon=horizon))
                              for _ in range(2))
        stepwise.controller._unrollable = False
        outcomes = set()
        for z in zs:
            a, b = unrolled.evaluate(z, record=True), stepwise.evaluate(z, record=True)
            assert _same_evaluation(a, b), (a.reason, b.reason)
            outcomes.add("feasible" if a.feasible else "at 0" if a.k_fail == 0 else "later")
        assert unrolled.controller._unrolled  # the unrolled call did serve these runs
        if problem is dual_tank:  # feasible runs, and runs failing inside a chunk
            assert outcomes == {"feasible", "at 0", "later"}


def test_mission_tube_steps_give_the_step_by_step_bits(dual_tank, pump):
    """The mission tube's steps as two calls a step with the tube's terms between
    (ccd.control.tube_steps) against the controller's step one at a time: the same
    evaluations bit for bit, feasible or failing at any step, on the dual tank (its margins
    by the compiled kernel and by numpy), with the curvature box, with a load of zero width
    (it adds no generator), on a one-input plant with a path row and on one with a terminal
    row."""
    import tests.certify_plants as cp
    from ccd.methods.evaluation import Evaluator, decision_bounds
    from ccd.methods.rccd import RCCDOptions
    terminal = cp.make(terminal=lambda x, p: [x[1]],
                       terminal_rows=(ccd.Signal("h2_end", "m", 0.94, 0.96),))
    narrow = dual_tank.replace(w_lb=dual_tank.w_lb * [0.0, 1.0, 1.0],
                               w_ub=dual_tank.w_ub * [0.0, 1.0, 1.0])
    rng = np.random.default_rng(7)
    feasible = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    cases = ((dual_tank, {}, feasible, 0.2, 10), (dual_tank, {"curvature": True}, feasible,
                                                    0.1, 4),
             (dual_tank, {"tube_kernel": False}, feasible, 0.2, 4),  # numpy's margins
             (narrow, {}, feasible, 0.1, 4), (pump, {}, None, 1.0, 8),
             (terminal, {}, None, 1.0, 8))
    for problem, extra, centre, spread, n in cases:
        lb, ub = decision_bounds(problem)
        centre = (lb + ub) / 2 if centre is None else centre
        zs = [centre] + [np.clip(centre + spread * (ub - lb) * (rng.random(lb.size) - 0.5),
                                 lb, ub) for _ in range(n)]
        horizon = 10 if problem.n_x == dual_tank.n_x else 5
        fast, stepwise = (Evaluator(problem, RCCDOptions.of(tube="mission", horizon=horizon,
                                                            **extra)) for _ in range(2))
        stepwise.controller._tube_steps = False
        taken = []  # the steps the fast path took
        run_steps = fast.controller.run_steps

        def counted(*args, run_steps=run_steps, taken=taken):
            block, state = run_steps(*args)
            taken.append(0 if block is None else block.size)
            return block, state
        fast.controller.run_steps = counted
        outcomes, steps = set(), 0
        for z in zs:
            a, b = fast.evaluate(z, record=True), stepwise.evaluate(z, record=True)
            assert _same_evaluation(a, b), (problem.name, extra, a.reason, b.reason)
            outcomes.add("feasible" if a.feasible else "at 0" if a.k_fail == 0 else "later")
            steps += problem.n_steps if a.feasible else a.k_fail
        # the two-call loop did serve these runs (all but each run's first step and the
        # steps that fail, or make a new decomposition)
        assert sum(taken) >= 0.8 * steps, (problem.name, extra, sum(taken), steps)
        if problem is dual_tank and not extra:  # feasible runs, and runs failing after 0
            assert {"feasible", "later"} <= outcomes, outcomes


def test_unrolled_steps_with_the_uncompiled_check(dual_tank, monkeypatch):
    """A row matrix past CHECK_COMPILE_MAX is checked by CasADi's virtual machine: the same
    evaluations bit for bit as step by step."""
    import ccd.control.unrolled as unrolled
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    monkeypatch.setattr(unrolled, "CHECK_COMPILE_MAX", 0)
    z = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    fast, stepwise = (Evaluator(dual_tank, RCCDOptions.of()) for _ in range(2))
    stepwise.controller._unrollable = False
    a, b = fast.evaluate(z, record=True), stepwise.evaluate(z, record=True)
    assert a.feasible and _same_evaluation(a, b)
    (fn,) = fast.controller._unrolled.values()
    assert fn.check.is_a("MXFunction")  # the check inside is not the compiled one


def _rotating(n_steps: int = 30):
    """x' = -a x + (cos d, sin d) u: a controllable direction that turns with the previewed
    disturbance, so the decomposition moves at every step."""
    import casadi as ca
    return ccd.Problem(
        name="rotating",
        states=(ccd.Signal("x1", "m", -1.0, 1.0, init_lb=-0.2, init_ub=0.2),
                ccd.Signal("x2", "m", -1.0, 1.0, init_lb=-0.2, init_ub=0.2)),
        inputs=(ccd.Signal("u", "N", -1.0, 1.0),), disturbances=(ccd.Signal("theta", "rad"),),
        params=(ccd.Signal("a", "1/s", 0.2, 2.0),),
        dynamics=lambda x, u, d, p: [-p[0] * x[0] + ca.cos(d[0]) * u[0] + 0.05,
                                     -p[0] * x[1] + ca.sin(d[0]) * u[0] - 0.05],
        objective=lambda p, x0: p[0], dt=0.5, n_steps=n_steps,
        d_nominal=np.linspace(0.0, 1.2, n_steps)[:, None], w_lb=np.array([-0.005]),
        w_ub=np.array([0.005]))


def test_a_declined_fast_path_is_tried_again_later_and_later():
    """Where the decomposition moves at every step the unrolled call declines each step: the
    evaluator then tries it after 1, 2, 4, ... steps, and the run is the step-by-step one."""
    from ccd.methods.evaluation import Evaluator, decision_bounds
    from ccd.methods.rccd import RCCDOptions
    problem = _rotating()
    fast, stepwise = (Evaluator(problem, RCCDOptions.of(horizon=10)) for _ in range(2))
    stepwise.controller._unrollable = False
    calls = []
    run_steps = fast.controller.run_steps

    def counted(k, *args):
        block, state = run_steps(k, *args)
        calls.append((k, None if block is None else block.size))
        return block, state
    fast.controller.run_steps = counted
    lb, ub = decision_bounds(problem)
    a = fast.evaluate((lb + ub) / 2, record=True)
    b = stepwise.evaluate((lb + ub) / 2, record=True)
    assert a.feasible and _same_evaluation(a, b)
    declined = [k for k, size in calls if size == 0]
    assert len(declined) >= 3 and len(calls) <= 8, calls  # not one chunk per step
    gaps = np.diff(declined)
    assert all(gap >= 2 ** i for i, gap in enumerate(gaps))


@pytest.mark.parametrize("tube", ["horizon", "mission"])
def test_a_step_the_fast_path_declined_is_not_asked_of_it_again(dual_tank, tube):
    """A block that stops before a step the controller's step must take (``declined``): the
    evaluator takes that step so, without running the fast path on it a second time; the
    runs stay the step-by-step ones."""
    from ccd.methods.evaluation import Evaluator, decision_bounds
    from ccd.methods.rccd import RCCDOptions
    lb, ub = decision_bounds(dual_tank)
    rng = np.random.default_rng(5)
    centre = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    zs = [np.clip(centre + 0.3 * (ub - lb) * (rng.random(lb.size) - 0.5), lb, ub)
          for _ in range(12)]
    fast, stepwise = (Evaluator(dual_tank, RCCDOptions.of(tube=tube)) for _ in range(2))
    stepwise.controller._unrollable = stepwise.controller._tube_steps = False
    calls = []
    run_steps = fast.controller.run_steps

    def counted(k, *args):
        block, state = run_steps(k, *args)
        calls.append((k, block))
        return block, state
    fast.controller.run_steps = counted
    n_declined = 0
    for z in zs:
        calls.clear()
        a, b = fast.evaluate(z, record=True), stepwise.evaluate(z, record=True)
        assert _same_evaluation(a, b), (a.reason, b.reason)
        for i, (k1, b1) in enumerate(calls):
            if b1 is not None and b1.size and b1.declined:
                n_declined += 1  # step k1 + size was the controller step's alone
                assert all(k2 != k1 + b1.size for k2, _ in calls[i + 1:]), calls
    assert n_declined  # these designs have such blocks


def test_a_subclass_step_is_not_bypassed(dual_tank):
    """The fast path reproduces RobustMPC.step: a subclass that overrides step sees every step."""
    from ccd.control.rmpc import RobustMPC
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    seen = []

    class Logged(RobustMPC):
        def step(self, k, *args):
            seen.append(k)
            return super().step(k, *args)
    ev = Evaluator(dual_tank, RCCDOptions.of())
    ev.controller.__class__ = Logged
    z = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    assert ev.evaluate(z).feasible and seen == list(range(dual_tank.n_steps))


def test_a_subclass_tube_is_not_bypassed(dual_tank):
    """A subclass that changes the mission tube's propagation sees every step's, those the fast
    path takes included (it propagates through the controller's ``_next_tube``)."""
    from ccd.control.rmpc import RobustMPC
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    seen = []

    class Wider(RobustMPC):
        def _next_tube(self, tube, *args):
            seen.append(tube.n_g)
            return super()._next_tube(tube, *args)
    ev = Evaluator(dual_tank, RCCDOptions.of(tube="mission"))
    ev.controller.__class__ = Wider
    z = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    assert ev.evaluate(z).feasible and len(seen) == dual_tank.n_steps


def test_a_load_outside_the_state_equations_adds_no_generator():
    """A load that enters only a path row (its column of E is structurally zero) adds nothing
    to the mission tube, on both paths, which agree bit for bit."""
    import casadi as ca

    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    n = 20
    problem = ccd.Problem(
        name="demand_in_a_row",
        states=(ccd.Signal("h", "m", 0.5, 1.5, init_lb=1.0, init_ub=1.0),),
        inputs=(ccd.Signal("q", "m3/s", 0.0, 3.0),),
        disturbances=(ccd.Signal("d", "m3/s", 0.0, 5.0), ccd.Signal("e", "m3/s", 0.0, 5.0)),
        params=(ccd.Signal("P", "-", 0.5, 2.0),),
        dynamics=lambda x, u, d, p: [(u[0] - d[0]) / p[0]], objective=lambda p, x0: p[0],
        dt=1.0, n_steps=n, d_nominal=np.tile([0.4, 0.2], (n, 1)), w_lb=np.array([-0.01, -0.02]),
        w_ub=np.array([0.01, 0.02]),
        path=lambda x, u, d, p: [u[0] - d[1] + 0.0 * ca.sin(x[0])], path_names=("supply",))
    fast, stepwise = (Evaluator(problem, RCCDOptions.of(tube="mission", horizon=5))
                      for _ in range(2))
    stepwise.controller._tube_steps = False
    tubes = []
    run_steps = fast.controller.run_steps

    def counted(*args):
        block, state = run_steps(*args)
        tubes.append(state.tube)
        return block, state
    fast.controller.run_steps = counted
    z = np.array([1.0, 1.0, 0.4])
    a, b = fast.evaluate(z, record=True), stepwise.evaluate(z, record=True)
    assert a.feasible and _same_evaluation(a, b)
    assert fast.controller._w_keep.tolist() == [True, False]
    assert tubes[-1].n_g == n  # after the last step: one generator a step (d's), none from e


def test_a_row_that_overflows_is_reported_not_raised():
    """A path row at -inf with finite derivatives puts both tightened bounds at +inf: an
    infeasible step with its reason, not DAQP's ill-posed error."""
    import casadi as ca

    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    n = 20
    problem = ccd.Problem(
        name="overflow",
        states=(ccd.Signal("h", "m", 0.5, 1.5, init_lb=1.0, init_ub=1.0),),
        inputs=(ccd.Signal("q", "m3/s", 0.0, 3.0),),
        disturbances=(ccd.Signal("d", "m3/s", 0.0, 5.0),),
        params=(ccd.Signal("P", "-", 0.0, 800.0),),
        dynamics=lambda x, u, d, p: [u[0] - d[0]], objective=lambda p, x0: p[0], dt=1.0,
        n_steps=n, d_nominal=np.full((n, 1), 0.4), w_lb=np.array([-0.01]),
        w_ub=np.array([0.01]),
        path=lambda x, u, d, p: [u[0] + 10.0 - ca.exp(p[0])], path_names=("rating",))
    ev = Evaluator(problem, RCCDOptions.of(horizon=5))
    assert ev.evaluate(np.array([1.0, 1.0, 0.4])).feasible
    out = ev.evaluate(np.array([750.0, 1.0, 0.4]))  # exp(750) overflows
    assert out.k_fail == 0 and "not finite" in out.reason


def test_fused_step_merged_gives_the_same_bits(dual_tank, monkeypatch):
    """The fused step with its common subexpressions merged (ccd.compile.merged, on every
    compiled and VM function) against the same function unmerged: a quarter fewer
    instructions, the same bits on random inputs over six orders of magnitude."""
    import ccd.compile
    from ccd.control.rmpc import RMPCOptions, RobustMPC
    mpc = RobustMPC(dual_tank, RMPCOptions(compile=False, tube="mission"))
    fast = mpc._fused_fn(4).call.fn
    monkeypatch.setattr(ccd.compile, "merged", lambda fn: fn)
    plain = RobustMPC(dual_tank, RMPCOptions(compile=False, tube="mission"))._fused_fn(4).call.fn
    assert fast.n_instructions() < 0.8 * plain.n_instructions()
    rng = np.random.default_rng(0)
    for _ in range(40):
        z = rng.normal(size=plain.size_in(0)) * 10.0 ** rng.uniform(-3, 3)
        assert np.array_equal(np.array(fast(z)), np.array(plain(z)), equal_nan=True)
