"""The three extension points, each exercised by adding a part in a few lines (issue:
architecture for extension): an inner controller, an outer search, a user plant file."""

import runpy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import ccd
from ccd.control.rmpc import RMPCOptions, RobustMPC
from ccd.model.plant import SampledPlant
from ccd.search import SearchOptions, SearchOutcome

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def msd():
    runpy.run_path(str(ROOT / "examples" / "new_plant.py"), run_name="example")
    return ccd.problems.get("msd")


# ---- an inner controller: the nominal MPC (no tightening), reusing the robust MPC's pieces
@dataclass(frozen=True)
class NominalOptions(RMPCOptions):
    """The robust MPC's options; W is ignored."""


def nominal_mpc(problem, options, plant):
    quiet = problem.replace(w_lb=0 * problem.w_lb, w_ub=0 * problem.w_ub)
    return RobustMPC(quiet, options, SampledPlant(quiet, plant.discretisation))


ccd.register_controller("nominal_mpc", nominal_mpc, NominalOptions, replace=True)


# ---- an outer search: random points in the box, in blocks of 8
@dataclass(frozen=True)
class RandomOptions(SearchOptions):
    """max_evals and seed only."""


class RandomSearch:
    def __init__(self, options):
        self.options = options

    def minimize(self, evaluate_block, start, lb, ub, budget, seed, **kind):
        rng = np.random.default_rng(seed)
        points = [start] + [rng.uniform(lb, ub) for _ in range(budget - 1)]
        for i in range(0, budget, 8):
            if evaluate_block(points[i:i + 8]) is None:
                return SearchOutcome("stopped by the method", False)
        return SearchOutcome("budget spent", False)


ccd.register_search("random", RandomSearch, RandomOptions, replace=True)


def test_a_new_controller_runs_through_rccd_and_is_certified(msd):
    nominal = ccd.solve(msd, method="rccd", controller="nominal_mpc", start="midpoint",
                        max_evals=60, workers=1)
    robust = ccd.solve(msd, method="rccd", tube="mission", start="midpoint", max_evals=60,
                       workers=1)
    assert nominal.status.ok and robust.status.ok, (nominal.message, robust.message)
    assert nominal.stats["options"]["controller"]["kind"] == "nominal_mpc"
    # its design run holds the bounds (it is feasible) but it budgets no uncertainty: deployed
    # under loads inside W it leaves them, where the mission-tube design does not
    assert nominal.objective <= robust.objective
    certificate = {key: ccd.robustness(r, n=100, seed=0) for key, r in
                   (("nominal", nominal), ("robust", robust))}
    assert certificate["nominal"].share_violating > 0.1
    assert certificate["robust"].share_violating == 0
    assert ccd.adversarial(nominal).excess and not ccd.adversarial(robust).excess


def test_a_new_search_runs_through_rccd(msd):
    r = ccd.solve(msd, method="rccd", search="random", max_evals=24, seed=5, start="midpoint",
                  workers=1)
    assert r.stats["evaluations"] == 24 and r.stats["options"]["search"]["kind"] == "random"
    assert r.status is ccd.Status.BUDGET and r.message.startswith("search stopped")
    # the result is the best feasible point the search proposed: the trace ends at it
    assert r.stats["trace"][-1][2] == pytest.approx(
        msd.design_objective(r.p, r.x0).__float__())
    again = ccd.solve(msd, method="rccd", search={"kind": "random", "seed": 5},
                      max_evals=24, start="midpoint", workers=2)
    assert np.array_equal(again.p, r.p) and again.objective == r.objective


def test_search_and_controller_names_are_checked(msd):
    with pytest.raises(ccd.UnknownNameError, match="Did you mean 'random'"):
        ccd.solve(msd, method="rccd", search="randon")
    with pytest.raises(ccd.UnknownNameError, match="inner controller 'rmcp'.*'rmpc'"):
        ccd.solve(msd, method="rccd", controller="rmcp")
    with pytest.raises(ccd.ProblemDefinitionError, match="already registered"):
        ccd.register_search("random", RandomSearch, SearchOptions)
