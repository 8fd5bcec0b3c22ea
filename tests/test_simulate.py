import numpy as np
import pytest

import ccd
from ccd.paper.figures import case_study_figure, robustness_figure


def test_simulate_reproduces_the_ol_design_trajectory(olccd_result):
    sim = ccd.simulate(olccd_result)  # cvodes, the design's own profile
    assert np.max(np.abs(sim.x - olccd_result.x)) < 1e-5
    assert sim.report.ok, sim.report.text()
    assert np.array_equal(sim.u, olccd_result.u)


def test_simulate_reproduces_the_rccd_design_run(rccd_small):
    sim = ccd.simulate(rccd_small, integrator="rk4")
    assert np.max(np.abs(sim.x - rccd_small.x)) < 1e-9
    assert np.max(np.abs(sim.u - rccd_small.u)) < 1e-12
    assert sim.report.ok, sim.report.text()
    cv = ccd.simulate(rccd_small)  # cvodes: the same up to the integrator tolerance
    assert np.max(np.abs(cv.x - rccd_small.x)) < 1e-4


def test_report_flags_a_violation_planted_by_an_out_of_W_profile(olccd_result):
    d = np.array(olccd_result.d)
    d[10:30, 0] += 3.0  # +3 kW during the first pulse: far outside W (+-0.4 kW)
    sim = ccd.simulate(olccd_result, d)
    assert not sim.report.ok
    assert "T_h upper" in sim.report.violated()
    row = next(r for r in sim.report.rows if r[0] == "T_h upper")
    assert row[2] > 1e-3 and min(row[3]) >= 10
    assert "VIOLATED" in sim.report.text()


def test_named_profiles_and_bad_disturbance(olccd_result):
    p1 = ccd.simulate(olccd_result, "profile1", integrator="rk4")
    assert p1.profile == "profile1"
    with pytest.raises(ccd.UnknownNameError, match="profile3"):
        ccd.simulate(olccd_result, "profile3")
    with pytest.raises(ccd.ProblemDefinitionError, match=r"shape \(3,\)"):
        ccd.simulate(olccd_result, np.zeros(3))


def test_certificate_is_reproducible_for_a_seed(olccd_result, rccd_small):
    a = ccd.robustness(olccd_result, n=40, seed=5)
    b = ccd.robustness(olccd_result, n=40, seed=5)
    c = ccd.robustness(olccd_result, n=40, seed=6)
    assert np.array_equal(a.worst_per_draw, b.worst_per_draw)
    assert not np.array_equal(a.worst_per_draw, c.worst_per_draw)
    r = ccd.robustness(rccd_small, n=40, seed=5)
    assert r.n == 40 and r.worst_per_draw.shape == (40,)
    assert 0.0 <= r.share_violating <= 1.0
    assert set(a.summary()) >= {"share_violating", "worst", "most_failing", "failures"}


def test_certificate_with_zero_uncertainty_is_the_nominal_run(olccd_result):
    quiet = ccd.problems.get("dual_tank", w_scale=0.0)
    rep = ccd.robustness(olccd_result, n=4, seed=0, problem=quiet)
    assert rep.share_violating == 0.0 and rep.worst < 1e-6


def test_figures_are_written_and_non_empty(tmp_path, olccd_result, rccd_small, dual_tank):
    runs = {"OL": [ccd.simulate(olccd_result, "profile1", integrator="rk4"),
                   ccd.simulate(olccd_result, "profile2", integrator="rk4")],
            "rCCD": [ccd.simulate(rccd_small, "profile1", integrator="rk4"),
                     ccd.simulate(rccd_small, "profile2", integrator="rk4")]}
    path = case_study_figure(tmp_path / "cs2.png", runs, dual_tank.d_nominal, dual_tank.t,
                             (45.0, 50.0), "test", ("-", ":"), ("P1", "P2"))
    assert path.stat().st_size > 20_000
    reps = {"OL": ccd.robustness(olccd_result, n=20), "rCCD": ccd.robustness(rccd_small, n=20)}
    path = robustness_figure(tmp_path / "rob.png", reps)
    assert path.stat().st_size > 10_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cs2.png", "rob.png"]


def test_reproduce_end_to_end_small(tmp_path):
    import json

    from ccd.paper.reproduce import reproduce
    summary = reproduce(tmp_path, n_draws=20, max_evals=40, progress=False)
    names = {p.name for p in tmp_path.iterdir()}
    assert {"olccd.h5", "rccd.h5", "rccd_certified.h5", "table1.md", "summary.json"} <= names
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["designs"]["olccd"]["objective_kg"] == summary["designs"]["olccd"][
        "objective_kg"]
    table = (tmp_path / "table1.md").read_text()
    assert "OL CCD (paper)" in table and "2.81" in table
    # every design gets the adversarial check; a certified design found carries its calibration
    assert set(on_disk["adversarial"]) == set(on_disk["robustness"])
    cert = on_disk["designs"]["rccd_certified"]
    if cert["status"] in ("success", "budget"):
        assert cert["calibration"]["rounds"] >= 0 and "backoff" in cert["calibration"]
