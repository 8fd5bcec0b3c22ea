"""The mission tube (tube="mission") against exact reachable sets (issue: certified rCCD)."""

import itertools

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ccd.control.rmpc import RMPCOptions, RMPCState, RobustMPC
from ccd.control.tube import Tube, tube_terms
from ccd.methods.evaluation import Evaluator
from ccd.methods.rccd import RCCDOptions
from ccd.model.plant import linearize
from tests.strategies import linear_plants
from tests.test_rccd import FEASIBLE
from tests.test_rmpc import linear_problem, linear_problem_of


def design_run(mpc, problem, x0, u0, p, steps):
    """Design run of the controller; returns per-step (A, B, E, K) and tube states."""
    x, u = x0.copy(), u0.copy()
    state = mpc.initial_state(x0, u0, p)
    models, states = [], [state]
    for k in range(steps):
        preview = problem.d_nominal[np.minimum(np.arange(k, k + mpc.N), problem.n_steps - 1)]
        out, state = mpc.step(k, x, u, preview, p, state)
        if not out.feasible:
            return models, states, out
        lin = linearize(mpc.lin, x, u, preview[0], p)
        models.append((lin.A, lin.B, lin.E, out.K))
        states.append(state)
        x = np.array(mpc.plant.F(x, out.u, problem.d_nominal[k], p)).ravel()
        u = out.u
    return models, states, None


def support(state, a):
    return a @ state.tube.center + np.sum(np.abs(a @ state.tube.G))


# the directions in which the tube's and the reachable set's support functions are compared
_ANGLES = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
DIRECTIONS = np.column_stack([np.cos(_ANGLES), np.sin(_ANGLES)])


@settings(max_examples=12, deadline=None)
@given(linear_plants(2, 1, 1))
def test_mission_tube_is_the_exact_reachable_set_of_a_linear_loop(plant):
    pr = linear_problem_of(*plant, 0.02)
    mpc = RobustMPC(pr, RMPCOptions(horizon=2, tube="mission", compile=False))
    p = np.array([0.5])
    models, states, failed = design_run(mpc, pr, np.zeros(2), np.zeros(1), p, 4)
    steps = len(models)
    assume(steps >= 2)  # a plant the loop cannot hold two steps has no tube to compare
    for k in range(1, steps + 1):
        # all vertex sequences w_0 .. w_{k-1}: the deviation e_k of the deployed loop
        reach = []
        for seq in itertools.product((pr.w_lb[0], pr.w_ub[0]), repeat=k):
            e = np.zeros(2)
            for j in range(k):
                A, B, E, K = models[j]
                e = (A + B @ K) @ e + E[:, 0] * seq[j]
            reach.append(e)
        reach = np.array(reach)
        for a in DIRECTIONS:
            assert abs(support(states[k], a) - np.max(reach @ a)) < 1e-10 * (
                1 + abs(np.max(reach @ a)))


def test_curvature_allowance_vanishes_on_a_linear_plant():
    pr = linear_problem(5, 2, 1, 1, 0.02)
    p = np.array([0.5])
    plain = RobustMPC(pr, RMPCOptions(horizon=2, tube="mission"))
    curved = RobustMPC(pr, RMPCOptions(horizon=2, tube="mission", curvature=True))
    _, a, _ = design_run(plain, pr, np.zeros(2), np.zeros(1), p, 4)
    _, b, _ = design_run(curved, pr, np.zeros(2), np.zeros(1), p, 4)
    assert len(a) == len(b) > 1
    for sa, sb in zip(a, b, strict=True):
        for d in np.eye(2):
            assert abs(support(sa, d) - support(sb, d)) < 1e-9


def test_sampled_rollouts_never_leave_the_tube():
    pr = linear_problem(11, 3, 2, 2, 0.03)
    mpc = RobustMPC(pr, RMPCOptions(horizon=3, tube="mission"))
    p = np.array([0.5])
    models, states, failed = design_run(mpc, pr, np.zeros(3), np.zeros(2), p, pr.n_steps)
    assert failed is None, failed.reason
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(20, 3))
    for _ in range(300):
        e = np.zeros(3)
        for k, (A, B, E, K) in enumerate(models):
            w = rng.uniform(pr.w_lb, pr.w_ub)
            e = (A + B @ K) @ e + E @ w
            h = np.array([support(states[k + 1], a) for a in dirs])
            assert np.all(dirs @ e <= h + 1e-12)


def test_total_mass_tube_grows_by_tau_times_exit_flow_half_width(dual_tank):
    ev = Evaluator(dual_tank, RCCDOptions.of(tube="mission"))
    mpc = ev.controller
    # a generous design, robustly feasible over the whole mission with the mission tube
    z = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    p, x0, u0 = ev.split(z)
    models, states, failed = design_run(mpc, dual_tank, x0, u0, p, dual_tank.n_steps)
    assert failed is None, failed.reason
    v = np.array([1.0, 1.0, 0, 0, 0])
    half_width = 0.5 * (dual_tank.w_ub[2] - dual_tank.w_lb[2])
    for k in range(1, len(states)):
        assert abs(np.sum(np.abs(v @ states[k].tube.G)) - k * dual_tank.dt * half_width) < 1e-12


def test_horizon_tube_keeps_no_generators(dual_tank):
    mpc = RobustMPC(dual_tank, RMPCOptions(tube="horizon"))
    assert mpc.initial_state(None, None, None).tube is None


def test_certified_evaluation_is_stricter_than_the_paper(dual_tank):
    """Along the certified loop's design run of one design, at each step's linearisation and
    gain: every row's tightened band under the mission tube lies inside its band under the
    paper's horizon tube (W is centred, so the tube adds margins and no shift), strictly for
    some row once the tube has generators, hence the paper's step is feasible wherever the
    certified one is. The design (tests/test_rccd.py's FEASIBLE) is feasible for the paper's
    loop, its schedule leaves the bounds under a vertex of W, and the certified loop rejects it.
    """
    pr = dual_tank
    assert np.array_equal(pr.w_lb, -pr.w_ub)  # w_c = 0: the tube's centre stays at 0
    paper_ev = Evaluator(pr, RCCDOptions.of())
    cert_ev = Evaluator(pr, RCCDOptions.of(tube="mission"))
    paper, cert = paper_ev.controller, cert_ev.controller
    assert np.array_equal(paper.rows.lb, cert.rows.lb) and np.array_equal(paper.rows.ub,
                                                                           cert.rows.ub)
    p, x0, u0 = cert_ev.split(FEASIBLE)
    x, u, state = x0.copy(), u0.copy(), cert.initial_state(x0, u0, p)
    paper_qp = paper.qp.new_solver()
    k_fail = pr.n_steps
    for k in range(pr.n_steps):
        preview = cert_ev._previews[k]
        out, nxt = cert.step(k, x, u, preview, p, state)
        # the paper's step at the same point, with the same decomposition (so the same gain)
        ref, _ = paper.step(k, x, u, preview, p, RMPCState(state.decomposition, None, paper_qp))
        assert np.array_equal(ref.K, out.K)
        lin = linearize(cert.lin, x, u, preview[0], p)
        _, z0, Zw, Ze, Zu = cert.row_maps(lin, out.K, preview, x, u, preview[0])
        n_active = min(cert.N, pr.n_steps - k)
        lo_h, hi_h = paper.qp.tightened_bounds(z0, Zw, n_active, paper.rows.lb, paper.rows.ub)
        margin, shift = tube_terms(np.hstack([Ze, Zu]), state.tube)
        assert not np.any(shift)
        lo_m, hi_m = cert.qp.tightened_bounds(z0, Zw, n_active, cert.rows.lb, cert.rows.ub,
                                              margin, shift)
        assert np.all(lo_m >= lo_h) and np.all(hi_m <= hi_h), k
        if k:  # the tube has generators: some band is strictly narrower
            assert np.any((lo_m > lo_h) | (hi_m < hi_h)), k
        # same rows, narrower bands: the certified QP's feasible set lies in the paper's
        assert ref.feasible or not out.feasible, (k, ref.reason)
        if not out.feasible:
            k_fail = k
            break
        x = cert_ev.F_step(x, out.u, cert_ev.D[k], p)[0].ravel()
        u, state = out.u, nxt
    # this design: the certified loop stops at a step that the paper's loop accepts
    assert 0 < k_fail < pr.n_steps and ref.feasible, ref.reason
    paper_run = paper_ev.evaluate(FEASIBLE)
    deployed = Evaluator(pr, RCCDOptions.of(verify=True)).evaluate(FEASIBLE)
    certified = cert_ev.evaluate(FEASIBLE)
    assert paper_run.feasible
    assert not deployed.feasible and "vertex of W" in deployed.reason
    assert not certified.feasible and certified.k_fail == k_fail < pr.n_steps


# ---------------------------------------------------------------- the compiled margin kernel
def _kernel_module():
    import pytest

    from ccd.compile import compiled_extension
    module = compiled_extension("control/tube_kernel.c")
    if module is None:
        pytest.skip("no C compiler or Python headers: the margins run in numpy")
    return module


def _layout(a: np.ndarray, layout: str) -> np.ndarray:
    """The same values as ``a`` in another memory layout."""
    if layout == "F":
        return np.asfortranarray(a)
    if layout == "strided":  # every other column of a wider array
        wide = np.zeros((a.shape[0], 2 * a.shape[1]))
        wide[:, ::2] = a
        return wide[:, ::2]
    if layout == "reversed":  # negative strides on both axes
        return np.ascontiguousarray(a[::-1, ::-1])[::-1, ::-1]
    return np.ascontiguousarray(a)


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 11), st.integers(1, 9), st.integers(0, 21),
       st.sampled_from(["C", "F", "strided", "reversed"]), st.booleans(),
       st.integers(0, 2**32 - 1))
def test_margin_kernel_is_numpy_s_margins_to_rounding(n_rows, n_h, n_g, layout, padded, seed):
    """The kernel's margins and shifts against numpy's (tube_terms without a kernel), on row
    counts around its tiles of four and generator counts around its lanes, for Z in any
    layout and H with padded rows; its vector and plain paths give the same bits."""
    module = _kernel_module()
    rng = np.random.default_rng(seed)
    Z = _layout(rng.standard_normal((n_rows, n_h)), layout)
    H = rng.standard_normal((n_h, 1 + n_g))
    H[:, rng.random(1 + n_g) < 0.2] = 0.0  # exact zeros (a column Phi maps to zero)
    if padded:  # rows further apart than their length
        H = np.hstack([H, np.full((n_h, 3), np.nan)])[:, :1 + n_g]
    tube = Tube(H, n_h)
    margin, shift = tube_terms(Z, tube, kernel=module.terms)
    ref_margin, ref_shift = tube_terms(Z, tube)
    # each sum of n_g terms of n_h products: the two orders differ by rounding only
    bound = 4 * (n_h + n_g + 1) * np.finfo(float).eps
    size = np.abs(Z) @ np.abs(H)
    assert np.all(np.abs(margin - ref_margin) <= bound * size[:, 1:].sum(axis=1))
    assert np.all(np.abs(shift - ref_shift) <= bound * size[:, 0])
    plain = np.empty(n_rows), np.empty(n_rows)
    module.terms_plain(Z, H, *plain)
    assert np.array_equal(plain[0], margin) and np.array_equal(plain[1], shift)


def test_margin_kernel_propagates_nan_and_inf_as_numpy():
    """A NaN or infinite entry makes the same rows NaN or infinite as numpy's terms."""
    module = _kernel_module()
    rng = np.random.default_rng(3)
    for bad in (np.nan, np.inf, -np.inf):
        for where in ("Z", "G", "c"):
            Z, H = rng.standard_normal((9, 5)), rng.standard_normal((5, 14))
            if where == "Z":
                Z[4, 2] = bad
            else:
                H[1, 6 if where == "G" else 0] = bad
            m, s = np.empty(9), np.empty(9)
            module.terms(Z, H, m, s)
            with np.errstate(invalid="ignore"):
                rm, rs = tube_terms(Z, Tube(H, 5))
            for got, ref in ((m, rm), (s, rs)):
                assert np.array_equal(np.isnan(got), np.isnan(ref)), (bad, where)
                assert np.array_equal(np.isinf(got), np.isinf(ref)), (bad, where)


def test_margin_kernel_refuses_what_it_cannot_read():
    """Wrong dtype, rank, shapes, H not in rows, outputs that overlap: a one-line error that
    names the field, what it got and what was expected."""
    import pytest
    module = _kernel_module()
    Z, H, m, s = np.ones((3, 2)), np.ones((2, 4)), np.empty(3), np.empty(3)
    module.terms(Z, H, m, s)
    assert np.array_equal(m, [6.0] * 3) and np.array_equal(s, [2.0] * 3)
    module.terms(Z, np.ones((2, 1))[:, ::5], m, s)  # one column: its stride is not read
    ro = np.empty(3)
    ro.setflags(write=False)
    for args, error, text in (
            ((Z.astype(np.float32), H, m, s), TypeError, "Z is a 2-d array of format 'f'"),
            ((Z, H[0], m, s), TypeError, "H is a 1-d array"),
            (([1.0], H, m, s), TypeError, "Z (list) is not usable"),
            ((Z, H, ro, s), TypeError, "margin (numpy.ndarray) is not usable: buffer source "
                                        "array is read-only"),
            ((Z, np.ones((3, 4)), m, s), ValueError, "H has shape (3, 4) for Z of shape (3, 2)"),
            ((Z, H[:, ::2], m, s), ValueError, "H's columns are 16 bytes apart"),
            ((Z, H, np.empty(2), s), ValueError, "margin has length 2; expected 3"),
            ((Z, H, m, m), ValueError, "shift overlaps margin"),
            ((Z, H, H[0, :3], s), ValueError, "margin overlaps H"),
            ((Z, H, m), TypeError, "3 arguments given; expected 4")):
        with pytest.raises(error) as info:
            module.terms(*args)
        assert text in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_a_controller_keeps_to_its_tube_kernel_option(dual_tank, monkeypatch):
    """tube_kernel resolved once per controller (None: the kernel where compile is on), used
    by its step and its fast path alike; the two ways give the same numbers to rounding;
    True where the kernel cannot be had is a one-line error, before any step."""
    import pytest

    import ccd.control.tube as tube_module
    from ccd.control.rmpc_options import resolve_tube_kernel
    from ccd.errors import CCDError
    _kernel_module()
    z = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    runs = {}
    for value, compile, expected in ((None, True, True), (None, False, False),
                                     (True, False, True), (False, True, False)):
        ev = Evaluator(dual_tank, RCCDOptions.of(tube="mission", compile=compile,
                                                 tube_kernel=value))
        assert ev.controller.tube_kernel is expected
        runs[value, compile] = ev.evaluate(z, record=True)
    assert all(r.feasible for r in runs.values())
    assert np.allclose(runs[None, True].x, runs[False, True].x, rtol=1e-9, atol=1e-12)
    assert not resolve_tube_kernel(RMPCOptions(tube="horizon", tube_kernel=True))
    from ccd.errors import ProblemDefinitionError
    with pytest.raises(ProblemDefinitionError,
                       match=r"^option controller.tube_kernel = 'yes'; expected true or false"):
        RCCDOptions.of(tube="mission", tube_kernel="yes")
    monkeypatch.setattr(tube_module, "kernel_status",
                        lambda: pytest.fail("the kernel is built where compiling is off"))
    assert not resolve_tube_kernel(RMPCOptions(tube="mission", compile=False))
    monkeypatch.setattr(tube_module, "kernel_status", lambda: "this CPU has no AVX2")
    assert not resolve_tube_kernel(RMPCOptions(tube="mission"))
    with pytest.raises(CCDError) as info:
        RobustMPC(dual_tank, RMPCOptions(tube="mission", tube_kernel=True))
    assert "option tube_kernel = True, but on " in str(info.value)
    assert "this CPU has no AVX2" in str(info.value)
