"""A plain one-Opti OL CCD script of the dual tank: the baseline ``ccd.solve(..., "olccd")``
is measured against (bench/run.py, section ``olccd_naive``).

States at every node, the same RK4 one-step map (ccd.model.plant.one_step_map), the same
bounds, rate limits, path row and objective (with the tie-break), IPOPT's defaults but for
silence. Written as a user would write it by hand; no scaling, no threads.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

import ccd
from ccd.model.plant import one_step_map


def solve(problem=None, mapped: bool = True) -> dict:
    """Build and solve; return the objective, IPOPT's status and the design.

    ``mapped``: the continuity rows through ``F.map(n)`` (one call node), else one call of F
    per interval (the loop most hand-written scripts have).
    """
    pr = problem or ccd.problems.get("dual_tank")
    n = pr.n_steps
    F = one_step_map(pr)
    opti = ca.Opti()
    X = opti.variable(pr.n_x, n + 1)
    U = opti.variable(pr.n_u, n)
    u0 = opti.variable(pr.n_u)
    P = opti.variable(pr.n_p)
    D = pr.d_nominal.T
    if mapped:
        opti.subject_to(X[:, 1:] == F.map(n)(X[:, :-1], U, D, ca.repmat(P, 1, n)))
        opti.subject_to(U[0, :] + U[1, :] - D[2:3, :] >= 0)  # the path row, m_f + m_r >= m_e
    else:
        for k in range(n):
            opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k], D[:, k], P))
            opti.subject_to(U[0, k] + U[1, k] - D[2, k] >= 0)
    opti.subject_to(opti.bounded(pr.x0_lb, X[:, 0], pr.x0_ub))
    opti.subject_to(opti.bounded(np.tile(pr.lb("states")[:, None], (1, n)), X[:, 1:],
                                 np.tile(pr.ub("states")[:, None], (1, n))))
    u_lb, u_ub = pr.lb("inputs")[:, None], pr.ub("inputs")[:, None]
    opti.subject_to(opti.bounded(np.tile(u_lb, (1, n)), U, np.tile(u_ub, (1, n))))
    opti.subject_to(opti.bounded(u_lb[:, 0], u0, u_ub[:, 0]))
    opti.subject_to(opti.bounded(pr.lb("params"), P, pr.ub("params")))
    dU = ca.horzcat(U[:, 0] - u0, U[:, 1:] - U[:, :-1])
    du = pr.du_max[:, None]
    opti.subject_to(opti.bounded(-np.tile(du, (1, n)), dU, np.tile(du, (1, n))))
    opti.minimize(pr.design_objective(P, X[:, 0]))
    mid = lambda lo, hi: 0.5 * (lo + hi)  # noqa: E731
    opti.set_initial(X, np.tile(mid(pr.x0_lb, pr.x0_ub)[:, None], (1, n + 1)))
    opti.set_initial(U, np.tile(mid(pr.lb("inputs"), pr.ub("inputs"))[:, None], (1, n)))
    opti.set_initial(u0, mid(pr.lb("inputs"), pr.ub("inputs")))
    opti.set_initial(P, mid(pr.lb("params"), pr.ub("params")))
    opti.solver("ipopt", {"print_time": False, "ipopt.sb": "yes"}, {"print_level": 0})
    sol = opti.solve()
    p, x = np.array(sol.value(P)).ravel(), np.array(sol.value(X))
    return {"objective": float(pr.objective(p, x[:, 0])), "status": sol.stats()["return_status"],
            "p": p, "x0": x[:, 0], "iterations": sol.stats()["iter_count"]}


if __name__ == "__main__":
    print(solve())
