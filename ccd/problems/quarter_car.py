"""Quarter-car active suspension over a speed hump (after Allison, Guo and Han, 2014).

The quarter car of J. T. Allison, T. Guo, Z. Han, "Co-design of an active suspension using
simultaneous dynamic optimization", J. Mech. Des. 136(8):081003, 2014, in the coordinates of
their model (as implemented in DT-QP, github.com/danielrherber/dt-qp-project,
``DSuspensionSimultaneous.m``): tire deflection x_t = z_u - z_r, unsprung velocity v_u,
suspension deflection x_s = z_s - z_u, sprung velocity v_s, the road's vertical velocity
v_r = dz_r/dt as the disturbance and the actuator force F between the masses::

    dx_t/dt = v_u - v_r
    m_u dv_u/dt = -k_t x_t - c (v_u - v_s) + k x_s - F
    dx_s/dt = v_s - v_u
    m_s dv_s/dt = c (v_u - v_s) - k x_s + F

All deviations from the static equilibrium, SI units (m, m/s, N, N/m, N s/m, s). Co-designed:
the spring k and the damper c with the actuator's force F (one input). Objective: hardware cost
plus Allison's trajectory term, the integral of w1 x_t^2 + w2 a_s^2 + w3 F^2 (road holding,
ride comfort, actuator effort) with a_s = dv_s/dt. Rows: rattle space |x_s| <= 4 cm (a state
bound), the tire's contact force inside [0.2, 1.8] times its static load (two path rows, N),
force and slew-rate limits on F. Every value, its source or its reason: docs/problems/
quarter_car.md.
"""

from __future__ import annotations

import numpy as np

from ccd.model.problem import Problem, Signal
from ccd.problems import register

G = 9.81          # m/s^2
M_S = 325.0       # kg, sprung mass (Allison et al. 2014, via DT-QP's parameters)
M_U = 65.0        # kg, unsprung mass (same source)
K_T = 232.5e3     # N/m, tire stiffness (same source; tire damping 0 there too)
RATTLE = 0.04     # m, rattle space (same source: rmax = 0.04 m)
W1, W2, W3 = 1e5, 0.5, 1e-5  # Allison's weights on x_t^2 (1/m^2), a_s^2 (s^4/m^2), F^2 (1/N^2)
STATIC = (M_S + M_U) * G      # N, the tire's static load
CONTACT = 0.2     # share of the static load the tire keeps at least (docs page: road holding)
K_COST = 2e-5     # cost per N/m of spring stiffness (docs page: chosen, measured balance)
C_COST = 2e-4     # cost per N s/m of damping (docs page: chosen, measured balance)


def dynamics(x, u, d, p):
    """Return dx/dt of the quarter car (module docstring); numbers or CasADi symbols."""
    x_t, v_u, x_s, v_s = x[0], x[1], x[2], x[3]
    k, c = p[0], p[1]
    f = u[0]
    return [
        v_u - d[0],
        (-K_T * x_t - c * (v_u - v_s) + k * x_s - f) / M_U,
        v_s - v_u,
        (c * (v_u - v_s) - k * x_s + f) / M_S,
    ]


def sprung_acceleration(x, u, p):
    """a_s = (c (v_u - v_s) - k x_s + F) / m_s (m/s^2)."""
    return (p[1] * (x[1] - x[3]) - p[0] * x[2] + u[0]) / M_S


def stage_cost(x, u, d, p):
    """Allison's integrand: w1 x_t^2 + w2 a_s^2 + w3 F^2 (cost units per second)."""
    return W1 * x[0] ** 2 + W2 * sprung_acceleration(x, u, p) ** 2 + W3 * u[0] ** 2


def tire_rows(x, u, d, p):
    """Return the rows keeping the tire's contact force W - k_t x_t in [0.2, 1.8] W (N)."""
    contact = STATIC - K_T * x[0]
    return [contact - CONTACT * STATIC, (2.0 - CONTACT) * STATIC - contact]


def objective(p, x0):
    """Hardware cost: K_COST k + C_COST c (cost units)."""
    return K_COST * p[0] + C_COST * p[1]


def hump(t: np.ndarray, start: float, height: float, length: float, speed: float) -> np.ndarray:
    """Road vertical velocity dz_r/dt (m/s) over a cosine hump z_r = h/2 (1 - cos(2 pi s/L)).

    s = speed (t - start) is the distance travelled onto the hump, 0 <= s <= L.
    """
    s = speed * (t - start)
    on = (s >= 0) & (s <= length)
    return np.where(on, 0.5 * height * (2 * np.pi * speed / length)
                    * np.sin(2 * np.pi * s / length), 0.0)


def make(*, n_steps: int = 75, dt: float = 0.02, speed: float = 10.0, height: float = 0.0762,
         length: float = 3.66, w_road: float = 0.05, f_max: float = 2000.0,
         slew: float = 2.0e4) -> Problem:
    """Build the quarter-car problem.

    Parameters
    ----------
    n_steps, dt : int, float
        Mission: n_steps samples of dt seconds (default 75 x 20 ms).
    speed : float
        Forward speed (m/s; Allison et al.: 10 m/s).
    height, length : float
        The hump's height and length (m; a 3 in, 12 ft speed hump).
    w_road : float
        Half-width of W on the road's vertical velocity (m/s).
    f_max : float
        Actuator force limit (N).
    slew : float
        Actuator slew-rate limit (N/s).
    """
    t = dt * np.arange(n_steps)
    v_r = hump(t, 0.05, height, length, speed)
    return Problem(
        name="quarter_car",
        states=(
            Signal("x_t", "m", -0.05, 0.05, init_lb=0.0, init_ub=0.0,
                   description="tire deflection z_u - z_r"),
            Signal("v_u", "m/s", -5.0, 5.0, init_lb=0.0, init_ub=0.0,
                   description="unsprung mass velocity"),
            Signal("x_s", "m", -RATTLE, RATTLE, init_lb=0.0, init_ub=0.0,
                   description="suspension deflection z_s - z_u (rattle space)"),
            Signal("v_s", "m/s", -5.0, 5.0, init_lb=0.0, init_ub=0.0,
                   description="sprung mass velocity"),
        ),
        inputs=(Signal("F", "N", -f_max, f_max, rate=slew * dt,
                       description="actuator force on the sprung mass"),),
        disturbances=(Signal("v_r", "m/s", description="road vertical velocity dz_r/dt"),),
        params=(Signal("k", "N/m", 15e3, 60e3, description="suspension spring stiffness"),
                Signal("c", "N s/m", 300.0, 5000.0, description="suspension damping")),
        dynamics=dynamics, objective=objective, stage_cost=stage_cost,
        path=tire_rows, path_names=("tire_lift", "tire_overload"),
        dt=dt, n_steps=n_steps, d_nominal=v_r[:, None],
        w_lb=np.array([-w_road]), w_ub=np.array([w_road]),
        constants={"m_s": M_S, "m_u": M_U, "k_t": K_T, "g": G, "w1": W1, "w2": W2, "w3": W3},
        description=(
            "Quarter-car active suspension over a speed hump (after Allison, Guo, Han 2014): "
            "co-design spring and damper with the actuator force.\n"
            "J = hardware cost + integral of road holding, ride comfort and effort; rattle "
            "space, tire contact, force and slew limits; W on the road velocity."),
    )


# The study's settings (``ccd study quarter_car``): the paper-faithful rCCD with the paper's
# effort cost alone; the certified run's robust MPC also weighs the body's velocity and the tire
# deflection (output_cost, multipliers of (y / range)^2 chosen by a small sweep at a design:
# measured there J 13.1 without, 7.7 with these; docs page). The plant is linear, so the
# back-off calibration has nothing to size.
STUDY: dict = {"certified": {"output_cost": {"v_s": 1000.0, "x_t": 100.0}}}


register("quarter_car", make)
