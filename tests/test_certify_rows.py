"""Every constraint certified (issue "Modelling power", item 4): planted violations of a rate
limit, an input bound (the law before its clip), a path row, an algebraic state and a terminal
row, each detected and named by ``ccd.robustness``, ``ccd.adversarial`` and the simulation's
constraint report; the objective's distribution over the draws; and a certified design whose
binding constraint is a path row, which holds 0 of 1000 draws on that row."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import ccd
from ccd import Signal
from ccd.analysis.robustness import draw_uncertainty, loads, rollout_law
from ccd.cli import main
from ccd.control.policy import AffineSchedule, OpenLoop
from ccd.model.cost import Costs
from ccd.result import ProblemSummary, Result, Status
from tests import certify_plants as cp

PLANTS = Path(__file__).with_name("certify_plants.py")
X0 = np.array(cp.STEADY)


def hand(problem, policy, p=(1.0,)):
    """A design made by hand: the policy's nominal run from the steady levels."""
    p = np.asarray(p, float)
    x, u, _ = rollout_law(problem, policy, p, X0, np.asarray(problem.d_nominal)[None])
    return Result(method="hand", status=Status.SUCCESS, message="made by hand",
                  objective=float(p[0]), p=p, x0=X0.copy(), u0=np.array([cp.DEMAND]),
                  t=problem.t, x=x[0], u=u[0], d=np.array(problem.d_nominal),
                  problem=ProblemSummary.from_problem(problem), policy=policy)


def steady_feedback(problem, gain):
    """u_k = DEMAND + K (x_k - steady levels): the nominal run stays at the steady state."""
    n = problem.n_steps
    return AffineSchedule(c=np.zeros((n, 1)), K=np.tile(np.reshape(gain, (1, 1, 2)), (n, 1, 1)),
                          x_e=np.tile(X0, (n, 1)), u_e=np.full((n, 1), cp.DEMAND))


def open_loop(problem):
    return OpenLoop(u=np.full((problem.n_steps, 1), cp.DEMAND))


def report_rows(sim):
    return {name: (kind, v, steps) for name, kind, v, steps in sim.report.rows}


def certify(r, problem, n=200):
    return ccd.robustness(r, n=n, problem=problem), ccd.adversarial(r, problem=problem)


def test_a_feedback_gain_that_outruns_the_rate_limit_is_detected_and_named():
    pr = cp.make(rate=0.005)  # m3/s per step; the gain moves q faster under loads inside W
    r = hand(pr, steady_feedback(pr, [-2.0, -2.0]))
    rob, adv = certify(r, pr)
    assert set(rob.failures) == {"rate q lower", "rate q upper"}
    assert rob.most_failing.startswith("rate q ")
    assert rob.kinds["rate"]["violating"] > 0 and rob.kinds["rate"]["worst"] > 0.1
    assert rob.kinds["state"]["violating"] == rob.kinds["input"]["violating"] == 0
    assert set(adv.excess) == {"rate q lower", "rate q upper"}
    assert adv.kinds["rate"]["worst"] == pytest.approx(adv.kinds["rate"]["linear_worst"])
    # the nominal run holds; a constant load inside W makes the deployed rate exceed du_max
    assert report_rows(ccd.simulate(r, integrator="rk4", problem=pr))["rate q upper"][1] <= 0
    sim = ccd.simulate(r, pr.d_nominal + 0.02, integrator="rk4", problem=pr)
    assert sim.report.violated() == ["rate q upper"]
    kind, v, steps = report_rows(sim)["rate q upper"]
    assert kind == "rate" and v > 0 and steps[0] == 1  # u_0 = u0: the first rate is 0


def test_the_law_before_its_clip_is_checked_against_the_input_bounds():
    pr = cp.make(u_ub=0.505)  # the feedback needs more than 0.005 m3/s of headroom
    r = hand(pr, steady_feedback(pr, [-2.0, -2.0]))
    rob, adv = certify(r, pr)
    assert set(rob.failures) == {"q upper"} and rob.kinds["input"]["violating"] > 0
    assert "q upper" in adv.excess and adv.rows["q upper"]["kind"] == "input"
    d = pr.d_nominal + 0.02
    sim = ccd.simulate(r, d, integrator="rk4", problem=pr)
    assert np.max(sim.u) <= 0.505  # the deployed law is clipped ...
    kind, v, _ = report_rows(sim)["q upper"]
    assert kind == "input" and v > 1e-3  # ... and the report reads the law before the clip


def test_a_path_row_violation_is_detected_and_named():
    pr = cp.make(path=cp.supply, path_names=("supply",))  # sees the current load w_k
    r = hand(pr, open_loop(pr))
    rob, adv = certify(r, pr)
    assert set(rob.failures) == {"path supply lower"}
    assert rob.kinds["path"]["violating"] > 0 and rob.most_failing == "path supply lower"
    assert set(adv.excess) == {"path supply lower"}
    row = adv.rows["path supply lower"]
    assert row["kind"] == "path" and row["worst"] == pytest.approx(row["linear"], abs=1e-12)
    # in the row's units (m3/s; its scale is the input range, 2 m3/s): at least the demand
    # up by r = 0.02 at once, before the pipe's flow moves (0.02 - 0.005); earlier loads add
    assert adv.excess["path supply lower"] == pytest.approx(2.0 * row["linear"], rel=1e-9)
    assert adv.excess["path supply lower"] >= 0.015 - 1e-12
    sim = ccd.simulate(r, pr.d_nominal + 0.02, integrator="rk4", problem=pr)
    kind, v, steps = report_rows(sim)["path supply lower"]
    assert kind == "path" and v > 0 and 0 in steps
    assert "path supply lower" in sim.report.text()


def test_a_terminal_violation_is_detected_and_named():
    pr = cp.make(terminal=lambda x, p: [x[1]],
                 terminal_rows=(Signal("h2_end", "m", 0.94, 0.96),))
    r = hand(pr, open_loop(pr))
    rob, adv = certify(r, pr)
    both = {"terminal h2_end lower", "terminal h2_end upper"}
    assert set(rob.failures) == both and rob.kinds["terminal"]["violating"] > 0
    assert rob.kinds["state"]["violating"] == 0
    assert set(adv.excess) == both and adv.kinds["terminal"]["extremes"] == 2
    assert adv.rows["terminal h2_end lower"]["worst"] == pytest.approx(
        adv.rows["terminal h2_end lower"]["linear"], abs=1e-12)
    sim = ccd.simulate(r, pr.d_nominal + 0.02, integrator="rk4", problem=pr)
    assert sim.report.violated() == ["terminal h2_end lower"]
    kind, v, steps = report_rows(sim)["terminal h2_end lower"]
    assert kind == "terminal" and v > 0 and steps == (pr.n_steps,)


def test_an_algebraic_state_is_checked_against_its_bounds():
    pr = cp.make(dynamics=cp.dynamics_dae, alg=cp.pipe,
                 algebraic=(Signal("q12", "m3/s", 0.495, 0.505, guess=0.5),))
    r = hand(pr, open_loop(pr))
    rob, adv = certify(r, pr)
    assert set(rob.failures) == {"q12 lower", "q12 upper"}
    assert rob.kinds["algebraic"]["violating"] > 0
    assert set(adv.excess) == {"q12 lower", "q12 upper"}
    assert report_rows(ccd.simulate(r, integrator="rk4", problem=pr))["q12 upper"][0] == \
        "algebraic"


def test_the_objective_is_reported_over_the_draws():
    pr = cp.make(stage_cost=lambda x, u, d, p: (x[1] - cp.STEADY[1]) ** 2)
    r = hand(pr, open_loop(pr))
    rob = ccd.robustness(r, n=100, seed=4, problem=pr)
    spread = rob.objective
    assert spread.varies and spread.nominal == pytest.approx(1.0, abs=1e-12)  # J_design = P
    # each draw's J from the cost module, independently
    w, _ = draw_uncertainty(pr, 100, 4)
    D = loads(pr, r.d[None] + w)
    x, u, _ = rollout_law(pr, r.policy, r.p, r.x0, D)
    costs = Costs(pr)
    for i in (0, 1, 57):
        Zs = costs.samples_z(x[i], u[i], D[i], r.p)
        J = 1.0 + costs.trajectory(x[i], Zs, u[i], D[i], r.p)
        assert spread.values[i] == pytest.approx(J, rel=1e-12)
    assert spread.mean == pytest.approx(np.mean(spread.values))
    assert spread.worst == np.max(spread.values) > spread.mean > spread.nominal
    assert spread.share_above == np.mean(spread.values > 1.01)
    assert 0 < spread.share_above < 1
    assert "mean" in spread.text() and rob.summary()["objective"]["varies"]
    # an OL CCD design's nominal deployed run gives back the J it was solved for
    ol = ccd.solve(pr, method="olccd")
    spread = ccd.robustness(ol, n=50, problem=pr).objective
    assert spread.nominal == pytest.approx(ol.objective, rel=1e-9)
    assert spread.mean > spread.nominal
    # without trajectory terms, J is the design's cost on every draw: said, not spread
    flat = ccd.robustness(hand(cp.make(), open_loop(cp.make())), n=20, problem=cp.make())
    assert not flat.objective.varies and flat.objective.share_above == 0.0
    assert np.all(flat.objective.values == 1.0)
    assert "on every draw" in flat.text()


@pytest.fixture(scope="module")
def pump():
    return ccd.problems.get(f"{PLANTS}:make_pump")


@pytest.fixture(scope="module")
def certified(pump):
    ol = ccd.solve(pump, method="olccd")
    r = ccd.solve(pump, method="rccd", tube="mission", horizon=5, max_evals=150, start=ol,
                  workers=1, compile=False)
    assert r.status.ok and r.stats["calibration_passed"], r.message
    return r


def test_a_certified_design_holds_its_binding_path_row_on_1000_draws(pump, certified):
    r = certified
    # the pump's rating is what limits P: the nominal run rides the path row's bound
    row = report_rows(ccd.simulate(r, integrator="rk4"))["path rating lower"]
    assert -0.02 <= row[1] <= 0
    # the calibration backed the path row off (the robust MPC linearises each step at
    # u_{k-1}, so the rating's curvature is not in its tube)
    assert r.stats["calibration"][-1]["backoff"]["path rating"][0] > 0
    rob = ccd.robustness(r, n=1000)
    assert "path rating lower" not in rob.failures and rob.kinds["path"]["violating"] == 0
    assert rob.worst_per_row["path rating lower"] <= 0
    assert rob.share_violating == 0
    adv = ccd.adversarial(r)
    assert not adv.excess and adv.kinds["path"]["worst"] <= 0



def test_certify_prints_every_kind_and_the_objective(tmp_path, capsys, certified, monkeypatch):
    path = certified.save(tmp_path / "pump.h5")
    assert main(["certify", str(path), "--draws", "200"]) == 0
    out = capsys.readouterr().out
    assert "0/200 draws" in out and "worst-case load sequences" in out
    for kind in ("state", "input", "rate", "path"):
        assert f"\n  {kind} " in out
    assert "objective: J = " in out and "on every draw" in out
    # an adversarial worst of rounding size (below the tolerance) does not fail the check
    real = ccd.adversarial
    monkeypatch.setattr(ccd, "adversarial",
                        lambda *a, **k: dataclasses.replace(real(*a, **k), worst=7e-15))
    assert main(["certify", str(path), "--draws", "20"]) == 0


def test_the_adversarial_check_on_an_executor_gives_the_same_report(certified):
    """The replays split into chunks on local worker processes (ccd.parallel): each row's
    worst is the maximum over all sequences, whichever process replayed them."""
    here = ccd.adversarial(certified)
    there = ccd.adversarial(certified, executor="local", chunk=16)
    assert there.excess == here.excess and there.worst == here.worst
    assert there.rows == here.rows
