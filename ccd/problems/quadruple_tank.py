"""Johansson's quadruple-tank process with its valve splits, outlets and pumps co-designed.

K. H. Johansson, "The quadruple-tank process: a multivariable laboratory process with an
adjustable zero", IEEE Trans. Control Syst. Technol. 8(3):456-465, 2000, Eq. (1) with the
parameters of its Table I (tank and outlet areas, g) and the pump constants of its operating
point P- (Table II). Two pumps feed four tanks through two three-way valves: pump 1 sends the
share gamma_1 of its flow k_1 v_1 to tank 1 and the rest to tank 4, pump 2 the share gamma_2
to tank 2 and the rest to tank 3; the upper tanks 3 and 4 drain into the lower tanks 1 and 2,
and the lower tanks deliver their outflows q_i = a_i sqrt(2 g h_i) to two consumers::

    A_1 dh_1/dt = -a_1 sqrt(2 g h_1) + a_3 sqrt(2 g h_3) + gamma_1 k_1 v_1 + q_d1
    A_2 dh_2/dt = -a_2 sqrt(2 g h_2) + a_4 sqrt(2 g h_4) + gamma_2 k_2 v_2 + q_d2
    A_3 dh_3/dt = -a_3 sqrt(2 g h_3) + (1 - gamma_2) k_2 v_2
    A_4 dh_4/dt = -a_4 sqrt(2 g h_4) + (1 - gamma_1) k_1 v_1

Units as in the paper: cm, cm^2, cm^3/s, V, s. The transmission zero of the linearised process
is in the right half-plane when gamma_1 + gamma_2 < 1 and in the left when it is > 1 (the
paper's Section III): co-designing the splits moves it. Each consumer's delivered flow must
stay inside a band around its demand (two-sided path rows), the demands ramp up and down out
of phase, and unmeasured inflows q_d1, q_d2 (W) enter the lower tanks. Co-designed: gamma_1,
gamma_2, the four outlet areas a_1..a_4 and the pumps' ratings (the largest voltage each pump
is sized for; two more path rows v_i <= vbar_i). Objective: the pumps' rated flows
k_1 vbar_1 + k_2 vbar_2 (cm^3/s), a proxy for their size. Every value, its source or its
reason: docs/problems/quadruple_tank.md.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ccd.model.problem import Problem, Signal
from ccd.problems import register

G = 981.0                  # cm/s^2 (Table I)
A_TANK = (28.0, 32.0, 28.0, 32.0)   # cm^2, A_1..A_4 (Table I)
A_OUT = (0.071, 0.057, 0.071, 0.057)  # cm^2, Table I's outlets a_1..a_4 (the design's start)
K_1, K_2 = 3.33, 3.35      # cm^3/(V s), pump constants at P- (Table II)


def _out(a, h):
    """Torricelli's outflow a sqrt(2 g h) (cm^3/s); h clipped at 0 outside the domain."""
    return a * ca.sqrt(2 * G * ca.fmax(h, 0))


def dynamics(x, u, d, p):
    """Johansson's Eq. (1) with the inflow disturbances (module docstring)."""
    h1, h2, h3, h4 = x[0], x[1], x[2], x[3]
    g1, g2, a1, a2, a3, a4 = p[0], p[1], p[2], p[3], p[4], p[5]
    f1, f2 = K_1 * u[0], K_2 * u[1]
    return [(-_out(a1, h1) + _out(a3, h3) + g1 * f1 + d[2]) / A_TANK[0],
            (-_out(a2, h2) + _out(a4, h4) + g2 * f2 + d[3]) / A_TANK[1],
            (-_out(a3, h3) + (1 - g2) * f2) / A_TANK[2],
            (-_out(a4, h4) + (1 - g1) * f1) / A_TANK[3]]


def delivered(x, u, d, p, dt: float):
    """Return each consumer's delivered flow over the coming sample (cm^3/s).

    Its mean to first order: the outflow at mid-sample, q_i(h_i) + q_i'(h_i) dh_i/dt tau / 2.
    """
    rates = dynamics(x, u, d, p)
    out = []
    for i in (0, 1):
        h = ca.fmax(x[i], 1e-3)
        q = _out(p[2 + i], h)
        out.append(q + q / (2 * h) * rates[i] * dt / 2)  # q' = q / (2 h) for q ~ sqrt(h)
    return out


def make_band(half_width: float, dt: float):
    """Return the path rows, each >= 0.

    Each delivered flow within +-half_width of its demand (cm^3/s), each pump below its
    rating (V).
    """
    def rows(x, u, d, p):
        q1, q2 = delivered(x, u, d, p, dt)
        return [q1 - (d[0] - half_width), (d[0] + half_width) - q1,
                q2 - (d[1] - half_width), (d[1] + half_width) - q2,
                p[6] - u[0], p[7] - u[1]]
    return rows


def objective(p, x0):
    """Return the pumps' rated flows k_1 vbar_1 + k_2 vbar_2 (cm^3/s)."""
    return K_1 * p[6] + K_2 * p[7]


def demand(t: np.ndarray, low: float, high: float, start: float, ramp: float,
           hold: float) -> np.ndarray:
    """Return a demand (cm^3/s) at instants t (s).

    ``low``, a ramp to ``high`` from ``start`` over ``ramp`` s, ``hold`` s there, and the ramp
    back down.
    """
    knots = [0.0, start, start + ramp, start + ramp + hold, start + 2 * ramp + hold, 1e9]
    return np.interp(t, knots, [low, low, high, high, low, low])


def make(*, n_steps: int = 80, dt: float = 5.0, low: float = 8.0, high: float = 16.0,
         band: float = 0.8, w_inflow: float = 0.3, h_min: float = 1.0,
         h_max: float = 20.0) -> Problem:
    """Build the quadruple-tank problem.

    Parameters
    ----------
    n_steps, dt : int, float
        Mission: n_steps samples of dt seconds (default 80 x 5 s).
    low, high : float
        Each consumer's demand off and at its peak (cm^3/s).
    band : float
        Half-width of the band the delivered flows must keep around the demands (cm^3/s).
    w_inflow : float
        Half-width of W on each unmeasured inflow (cm^3/s).
    h_min, h_max : float
        Level bounds of every tank (cm).
    """
    t = dt * np.arange(n_steps)
    d1 = demand(t, low, high, 40.0, 60.0, 60.0)
    d2 = demand(t, low, high, 180.0, 60.0, 60.0)
    zero = np.zeros(n_steps)
    tank = [Signal(f"h{i}", "cm", h_min, h_max, description=f"level of tank {i}")
            for i in (1, 2, 3, 4)]
    return Problem(
        name="quadruple_tank",
        states=tuple(tank),
        inputs=(Signal("v1", "V", 0.0, 10.0, rate=0.5, description="pump 1 voltage"),
                Signal("v2", "V", 0.0, 10.0, rate=0.5, description="pump 2 voltage")),
        disturbances=(
            Signal("D1", "cm^3/s", 0.0, np.inf, description="consumer 1's demand"),
            Signal("D2", "cm^3/s", 0.0, np.inf, description="consumer 2's demand"),
            Signal("q_d1", "cm^3/s", description="unmeasured inflow into tank 1"),
            Signal("q_d2", "cm^3/s", description="unmeasured inflow into tank 2")),
        params=(
            Signal("gamma1", "1", 0.1, 0.95, description="valve 1 split to tank 1"),
            Signal("gamma2", "1", 0.1, 0.95, description="valve 2 split to tank 2"),
            Signal("a1", "cm^2", 0.04, 0.2, description="tank 1 outlet area"),
            Signal("a2", "cm^2", 0.04, 0.2, description="tank 2 outlet area"),
            Signal("a3", "cm^2", 0.02, 0.2, description="tank 3 outlet area"),
            Signal("a4", "cm^2", 0.02, 0.2, description="tank 4 outlet area"),
            Signal("vbar1", "V", 1.0, 10.0, description="pump 1 rating (largest voltage)"),
            Signal("vbar2", "V", 1.0, 10.0, description="pump 2 rating (largest voltage)")),
        dynamics=dynamics, objective=objective, path=make_band(band, dt),
        path_names=("q1_low", "q1_high", "q2_low", "q2_high", "pump1_rating",
                    "pump2_rating"),
        dt=dt, n_steps=n_steps, d_nominal=np.column_stack([d1, d2, zero, zero]),
        w_lb=np.array([0.0, 0.0, -w_inflow, -w_inflow]),
        w_ub=np.array([0.0, 0.0, w_inflow, w_inflow]),
        constants={"g": G, "A1": A_TANK[0], "A2": A_TANK[1], "A3": A_TANK[2],
                   "A4": A_TANK[3], "k1": K_1, "k2": K_2},
        description=(
            "Johansson's quadruple-tank process (IEEE TCST 2000): co-design valve splits, "
            "outlets and pump ratings.\n"
            "Delivered flows inside a band around out-of-phase demand ramps; unmeasured "
            "inflows in W; square-root outflows."),
    )


# The study's settings (``ccd study quadruple_tank``): both rCCD runs linearise along the plan
# (``linearization="trajectory"``); with the paper's one linearisation per step no robustly
# feasible design was found (docs page, measured).
STUDY: dict = {"rccd": {"linearization": "trajectory"}}


register("quadruple_tank", make)
