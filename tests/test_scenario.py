"""The clairvoyant multi-scenario bound (``method="scenario"``, ccd/methods/scenario.py)."""

from __future__ import annotations

import numpy as np
import pytest

import ccd
import ccd.methods.scenario  # noqa: F401  (registers the method)
from ccd.errors import ProblemDefinitionError
from ccd.methods.scenario import ScenarioOptions, scenario_profiles

MSD = "examples/new_plant.py:make"


@pytest.fixture(scope="module")
def msd():
    return ccd.problems.get(MSD)


@pytest.fixture(scope="module")
def bound(msd):
    r = ccd.solve(msd, method="scenario")
    assert r.status is ccd.Status.SUCCESS, r.message
    return r


def test_one_scenario_is_olccd(msd):
    """With the profile alone the NLP is OL CCD's (same variables, rows and scaling)."""
    ol = ccd.solve(msd, method="olccd")
    one = ccd.solve(msd, method="scenario", vertices=False, start="midpoint")
    assert one.stats["n_scenarios"] == 1
    assert one.objective == pytest.approx(ol.objective, rel=1e-7)
    np.testing.assert_allclose(one.p, ol.p, rtol=1e-5, atol=1e-6)


def test_default_scenarios_are_the_vertices(msd, bound):
    names, profiles = scenario_profiles(msd, ScenarioOptions())
    assert len(names) == 2 ** msd.n_d + 1 == bound.stats["n_scenarios"]
    np.testing.assert_array_equal(profiles[0], msd.d_nominal)
    for D in profiles[1:]:  # the profile plus a constant vertex of W
        w = D - msd.d_nominal
        assert np.all(np.isclose(w, msd.w_lb) | np.isclose(w, msd.w_ub))
        assert np.ptp(w, axis=0).max() < 1e-12  # constant over the mission
    assert [s["name"] for s in bound.stats["scenarios"]] == names
    np.testing.assert_array_equal(bound.d, msd.d_nominal)  # the nominal scenario's run


def test_bound_above_each_scenario_alone(msd, bound):
    """Each scenario alone is a relaxation: its OL CCD optimum cannot exceed the bound."""
    names, profiles = scenario_profiles(msd, ScenarioOptions())
    pr = msd.replace(profiles={f"s{i}": D for i, D in enumerate(profiles[1:])})
    singles = [ccd.solve(pr, method="olccd", profile=name).objective
               for name in ("nominal", *(f"s{i}" for i in range(len(profiles) - 1)))]
    assert max(singles) > min(singles)  # the scenarios do differ
    assert bound.objective >= max(singles) - 1e-7 * abs(bound.objective)


def test_bound_below_a_certified_design(msd, bound):
    """A design certified for W holds every scenario, so its J cannot be below the bound."""
    cert = ccd.solve(msd, method="rccd", tube="mission", max_evals=20, workers=1,
                     start="midpoint")
    assert cert.status.ok, cert.message
    assert ccd.robustness(cert, n=100).summary()["violating"] == 0
    assert not ccd.adversarial(cert).excess
    assert bound.objective <= cert.objective
    # the bound at the certified design's own hardware lies between the two
    at = ccd.solve(msd, method="scenario", fixed=cert, start=cert)
    assert at.status.ok, at.message
    np.testing.assert_allclose(at.p, cert.p, rtol=1e-9)
    assert bound.objective - 1e-9 <= at.objective <= cert.objective + 1e-9


def test_more_scenarios_raise_the_bound(msd, bound):
    n = msd.n_steps
    switching = np.where((np.arange(n) // 5) % 2 == 0, msd.w_ub[0], msd.w_lb[0])[:, None]
    more = ccd.solve(msd, method="scenario", scenarios={"switching": switching,
                                                        "half": 0.5 * msd.w_ub})
    assert more.status.ok, more.message
    assert more.stats["n_scenarios"] == bound.stats["n_scenarios"] + 2
    assert more.objective >= bound.objective - 1e-7


def test_trajectory_terms_worst_and_nominal(msd):
    """A stage cost: the worst scenario's term bounds more than the nominal one's."""
    pr = msd.replace(stage_cost=lambda x, u, d, p: 10 * u[0] ** 2)
    nominal = ccd.solve(pr, method="scenario")
    worst = ccd.solve(pr, method="scenario", trajectory="worst")
    assert nominal.status.ok and worst.status.ok
    per = [s["trajectory"] for s in worst.stats["scenarios"]]
    design = float(pr.objective(worst.p, worst.x0))
    assert worst.objective == pytest.approx(design + max(per), rel=1e-9)
    assert nominal.objective == pytest.approx(
        float(pr.objective(nominal.p, nominal.x0)) + nominal.stats["scenarios"][0]["trajectory"])
    assert worst.objective >= nominal.objective - 1e-9


def test_dual_tank_bound_from_the_exit_flow(dual_tank, olccd_result):
    """At the paper's W the bound is OL CCD plus the fluid the upper exit flow takes: 0.2 g/s
    over 100 s (J counts the fluid mass; the uncontrollable total mass must cover it)."""
    r = ccd.solve(dual_tank, method="scenario", start=olccd_result)
    assert r.status is ccd.Status.SUCCESS, r.message
    assert r.stats["n_scenarios"] == 9
    extra = dual_tank.w_ub[2] * dual_tank.n_steps * dual_tank.dt  # kg
    assert r.objective == pytest.approx(olccd_result.objective + extra, abs=2e-4)


def test_result_round_trip(tmp_path, bound):
    path = bound.save(tmp_path / "bound.h5")
    again = ccd.load(path)
    assert again.method == "scenario" and again.objective == bound.objective
    assert again.stats["n_scenarios"] == bound.stats["n_scenarios"]
    np.testing.assert_array_equal(again.policy.u, bound.u)


@pytest.mark.parametrize(("options", "match"), [
    ({"scenarios": {"far": [1.0]}}, r"scenarios\['far'\]\[0, f_ext\] = 1 lies outside W"),
    ({"scenarios": {"bad": [[0.0, 0.0]]}}, r"scenarios\['bad'\] has shape"),
    ({"trajectory": "max"}, r"option trajectory = 'max'"),
    ({"start": "ol"}, r"option start = 'ol'"),
    ({"fixed": [1.0, 2.0]}, r"option fixed = "),
])
def test_options_are_checked(msd, options, match):
    with pytest.raises(ProblemDefinitionError, match=match):
        ccd.solve(msd, method="scenario", **options)
