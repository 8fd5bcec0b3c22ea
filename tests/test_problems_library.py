"""The problem library beyond the paper: quarter_car, cooling_loop, quadruple_tank.

Per problem, with small budgets: construction and its physics, OL CCD's status, a short rCCD
from a design known to be robustly feasible, a short certificate; and a tiny study.
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import ccd
from ccd.model.plant import Discretisation, SampledPlant, one_step_map
from ccd.problems import cooling_loop, quadruple_tank, quarter_car

# designs (p, x0, u0) robustly feasible with the mission tube (found by certified runs; the
# pump ratings of the quadruple tank rounded up); the library's settings for each problem
FEASIBLE = {
    "quarter_car": ([20000.0, 2700.0], [0.0, 0.0, 0.0, 0.0], [300.0]),
    "cooling_loop": ([80.0, 20000.0, 55.0], [30.0, 30.0], [0.6]),
    "quadruple_tank": ([0.88841, 0.89634, 0.15882, 0.17808, 0.02126, 0.02017, 4.6, 4.75],
                       [1.06, 1.1119, 19.8391, 19.9956], [2.12532, 2.07954]),
}
SETTINGS = {"quarter_car": {}, "cooling_loop": {"substeps": 4},
            "quadruple_tank": {"linearization": "trajectory"}}
NAMES = tuple(FEASIBLE)


def _z(name):
    return np.concatenate([np.asarray(v, float) for v in FEASIBLE[name]])


@pytest.fixture(scope="module", params=NAMES)
def name(request):
    return request.param


@pytest.fixture(scope="module")
def problem(name):
    return ccd.problems.get(name)


def test_registered_and_described(name, problem):
    assert name in ccd.problems.names()
    assert problem.name == name and problem.source == name
    assert ccd.problems.describe(name)
    assert all(s.unit for g in ("states", "inputs", "disturbances", "params")
               for s in problem._group(g))
    assert 50 <= problem.n_steps <= 150  # a mission small enough for tests and studies


def test_olccd_solves(name, problem):
    opts = {k: v for k, v in SETTINGS[name].items() if k == "substeps"}
    ol = ccd.solve(problem, method="olccd", **opts)
    assert ol.status is ccd.Status.SUCCESS, ol.message
    assert ol.stats["t_total_s"] < 30
    if problem.has_trajectory_cost:  # J = hardware + trajectory terms, both counted
        assert ol.objective > float(problem.objective(ol.p, ol.x0))


def test_short_rccd_and_certificate(name, problem):
    """A few evaluations from a robustly feasible design, then a short certificate."""
    r = ccd.solve(problem, method="rccd", start=_z(name), tube="mission", max_evals=8,
                  workers=1, calibrate=0, **SETTINGS[name])
    assert r.status.ok, r.message
    assert r.objective <= ccd.solve(problem, method="rccd", start=_z(name), max_evals=1,
                                    workers=1, tube="mission", calibrate=0,
                                    **SETTINGS[name]).objective + 1e-12
    rep = ccd.robustness(r, n=40, seed=1, problem=problem)
    assert rep.n == 40
    assert "path" in rep.kinds  # every problem here has path rows, and they are certified
    if problem.n_z:
        assert "algebraic" in rep.kinds
    assert rep.summary()["violating"] == 0, rep.text()


# ---------------------------------------------------------------------- quarter car
def test_quarter_car_physics():
    pr = quarter_car.make()
    x = np.array([0.002, 0.1, -0.01, 0.3])
    p = np.array([20e3, 1500.0])
    f = np.array(ca.vertcat(*quarter_car.dynamics(x, [250.0], [0.2], p))).ravel()
    # momentum: the spring, damper and actuator forces are internal; only the tire acts
    assert quarter_car.M_S * f[3] + quarter_car.M_U * f[1] == pytest.approx(
        -quarter_car.K_T * x[0])
    a_s = float(quarter_car.sprung_acceleration(x, [250.0], p))
    assert a_s == pytest.approx(f[3])
    # the hump: its road velocity integrates to the height over the hump, and back to 0
    t = np.linspace(0, 1, 20001)
    v = quarter_car.hump(t, 0.05, 0.0762, 3.66, 10.0)
    z = np.cumsum(v) * (t[1] - t[0])
    assert z.max() == pytest.approx(0.0762, rel=1e-3) and abs(z[-1]) < 1e-4
    assert pr.names("inputs") == ("F",) and pr.has_trajectory_cost


# ---------------------------------------------------------------------- cooling loop
def test_cooling_loop_is_a_dae_with_regular_algebraic_block():
    pr = cooling_loop.make()
    assert pr.n_z == 4 and pr.names("algebraic") == ("q_1", "q_2", "dp", "T_mix")
    plant = SampledPlant(pr, Discretisation(substeps=4))
    x, u, d, p = np.array([40.0, 32.0]), np.array([0.8]), np.array([6.0]), \
        np.array([150.0, 5000.0, 40.0])
    z, res = (np.array(v).ravel() for v in plant.Z(x, u, d, p))
    assert res[0] < 1e-9
    q1, q2, dp, t_mix = z
    # no closed form, but every equation holds: pump curve, both branches, mixing
    assert dp == pytest.approx(p[0] * u[0] ** 2 - cooling_loop.K_PUMP * (q1 + q2) ** 2)
    assert dp == pytest.approx(cooling_loop.K_T1 * q1 ** 2 + cooling_loop.K_L1 * q1)
    assert dp == pytest.approx(p[1] * q2 ** 2 + cooling_loop.K_L2 * q2)
    assert (q1 + q2) * t_mix == pytest.approx(q1 * x[0] + q2 * x[1]
                                              + cooling_loop.Q_2 / cooling_loop.C_P)
    # dg/dz is regular there (the Problem checks it at its own check point too)
    zs = ca.SX.sym("z", 4)
    J = ca.Function("J", [zs], [ca.jacobian(ca.vertcat(*cooling_loop.residuals(
        x, zs, u, d, p)), zs)])
    assert abs(np.linalg.det(np.array(J(z)))) > 1e-6
    # the RK4 map (z solved per stage) agrees with IDAS over a sample
    rk4 = one_step_map(pr, Discretisation(substeps=4))
    idas = one_step_map(pr, Discretisation(method="idas"))
    np.testing.assert_allclose(np.array(rk4(x, u, d, p)).ravel(),
                               np.array(idas(x, u, d, p)).ravel(), atol=1e-4)
    # the path rows read the algebraic flows
    assert pr.path_names == ("plate_flow", "avionics_outlet")


# ---------------------------------------------------------------------- quadruple tank
def _johansson(gamma, v, levels):
    """dh/dt at one of Johansson's operating points with Table I's outlets (cm/s)."""
    p = [*gamma, *quadruple_tank.A_OUT, 10.0, 10.0]
    return np.array(ca.vertcat(*quadruple_tank.dynamics(levels, v, [0, 0, 0, 0], p))).ravel()


def test_quadruple_tank_reproduces_johanssons_operating_points():
    """Table II's operating points are steady states of Eq. (1) with Table I's values (to the
    rounding of the printed levels)."""
    minus = _johansson((0.70, 0.60), (3.0, 3.0), (12.4, 12.7, 1.8, 1.4))
    assert np.max(np.abs(minus) * 28.0) < 0.3  # cm^3/s of imbalance, against 11 cm^3/s flows
    # P+ used k = (3.14, 3.29): rescale the voltages so that k v matches
    plus = _johansson((0.43, 0.34), (3.15 * 3.14 / quadruple_tank.K_1,
                                     3.15 * 3.29 / quadruple_tank.K_2), (12.6, 13.0, 4.8, 4.9))
    assert np.max(np.abs(plus) * 28.0) < 0.3


@pytest.mark.parametrize(("gamma", "rhp"), [((0.70, 0.60), False), ((0.43, 0.34), True)])
def test_quadruple_tank_zero_moves_with_the_valve_splits(gamma, rhp):
    """gamma_1 + gamma_2 < 1 puts a transmission zero in the right half-plane (Section III)."""
    xs, us = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    p = [*gamma, *quadruple_tank.A_OUT, 10.0, 10.0]
    f = ca.vertcat(*quadruple_tank.dynamics(xs, us, [0, 0, 0, 0], p))
    y = ca.vertcat(*[quadruple_tank._out(quadruple_tank.A_OUT[i], xs[i]) for i in (0, 1)])
    jac = ca.Function("linear", [xs, us], [ca.jacobian(f, xs), ca.jacobian(f, us),
                                         ca.jacobian(y, xs)])
    A, B, C = (np.array(m) for m in jac([12.5, 12.8, 3.0, 3.0], [3.0, 3.0]))
    M = np.block([[A, B], [C, np.zeros((2, 2))]])
    N = np.block([[np.eye(4), np.zeros((4, 2))], [np.zeros((2, 6))]])
    zeros = scipy.linalg.eigvals(M, N)
    zeros = zeros[np.isfinite(zeros)]
    assert zeros.size == 2
    assert bool(np.max(zeros.real) > 0) is rhp


def test_quadruple_tank_trajectory_linearisation_holds_where_step_does_not():
    pr = ccd.problems.get("quadruple_tank")
    from ccd.methods import make_options
    from ccd.methods.evaluation import Evaluator
    z = _z("quadruple_tank")
    out = {lin: Evaluator(pr, make_options("rccd", linearization=lin)).evaluate(z)
           for lin in ("step", "trajectory")}
    assert out["trajectory"].feasible, out["trajectory"].reason
    assert not out["step"].feasible and "q1_low" in out["step"].reason


# ---------------------------------------------------------------------- study
def test_tiny_study(tmp_path, capsys):
    """Every stage of ``ccd.study`` on the quarter car, then ``ccd study --reuse``."""
    from ccd.study import study
    out = tmp_path / "qc"
    summary = study("quarter_car", out, draws=30, max_evals=8, calibrate_evals=4, workers=1,
                    progress=False, settings={"rccd": {"start": _z("quarter_car")}})
    assert summary["complete"]
    for f in ("olccd.h5", "rccd.h5", "rccd_certified.h5", "scenario.h5", "summary.json",
              "table.md", "designs.png", "robustness.png"):
        assert (out / f).exists(), f
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["bound"]["n_scenarios"] == 3
    assert set(on_disk["designs"]) == {"olccd", "rccd", "rccd_certified"}
    cert = on_disk["designs"]["rccd_certified"]
    assert cert["objective"] >= on_disk["bound"]["objective"]
    assert on_disk["robustness"]["rccd_certified"]["violating"] == 0
    assert on_disk["adversarial"]["rccd_certified"]["passed"]
    table = (out / "table.md").read_text()
    assert "over the scenario bound" in table and "rCCD certified" in table
    from ccd.cli import main
    assert main(["-q", "study", "quarter_car", "--out", str(out), "--draws", "20",
                 "--reuse", "--no-hardware-bounds"]) == 0
    printed = capsys.readouterr().out
    assert "Study of `quarter_car`" in printed and "wrote" in printed
    again = json.loads((out / "summary.json").read_text())
    assert set(again["reused"]) >= {"olccd", "rccd", "rccd_certified", "scenario"}
    assert again["robustness"]["rccd_certified"]["n"] == 20
