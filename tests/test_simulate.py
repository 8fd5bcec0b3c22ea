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


def markdown_table(text: str) -> tuple[list[str], list[list[str]]]:
    """(header, body rows) of the first markdown table in ``text``, cells stripped."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("|")]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    assert len(cells) >= 2 and set("".join(cells[1])) <= set("-:"), text
    return cells[0], cells[2:]


def test_reproduce_end_to_end_small(tmp_path):
    import json

    from ccd.paper.reproduce import reproduce
    summary = reproduce(tmp_path, n_draws=20, max_evals=40, progress=False)
    names = {p.name for p in tmp_path.iterdir()}
    assert {"olccd.h5", "rccd.h5", "rccd_certified.h5", "table1.md", "summary.json"} <= names
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["designs"]["olccd"]["objective_kg"] == summary["designs"]["olccd"][
        "objective_kg"]
    # Table 1: our OL CCD column's J* is the paper's 2.81 kg to the table's rounding
    header, rows = markdown_table((tmp_path / "table1.md").read_text())
    assert header[:4] == ["Design variable", "Units", "Lower", "Upper"]
    assert len(header) == 4 + 3 + 2  # our three designs, then the paper's two columns
    assert header.count("OL CCD") == 1 and header.count("OL CCD (Table 1)") == 1
    assert header.count("rCCD certified") == 1
    assert all(len(r) == len(header) for r in rows)
    j_star = next(r for r in rows if r[0] == "J*")
    assert j_star[header.index("OL CCD (Table 1)")] == "2.81"
    ours = float(j_star[header.index("OL CCD")])
    assert abs(ours - 2.81) <= 0.01, ours
    assert abs(ours - summary["designs"]["olccd"]["objective_kg"]) <= 5e-5 + 1e-12  # 4 dp
    # every design gets the adversarial check; a certified design found carries its calibration
    assert set(on_disk["adversarial"]) == set(on_disk["robustness"])
    cert = on_disk["designs"]["rccd_certified"]
    if cert["status"] in ("success", "budget"):
        assert cert["calibration"]["rounds"] >= 0 and "backoff" in cert["calibration"]
