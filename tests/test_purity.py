"""Evaluations are pure: a design's evaluation depends on its decision vector alone, bitwise,
whatever was evaluated before it and in whichever process (issue: architecture)."""

import multiprocessing as mp

import numpy as np
import pytest

import ccd
from ccd.methods.evaluation import Evaluator
from ccd.methods.rccd import RCCDOptions
from tests.strategies import assert_same_design

Z = np.array([5.0, 5.0, 26.967, 5.0, 0.37, 0.1, 49.514, 42.409, 32.782, 0.02688, 0.25878])


def _others(z, n=3):
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        w = z.copy()
        w[6:9] += rng.uniform(-1.0, 1.0, 3)    # initial temperatures
        w[9:] *= rng.uniform(0.8, 1.2, 2)      # initial input
        out.append(w)
    return out


def _fingerprint(ev):
    return (ev.objective, ev.violation, ev.k_fail, ev.x.tobytes(), ev.u.tobytes(),
            ev.schedule.c.tobytes(), ev.schedule.K.tobytes(), ev.schedule.x_e.tobytes())


def _in_child(args):
    options, z = args
    ev = Evaluator(ccd.problems.get("dual_tank"), options).evaluate(z, record=True)
    return _fingerprint(ev)


@pytest.mark.parametrize("tube", ["horizon", "mission"])
def test_an_evaluation_is_bitwise_the_same_after_any_other_evaluations(dual_tank, tube):
    options = RCCDOptions.of(tube=tube)
    evaluator = Evaluator(dual_tank, options)
    first = evaluator.evaluate(Z, record=True)
    assert first.feasible or tube == "mission"
    for other in _others(Z):
        evaluator.evaluate(other)
        evaluator.evaluate(other, record=True)
    again = evaluator.evaluate(Z, record=True)
    if first.x is None:
        assert (again.violation, again.k_fail, again.reason) == (
            first.violation, first.k_fail, first.reason)
        return
    assert _fingerprint(again) == _fingerprint(first)
    # and in another process, with an evaluator of its own
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    with ctx.Pool(1) as pool:
        assert pool.map(_in_child, [(options, Z)])[0] == _fingerprint(first)


def test_one_worker_and_two_give_bitwise_the_same_result(dual_tank, olccd_result):
    runs = [ccd.solve(dual_tank, method="rccd", max_evals=40, workers=w, seed=3,
                      start=olccd_result) for w in (1, 2)]
    a, b = runs
    assert_same_design(a, b)
    # the same improvements at the same evaluations (only the seconds differ)
    assert [(t[0], t[2]) for t in a.stats["trace"]] == [(t[0], t[2]) for t in b.stats["trace"]]
