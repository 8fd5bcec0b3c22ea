import numpy as np
import pytest

import ccd
from ccd.methods.evaluation import Evaluator
from ccd.methods.rccd import RCCDOptions
from ccd.model.plant import one_step_map

FEASIBLE = np.array([5.0, 5.0, 26.967, 5.0, 0.37, 0.1, 49.514, 42.409, 32.782, 0.02688, 0.25878])


def replay(problem, result):
    """Deploy the stored schedule on the nonlinear plant with the nominal profile."""
    F = one_step_map(problem)
    x = result.x0.copy()
    xs = [x]
    u_lb, u_ub = problem.lb("inputs"), problem.ub("inputs")
    for k in range(problem.n_steps):
        u = result.schedule.input(k, x, u_lb, u_ub)
        x = np.array(F(x, u, problem.d_nominal[k], result.p)).ravel()
        xs.append(x)
    return np.array(xs)


def test_evaluation_is_feasible_and_records_a_consistent_schedule(dual_tank):
    ev = Evaluator(dual_tank, RCCDOptions.of())
    run = ev.evaluate(FEASIBLE, record=True)
    assert run.feasible and run.k_fail == dual_tank.n_steps
    s = run.schedule
    assert s.c.shape == (100, 2) and s.K.shape == (100, 2, 5)
    assert s.x_e.shape == (100, 5) and s.u_e.shape == (100, 2)
    # the deployed law on the RK4 map from x0 under the nominal profile is the design run
    # (at x = x_e it applies u = c + u_e): the schedule is recorded at the right points
    F = one_step_map(dual_tank)
    u_lb, u_ub = dual_tank.lb("inputs"), dual_tank.ub("inputs")
    p, x0, u0 = ev.split(FEASIBLE)
    x, X, U = x0, [x0], []
    for k in range(dual_tank.n_steps):
        U.append(s.inputs(k, x, u_lb, u_ub))
        x = np.array(F(x, U[-1], dual_tank.d_nominal[k], p)).ravel()
        X.append(x)
    x_range = dual_tank.ub("states") - dual_tank.lb("states")
    assert np.max(np.abs(np.array(X) - run.x) / x_range) < 1e-12
    assert np.max(np.abs(np.array(U) - run.u) / (u_ub - u_lb)) < 1e-12
    # the robust rows of step k's first input hold for every w: inside the input bounds and
    # rate limits (|u_k - u_{k-1}| <= du_max from u_{-1} = u0), up to the QP check's tolerance
    tol = ev.controller.options.check_tol
    rate = np.abs(np.diff(np.vstack([u0, run.u]), axis=0))
    assert np.all(rate <= dual_tank.du_max * (1 + 2 * tol))
    assert np.all(run.u >= u_lb - tol * (u_ub - u_lb)) and np.all(run.u <= u_ub + tol * (
        u_ub - u_lb))


def test_infeasible_evaluation_is_graded(dual_tank):
    ev = Evaluator(dual_tank, RCCDOptions.of())
    z = FEASIBLE.copy()
    z[4] = 0.2  # too little reservoir fluid for the mission
    run = ev.evaluate(z)
    assert not run.feasible and 0 < run.violation <= 1.0 + 1.0
    assert run.reason.startswith(f"step {run.k_fail}")


def test_small_budget_run_is_deterministic_across_workers(dual_tank, olccd_result):
    a = ccd.solve(dual_tank, method="rccd", max_evals=24, workers=1, seed=3,
                  start=olccd_result)
    b = ccd.solve(dual_tank, method="rccd", max_evals=24, workers=2, seed=3,
                  start=olccd_result)
    assert np.array_equal(a.p, b.p) and np.array_equal(a.x0, b.x0)
    assert a.objective == b.objective and a.status == b.status
    assert a.stats["evaluations"] == b.stats["evaluations"]


def test_small_budget_run_gives_a_replayable_feasible_design(dual_tank, olccd_result,
                                                              tmp_path):
    r = ccd.solve(dual_tank, method="rccd", max_evals=60, workers=2)
    assert r.status.ok, r.message
    # the open loop with full preview is a lower bound
    assert r.objective >= olccd_result.objective - 1e-9
    X = replay(dual_tank, r)
    lb, ub = dual_tank.lb("states"), dual_tank.ub("states")
    assert np.all(X >= lb - 1e-9 * (ub - lb)) and np.all(X <= ub + 1e-9 * (ub - lb))
    assert np.allclose(X, r.x, atol=1e-8)
    back = ccd.load(r.save(tmp_path / "rccd.h5"))
    assert np.array_equal(back.schedule.K, r.schedule.K)


def test_binary_constraint_runs_phase_one(dual_tank):
    r = ccd.solve(dual_tank, method="rccd", max_evals=40, workers=2, constraint="binary")
    assert "phase_one_evals" in r.stats
    if r.status.ok:
        assert r.schedule is not None


def test_bad_options_are_rejected():
    with pytest.raises(TypeError, match="unknown option 'max_eval'.*'max_evals'"):
        ccd.solve("dual_tank", method="rccd", max_eval=3)
    with pytest.raises(ccd.ProblemDefinitionError, match="constraint = 'soft'"):
        ccd.solve("dual_tank", method="rccd", constraint="soft")
    with pytest.raises(ccd.ProblemDefinitionError, match="workers = 0"):
        ccd.solve("dual_tank", method="rccd", workers=0)


@pytest.mark.slow
def test_full_rccd_within_three_percent_of_ol(dual_tank, olccd_result):
    """Table 1, rCCD column: the paper reports 2.84 kg, +1.0 % over OL CCD's 2.81 kg; the
    issue's acceptance is M_sys(rCCD) >= M_sys(OL) and within 3 % above it."""
    r = ccd.solve(dual_tank, method="rccd")
    assert r.status.ok, r.message
    gap = r.objective / olccd_result.objective - 1
    assert 0 <= gap <= 0.03, gap
    assert abs(r.design["C_c"] - 5.0) < 0.05 and abs(r.design["C_h"] - 5.0) < 0.05
    X = replay(dual_tank, r)
    lb, ub = dual_tank.lb("states"), dual_tank.ub("states")
    assert np.all(X >= lb - 1e-9 * (ub - lb)) and np.all(X <= ub + 1e-9 * (ub - lb))


@pytest.mark.slow
def test_full_certified_rccd_holds_every_draw_within_one_and_a_half_percent(dual_tank,
                                                                             olccd_result):
    """Issue (certified rCCD): n = 1000 draws on the nonlinear plant, none violating a state
    bound by more than 1e-3 of its range; objective within 1.5 % above OL CCD (the goal)."""
    from ccd.paper.reproduce import CERTIFIED
    paper = ccd.solve(dual_tank, method="rccd", start=olccd_result, tube="horizon")
    r = ccd.solve(dual_tank, method="rccd", start=paper, **CERTIFIED)
    assert r.status.ok and r.stats["calibration_passed"], r.message
    assert 0 <= r.objective / olccd_result.objective - 1 <= 0.015
    rep = ccd.robustness(r, n=1000, seed=0)
    assert rep.share_violating == 0, rep.summary()
    assert ccd.adversarial(r).worst <= 0


def test_bad_start_and_draw_count_are_named(dual_tank, olccd_result):
    with pytest.raises(ccd.ProblemDefinitionError, match="start has 3 values; expected 11"):
        ccd.solve(dual_tank, method="rccd", start=[1.0, 2.0, 3.0], max_evals=2)
    with pytest.raises(ccd.ProblemDefinitionError, match="start = 'ol'"):
        ccd.solve(dual_tank, method="rccd", start="ol")
    with pytest.raises(ccd.ProblemDefinitionError, match="n = 0"):
        ccd.robustness(olccd_result, n=0)


def test_verify_deploys_the_schedule_under_the_vertices_of_W(dual_tank):
    """The paper-faithful loop rides its bounds: deployed under a constant vertex of W it
    leaves them, which verify=True reports as a graded violation."""
    z = FEASIBLE
    plain = Evaluator(dual_tank, RCCDOptions.of()).evaluate(z)
    checked = Evaluator(dual_tank, RCCDOptions.of(verify=True)).evaluate(z)
    assert plain.feasible
    assert not checked.feasible and checked.violation > 1e-3
    assert "vertex of W" in checked.reason
    assert checked.objective == plain.objective


def test_an_interrupted_search_keeps_the_best_design(dual_tank):
    """A search that reports an interruption (NOMAD's own Ctrl-C handler does, with "Ctrl-C"
    in its stop reason): the result is the best feasible design so far, status interrupted."""
    from dataclasses import dataclass

    from ccd.search import SearchOptions, SearchOutcome, register_search

    @dataclass(frozen=True)
    class StopOptions(SearchOptions):
        pass

    class StopAfterStart:
        def __init__(self, options):
            self.options = options

        def minimize(self, evaluate_block, start, lb, ub, budget, seed, **kind):
            evaluate_block([start])
            return SearchOutcome("Ctrl-C (Base) No more points to evaluate", False, True)

    register_search("stop_after_start", StopAfterStart, StopOptions, replace=True)
    r = ccd.solve(dual_tank, method="rccd", start=FEASIBLE, search="stop_after_start",
                  workers=1)
    assert r.status is ccd.Status.INTERRUPTED and r.status.ok
    assert np.array_equal(np.concatenate([r.p, r.x0, r.u0]), FEASIBLE)
    assert r.schedule is not None and r.stats["evaluations"] == 1
