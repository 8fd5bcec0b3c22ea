"""Defects met while trying plants no one here wrote (issue: architecture), each with a test."""

import runpy
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ccd
from ccd.control.rmpc import RMPCOptions, RobustMPC
from ccd.model.plant import Linearization

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def msd():
    runpy.run_path(str(ROOT / "examples" / "new_plant.py"), run_name="example")
    return ccd.problems.get("msd")


def test_a_fixed_initial_state_leaves_the_search(msd):
    """init_lb == init_ub made NOMAD refuse its bounds and the process segfault."""
    r = ccd.solve(msd, method="rccd", start="midpoint", max_evals=16, workers=1)
    assert r.stats["free_variables"] == msd.n_p + msd.n_u  # q0, v0 fixed
    assert np.array_equal(r.x0, np.zeros(2))


def test_mission_tube_with_a_single_input_diagnoses_an_infeasible_step(msd):
    """The diagnosis raised a matmul ValueError with one input (and NOMAD segfaulted)."""
    big = msd.replace(w_lb=-40 * np.ones(1), w_ub=40 * np.ones(1))
    mpc = RobustMPC(big, RMPCOptions(tube="mission", horizon=5))
    p, x, u = np.array([10.0, 1.0]), np.zeros(2), np.zeros(1)
    state = mpc.initial_state(x, u, p)
    for k in range(big.n_steps):
        out, state = mpc.step(k, x, u, big.d_nominal[k:k + 5], p, state)
        if not out.feasible:
            break
        x = np.array(mpc.plant.F(x, out.u, big.d_nominal[k], p)).ravel()
        u = out.u
    assert not out.feasible
    assert "W is too large" in out.reason or "rows in conflict" in out.reason


def test_an_excess_below_the_tolerance_spends_no_back_off_round(monkeypatch, msd):
    """A back-off round was once spent on an excess of 1e-18 (rounding, in the state's units)."""
    import ccd.analysis.adversarial as adv
    real = adv.adversarial
    seen = []

    def rounding(result, problem=None, integrator="rk4", tol=adv.EXCESS_TOL):
        rep = real(result, problem, integrator, tol)
        seen.append(rep)
        return adv.AdversarialReport(rep.n_sequences, 1e-18, rep.linear_worst, {})
    monkeypatch.setattr(adv, "adversarial", rounding)
    r = ccd.solve(msd, method="rccd", tube="mission", start="midpoint", max_evals=24,
                  workers=1)
    assert len(seen) == 1 and r.stats["calibration_passed"]
    assert len(r.stats["calibration"]) == 1  # round 0 only


def test_the_adversarial_tolerance_filters_rounding_only(msd):
    r = ccd.solve(msd, method="rccd", tube="mission", start="midpoint", max_evals=24,
                  workers=1, calibrate=0)
    everything = ccd.adversarial(r, tol=-np.inf)
    assert set(everything.excess) == set(everything.rows)  # every bounded row, all kinds
    assert {k for k, v in everything.rows.items() if v["kind"] == "state"} == {
        f"{s.name} {side}" for s in msd.states for side in ("lower", "upper")}
    assert ccd.adversarial(r).excess == {k: v for k, v in everything.excess.items()
                                          if v > 1e-9 * 0.1}  # q's range is 0.1 m


def _lin(A, B):
    n, m = B.shape
    return Linearization(A=A, B=B, E=np.zeros((n, 1)), g=np.zeros(n), h=np.zeros(0),
                         Hx=np.zeros((0, n)), Hu=np.zeros((0, m)), Hd=np.zeros((0, 1)))


def test_a_zero_lqr_weight_removes_feedback_only_where_nothing_weighted_depends_on_it(msd):
    """lqr_q = 0 on a state: the LQR still feeds it back when it drives weighted states (the
    future cost of its deviation), and not when nothing weighted depends on it."""
    mpc = RobustMPC(msd, RMPCOptions(lqr_q={"v": 0.0}))
    B = np.array([[0.0], [0.1]])
    coupled = np.array([[1.0, 0.1], [-0.1, 0.95]])   # q' = q + 0.1 v: v drives q
    alone = np.array([[0.9, 0.0], [0.0, 0.95]])      # q and v do not interact
    B_alone = np.array([[0.1], [0.1]])
    K_coupled = mpc.gain(_lin(coupled, B))[0]
    assert abs(K_coupled[0, 1]) > 1e-3
    K_alone = mpc.gain(_lin(alone, B_alone))[0]
    assert abs(K_alone[0, 1]) < 1e-12 and abs(K_alone[0, 0]) > 1e-3


def test_warnings_point_at_the_callers_line(msd):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = ccd.solve(msd, method="rccd", max_evals=8, workers=1)  # from OL CCD: infeasible
    assert not r.status.ok
    mine = [w for w in caught if "rccd" in str(w.message)]
    assert mine and all(w.filename == __file__ for w in mine), [w.filename for w in caught]


def test_a_broken_method_import_is_not_an_unknown_method(monkeypatch):
    import ccd.methods as methods
    monkeypatch.delitem(methods._METHODS, "rccd")
    monkeypatch.setitem(sys.modules, "ccd.methods.rccd", None)  # the import fails
    with pytest.raises(ImportError):
        ccd.method_names()


def test_registering_a_method_name_twice_is_an_error():
    from ccd.methods import register_method
    from ccd.methods.olccd import OLCCDOptions
    with pytest.raises(ccd.ProblemDefinitionError, match="'olccd' is already registered"):
        register_method("olccd", lambda problem, options: None, OLCCDOptions)


def test_an_evaluation_that_raises_is_an_infeasible_point_counted_once(msd, monkeypatch):
    from ccd.methods.evaluation import Evaluator
    real = Evaluator.evaluate

    def flaky(self, z, record=False):
        if not record and z[0] > 25.0:  # some points raise
            raise FloatingPointError("synthetic failure")
        return real(self, z, record)
    monkeypatch.setattr(Evaluator, "evaluate", flaky)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = ccd.solve(msd, method="rccd", start="midpoint", max_evals=40, workers=1)
    errors = r.stats["evaluation_errors"]
    assert errors > 0 and f"{errors} of" in r.message and "FloatingPointError" in r.message
    assert sum("raised an exception" in str(w.message) for w in caught) == 1
