"""A supply tank with square-root outflow that must follow a demand band (a plant whose
Jacobians change strongly along the horizon; docs/robust-mpc.md, "linearization").

A pump fills a tank of cross-section A_t; water leaves through an outlet of area a by
Torricelli's law, q_out = a sqrt(2 g h). The delivered flow q_out must stay within +-0.1 L/s of
a demand that ramps from 0.4 to 1.2 L/s and back (two path rows), for every demand error in
W (+-0.03 L/s) and an inflow disturbance (+-0.05 L/s). Co-designed: the tank (A_t) and the
outlet (a), cost J = A_t / (1 m^2) + a / (1e-3 m^2). A wide demand range means a wide level
range (h ~ q^2): the outflow's slope dq/dh = a sqrt(g / (2 h)) changes by a factor of three
over a mission, which is what ``linearization="trajectory"`` follows and ``"step"`` does not.

Run: ``python examples/supply_tank.py`` (OL CCD, then rCCD with both linearisations).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

import ccd
from ccd import Problem, Signal

G = 9.81  # m/s^2
LPS = 1e-3  # m^3/s per L/s


def dynamics(x, u, d, p):
    """dh/dt = (q_in + q_dist - a sqrt(2 g h)) / A_t (m/s)."""
    h = x[0]
    A_t, a = p[0], p[1]
    return [(u[0] + d[1] - a * ca.sqrt(2 * G * h)) / A_t]


def band(x, u, d, p):
    """q_out within +-0.1 L/s of the demand d[0] (m^3/s): two rows, each >= 0."""
    q_out = p[1] * ca.sqrt(2 * G * x[0])
    return [q_out - (d[0] - 0.1 * LPS), (d[0] + 0.1 * LPS) - q_out]


def objective(p, x0):
    """Hardware cost: A_t / (1 m^2) + a / (1e-3 m^2)."""
    return p[0] + p[1] / 1e-3


def make(*, n_steps: int = 100, dt: float = 1.0, low: float = 0.3, high: float = 1.2,
         h_min: float = 0.01, ramp: float = 0.3) -> Problem:
    """The supply tank over n_steps samples of dt seconds; demand from ``low`` to ``high``
    L/s in ramps lasting ``ramp`` of the mission."""
    t = dt * np.arange(n_steps)
    frac = t / (n_steps * dt)
    knots = [0, 0.15, 0.15 + ramp, 0.55, 0.55 + ramp, 1.0]
    demand = LPS * np.interp(frac, knots, [low, low, high, high, low, low])
    d_nom = np.column_stack([demand, np.zeros(n_steps)])
    return Problem(
        name="supply_tank",
        states=(Signal("h", "m", h_min, 2.0, description="water level"),),
        inputs=(Signal("q_in", "m^3/s", 0.0, 2 * LPS, rate=0.1 * LPS,
                       description="pump flow"),),
        disturbances=(Signal("q_dem", "m^3/s", 0.0, np.inf, description="demand"),
                      Signal("q_dist", "m^3/s", description="inflow disturbance")),
        params=(Signal("A_t", "m^2", 0.05, 1.0, description="tank cross-section"),
                Signal("a", "m^2", 1e-4, 1e-3, description="outlet area")),
        dynamics=dynamics, objective=objective, path=band, path_names=("band_low",
                                                                       "band_high"),
        dt=dt, n_steps=n_steps, d_nominal=d_nom, w_lb=-LPS * np.array([0.03, 0.05]),
        w_ub=LPS * np.array([0.03, 0.05]),
        description="Supply tank following a demand band (square-root outflow).",
    )


ccd.problems.register("supply_tank", make, replace=True)

if __name__ == "__main__":
    from ccd.report import design_table

    ol = ccd.solve("supply_tank", method="olccd")
    runs = {"OL CCD": ol}
    for lin in ("step", "trajectory"):
        runs[f"rCCD {lin}"] = ccd.solve("supply_tank", method="rccd", start=ol,
                                        linearization=lin, max_evals=300)
    print(design_table(list(runs.values()), list(runs)))
    for label, r in runs.items():
        print(f"{label}: {r.status.value}: {r.message}")
