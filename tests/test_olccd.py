"""OL CCD against Table 1's OL column (Nash, Pangborn, Jain): M_sys* = 2.81 kg, C_c = C_h =
5.0 kJ/K, M_r0 = 0.10 kg; tolerance 0.01 kg on M_sys (the table's rounding)."""

import numpy as np

import ccd
from ccd.model.plant import one_step_map, rollout


def test_table1_ol_column(olccd_result):
    r = olccd_result
    assert r.status is ccd.Status.SUCCESS, r.message
    assert abs(r.objective - 2.81) <= 0.01
    assert abs(r.design["C_c"] - 5.0) < 1e-3 and abs(r.design["C_h"] - 5.0) < 1e-3
    assert abs(r.initial_state["M_r"] - 0.10) < 1e-3
    # objective is the paper's M_sys formula evaluated on the design
    c_p = r.problem.constants["c_p"]
    m_sys = (r.design["C_c"] + r.design["C_h"]) / c_p + r.x0[0] + r.x0[1]
    assert abs(m_sys - r.objective) < 1e-12


def test_cvodes_resimulation_stays_inside_bounds(dual_tank, olccd_result):
    r = olccd_result
    X = rollout(one_step_map(dual_tank, "cvodes"), r.x0, r.u, r.d, r.p)
    rng = dual_tank.ub("states") - dual_tank.lb("states")
    viol = np.maximum(X - dual_tank.ub("states"), dual_tank.lb("states") - X) / rng
    assert viol.max() < 1e-6
    # inputs, rates and path constraint
    u_lb, u_ub = dual_tank.lb("inputs"), dual_tank.ub("inputs")
    assert np.all(r.u >= u_lb - 1e-9) and np.all(r.u <= u_ub + 1e-9)
    du = np.diff(np.vstack([r.u0, r.u]), axis=0)
    assert np.all(np.abs(du) <= dual_tank.du_max * (1 + 1e-7))
    assert np.all(r.u.sum(axis=1) - r.d[:, 2] >= -1e-9)
    # the stored trajectory is the simulated one
    assert np.max(np.abs(X - r.x)) < 1e-5


def test_olccd_is_reproducible(dual_tank, olccd_result):
    again = ccd.solve(dual_tank, method="olccd")
    assert abs(again.objective - olccd_result.objective) < 1e-9
