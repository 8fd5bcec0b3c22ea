"""Adversarial check (the linear tube's worst-case loads on the nonlinear plant) and the
back-off calibration of rCCD (issue: certified rCCD)."""

from types import SimpleNamespace

import numpy as np
import pytest

import ccd
from ccd.analysis.adversarial import EXCESS_TOL, adversarial, tube_generators
from ccd.errors import ProblemDefinitionError
from ccd.methods.evaluation import Evaluator
from ccd.methods.rccd import RCCDOptions
from tests.test_rmpc import linear_problem


def design(problem, options, z):
    ev = Evaluator(problem, options).evaluate(np.asarray(z, float), record=True)
    assert ev.feasible, ev.reason
    p, x0, u0 = np.split(np.asarray(z, float), [problem.n_p, problem.n_p + problem.n_x])
    return SimpleNamespace(p=p, x0=x0, u0=u0, x=ev.x, u=ev.u, d=problem.d_nominal,
                           policy=ev.schedule, schedule=ev.schedule)


def test_on_a_linear_plant_the_sequences_reach_the_tube_exactly():
    # every row kind: states, inputs, rates, a path row that reads the current load, and a
    # terminal row
    pr = linear_problem(11, 3, 2, 2, 0.03).replace(
        path=lambda x, u, d, p: [0.6 + x[0] - 0.5 * u[1] + 0.4 * d[0]], path_names=("flow",),
        terminal=lambda x, p: [x[1] + 0.5 * x[2]],
        terminal_rows=(ccd.Signal("end", "-", -0.3, 0.3),))
    r = design(pr, RCCDOptions.of(horizon=3, tube="mission", compile=False),
               np.zeros(pr.n_p + pr.n_x + pr.n_u) + np.r_[0.5, 0, 0, 0, 0, 0])
    rep = adversarial(r, problem=pr)
    assert rep.kinds["state"]["extremes"] == 2 * pr.n_x * pr.n_steps
    assert set(rep.kinds) == {"state", "input", "rate", "path", "terminal"}
    assert rep.n_sequences <= sum(v["extremes"] for v in rep.kinds.values())
    # nonlinear = linear here: the replayed extremes are the tube's, row by row, and the tube
    # holds
    assert len(rep.rows) == 2 * (pr.n_x + 2 * pr.n_u) + 1 + 2
    for key, row in rep.rows.items():
        assert abs(row["worst"] - row["linear"]) < 1e-9, key
    assert abs(rep.worst - rep.linear_worst) < 1e-9
    assert rep.linear_worst <= 1e-9
    assert rep.excess == {}


def test_tube_generators_give_the_deployed_linear_deviation():
    pr = linear_problem(4, 2, 1, 1, 0.05)
    r = design(pr, RCCDOptions.of(horizon=2, tube="mission", compile=False),
               np.r_[0.5, 0.0, 0.0, 0.0])
    G = tube_generators(pr, r)
    rng = np.random.default_rng(1)
    w = rng.uniform(pr.w_lb, pr.w_ub, size=(pr.n_steps, pr.n_d))
    from ccd.analysis.robustness import rollout_many
    x, _ = rollout_many(pr, r, (pr.d_nominal + w)[None])
    r_w = 0.5 * (pr.w_ub - pr.w_lb)
    for k in range(1, pr.n_steps + 1):
        e = G[k] @ (w[:k] / r_w).ravel()
        assert np.allclose(x[0, k] - r.x[k], e, atol=1e-12)


def test_dual_tank_paper_design_fails_where_its_horizon_tube_stops(rccd_small):
    rep = adversarial(rccd_small)
    assert rep.kinds["state"]["extremes"] == 2 * 5 * 100
    assert rep.linear_worst > 0 and rep.worst > 0  # robust over the horizon only
    assert all(k.rsplit(" ", 1)[1] in ("lower", "upper") for k in rep.excess)


@pytest.mark.parametrize("field, value", [("calibrate", -1), ("calibrate", 1.5),
                                          ("calibrate_evals", 0), ("calibrate_safety", 0.5)])
def test_calibration_options_are_checked(field, value):
    with pytest.raises(ProblemDefinitionError, match=field):
        RCCDOptions.of(**{field: value})


def test_backoff_is_checked(dual_tank):
    with pytest.raises(ProblemDefinitionError, match="backoff"):
        RCCDOptions.of(backoff={"T_h": -1.0})
    with pytest.raises(ccd.UnknownNameError, match="T_hh"):
        Evaluator(dual_tank, RCCDOptions.of(backoff={"T_hh": 0.1}))


# the reproduction's earlier certified design (25x temperature weights): its linear tube
# holds, but the nonlinear plant leaves T_h's upper bound at the tube's extremes
EARLIER = np.array([5.0, 5.0, 27.006115, 4.6606556, 0.38514831, 0.1, 49.725073, 35.698255,
                    26.609955, 0.023583823, 0.16630236])


def test_calibration_backs_off_by_the_measured_excess_until_the_check_passes(dual_tank):
    z = EARLIER
    # two rounds: the first backs off T_h, M_r and the input m_f (whose law, before its clip,
    # leaves m_f >= 0 by 7e-6 kg/s at a tube extreme); the second adds 6e-7 kg/s to m_f's
    r = ccd.solve(dual_tank, method="rccd", tube="mission", lqr_r={"m_f": 100.0},
                  lqr_q={"T_c": 25.0, "T_r": 25.0}, start=z, max_evals=16, calibrate=2,
                  calibrate_evals=24, frame=0.01, workers=2)
    first, second = r.stats["calibration"][0], r.stats["calibration"][1]
    last = r.stats["calibration"][-1]
    assert first["backoff"] == {}
    excess = first["adversarial"]["excess"]
    assert excess.get("T_h upper", 0) > 0.01  # K: tens of millikelvin of linearisation error
    assert "m_f lower" in excess  # an input row, in kg/s
    for key, value in excess.items():
        name, side = key.rsplit(" ", 1)
        assert second["backoff"][name][0 if side == "lower" else 1] == pytest.approx(
            1.25 * value)
    # passed: nothing above the rounding tolerance (a rate riding its limit is +9e-17)
    assert r.stats["calibration_passed"] and last["adversarial"]["worst"] <= EXCESS_TOL
    assert last["adversarial"]["kinds"]["state"]["worst"] <= 0
    assert adversarial(r).worst == pytest.approx(last["adversarial"]["worst"])
    assert ccd.robustness(r, n=200, seed=3).worst <= 1e-3


def test_a_calibration_that_cannot_hold_says_so_and_keeps_the_last_design(dual_tank, caplog):
    # a safety factor so large that the back-off empties T_h's band: the re-solve finds nothing
    with pytest.warns(RuntimeWarning, match="adversarial check still fails"):
        r = ccd.solve(dual_tank, method="rccd", tube="mission", lqr_r={"m_f": 100.0},
                      lqr_q={"T_c": 25.0, "T_r": 25.0}, start=EARLIER, max_evals=8,
                      calibrate=2, calibrate_evals=8, calibrate_safety=1e4, frame=0.01,
                      workers=1)
    cal = r.stats["calibration"]
    assert len(cal) == 1 and cal[0]["next"].startswith("re-solve failed")
    assert not r.stats["calibration_passed"]
    assert "adversarial check still fails" in r.message
    assert r.schedule is not None and r.status.ok  # the design of round 0, whole
    assert r.stats["evaluations_total"] >= 16
    assert any("still fails" in rec.getMessage() for rec in caplog.records)
    assert "with the back-off is too large" in cal[0]["next"]


def test_ctrl_c_during_a_back_off_round_keeps_that_rounds_design(dual_tank, monkeypatch):
    import dataclasses

    import ccd.methods.rccd as rccd
    real = rccd._search
    calls = []

    def search(problem, options, label="rccd"):
        r = real(problem, dataclasses.replace(
            options, search=dataclasses.replace(options.search, max_evals=8)))
        calls.append(options.controller.backoff)
        if len(calls) == 1:
            return r
        return dataclasses.replace(r, status=ccd.Status.INTERRUPTED)  # Ctrl-C in round 1
    monkeypatch.setattr(rccd, "_search", search)
    with pytest.warns(RuntimeWarning, match="interrupted in back-off round 1"):
        r = ccd.solve(dual_tank, method="rccd", tube="mission", lqr_r={"m_f": 100.0},
                      lqr_q={"T_c": 25.0, "T_r": 25.0}, start=EARLIER, calibrate=3,
                      frame=0.01, workers=1)
    assert len(calls) == 2 and calls[0] is None and calls[1]["T_h"][1] > 0
    cal = r.stats["calibration"]
    assert [c["round"] for c in cal] == [0, 1] and cal[1]["adversarial"] is None
    assert r.status is ccd.Status.INTERRUPTED and not r.stats["calibration_passed"]
