"""Small plants for the per-row certification tests (tests/test_certify_rows.py).

Two tanks in series: a pump q fills tank 1, tank 1 drains into tank 2 through a pipe
(q12 = k (h1 - h2)) and a demand leaves tank 2. Loaded as a plant file by the CLI test
(``ccd.problems.get("tests/certify_plants.py:make_pump")``), like examples/new_plant.py.
"""

from __future__ import annotations

import numpy as np

from ccd import Problem, Signal

AREA, PIPE = 5.0, 5.0  # m^2 per tank, m^2/s of the pipe
DEMAND = 0.5           # m^3/s, nominal
STEADY = (1.05, 0.95)  # levels at which q12 = DEMAND


def dynamics(x, u, d, p):
    """x = [h1, h2]: A dh1/dt = q - q12, A dh2/dt = q12 - demand."""
    q12 = PIPE * (x[0] - x[1])
    return [(u[0] - q12) / AREA, (q12 - d[0]) / AREA]


def dynamics_dae(x, z, u, d, p):
    """The same with the pipe flow q12 an algebraic state."""
    return [(u[0] - z[0]) / AREA, (z[0] - d[0]) / AREA]


def pipe(x, z, u, d, p):
    """0 = q12 - k (h1 - h2)."""
    return [z[0] - PIPE * (x[0] - x[1])]


def rating(x, u, d, p):
    """The pump's electrical draw q + q^2 / 2 within its rating P (a path row, >= 0)."""
    return [p[0] - (u[0] + 0.5 * u[0] ** 2)]


def supply(x, u, d, p):
    """The pipe's flow covers the demand, with a small allowance (a path row, >= 0)."""
    return [PIPE * (x[0] - x[1]) - d[0] + 0.005]


def make(*, n_steps: int = 20, w: float = 0.02, rate: float = 0.2, u_ub: float = 2.0,
         init=((0.9, 1.1), (0.9, 1.1)), **extra) -> Problem:
    """The two tanks; ``init`` the (lb, ub) of each initial level; ``extra`` adds Problem
    fields (path rows, terminal rows, costs, a DAE's algebraic states)."""
    fields = dict(
        name="two_tanks",
        states=(Signal("h1", "m", 0.8, 1.2, init_lb=init[0][0], init_ub=init[0][1]),
                Signal("h2", "m", 0.8, 1.2, init_lb=init[1][0], init_ub=init[1][1])),
        inputs=(Signal("q", "m3/s", 0.0, u_ub, rate=rate),),
        disturbances=(Signal("demand", "m3/s", 0.0, 5.0),),
        params=(Signal("P", "kW", 0.1, 5.0),),
        dynamics=dynamics, objective=lambda p, x0: p[0], dt=1.0, n_steps=n_steps,
        d_nominal=np.full((n_steps, 1), DEMAND), w_lb=np.array([-w]), w_ub=np.array([w]),
        description="Two tanks in series with a rated pump (certification tests).")
    fields.update(extra)
    return Problem(**fields)


def make_pump() -> Problem:
    """The co-design whose binding constraint is the pump's rating (a nonlinear path row)."""
    return make(path=rating, path_names=("rating",))
