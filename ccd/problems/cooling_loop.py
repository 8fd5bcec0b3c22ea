"""Single-phase cooling loop written as a DAE: pump, two parallel branches, mixer, tank.

A pump of size dp_max (its shut-off pressure at full speed) drives water from a tank through
two parallel branches: a cold plate under a pulsed heat load Q_1 (the uncertain load) and an
avionics branch with a steady load Q_2 behind an orifice of resistance K_2 (co-designed). The
branch flows follow from the common pressure drop, each branch's loss turbulent plus laminar,
K_t q|q| + K_l q, and the pump's curve, dp_max w^2 - K_p q|q| with w its normalised speed (the
input): three implicit equations in (q_1, q_2, dp) with no closed form. The branches mix
adiabatically at T_mix and return to the tank, which rejects heat to a sink through R_hx.
Units: kg/s, kPa, C (differences in K), kW, kJ/K, s.

States x = [T_p, T_t] (cold plate, tank); algebraic z = [q_1, q_2, dp, T_mix]; input w;
disturbance Q_1; design p = [dp_max, K_2, C_t]::

    0 = dp - (dp_max w^2 - K_p (q_1 + q_2)|q_1 + q_2|)       pump curve
    0 = dp - (K_t1 q_1|q_1| + K_l1 q_1)                      cold-plate branch
    0 = dp - (K_2 q_2|q_2| + K_l2 q_2)                       avionics branch
    0 = (q_1 + q_2) T_mix - q_1 T_p - q_2 T_t - Q_2 / c_p    adiabatic mixing
    C_p dT_p/dt = Q_1 - c_p q_1 (T_p - T_t)
    C_t dT_t/dt = c_p (q_1 + q_2) (T_mix - T_t) - (T_t - T_sink) / R_hx

The avionics branch leaves at T_2 = T_t + Q_2 / (c_p q_2), substituted into the mixing
equation. dg/dz is regular wherever the flows are positive: the laminar terms keep each
branch's slope above K_l > 0 at q = 0, and the mixing row's slope is q_1 + q_2 > 0 (the
algebraic bounds keep both flows positive). Path rows read the algebraic flows: the cold
plate's minimum flow and the avionics outlet temperature. Objective: hardware (pump, tank)
plus the pump's energy over the mission. Values and reasons: docs/problems/cooling_loop.md.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ccd.model.problem import Problem, Signal
from ccd.problems import register

C_P = 4.18        # kJ/(kg K), water
C_PLATE = 2.0     # kJ/K, cold plate and its fluid (docs page)
K_PUMP = 100.0    # kPa/(kg/s)^2, the pump's internal loss (docs page)
K_T1, K_L1 = 800.0, 40.0  # kPa/(kg/s)^2, kPa/(kg/s): cold-plate branch losses (docs page)
K_L2 = 40.0       # kPa/(kg/s): the avionics branch's laminar loss (docs page)
Q_2 = 1.5         # kW, the avionics' steady heat load (docs page)
T_SINK = 20.0     # C, heat-sink temperature (docs page)
R_HX = 2.5        # K/kW, tank-to-sink thermal resistance (docs page)
T_2_MAX = 45.0    # C, the avionics outlet's limit (docs page)
Q_1_MIN = 0.05    # kg/s, the cold plate's minimum flow (docs page)
RHO, ETA = 1000.0, 0.5   # kg/m^3, pump efficiency: electric power dp q / (rho eta)
PUMP_COST = 0.01  # cost per kPa of shut-off pressure (docs page: chosen)
TANK_COST = 0.02  # cost per kJ/K of tank capacitance (docs page: chosen)
ENERGY_COST = 0.5   # cost per kJ of pump energy (docs page: chosen)


def _loss(k_t, k_l, q):
    """Turbulent plus laminar pressure loss (kPa) of a flow q (kg/s)."""
    return k_t * q * ca.fabs(q) + k_l * q


def residuals(x, z, u, d, p):
    """Return the four algebraic residuals (kPa, kPa, kPa, kg/s C)."""
    q1, q2, dp, t_mix = z[0], z[1], z[2], z[3]
    q = q1 + q2
    return [dp - (p[0] * u[0] ** 2 - K_PUMP * q * ca.fabs(q)),
            dp - _loss(K_T1, K_L1, q1),
            dp - _loss(p[1], K_L2, q2),
            q * t_mix - q1 * x[0] - q2 * x[1] - Q_2 / C_P]


def dynamics(x, z, u, d, p):
    """Return the plate's and the tank's energy balances (K/s)."""
    q1, q2, t_mix = z[0], z[1], z[3]
    return [(d[0] - C_P * q1 * (x[0] - x[1])) / C_PLATE,
            (C_P * (q1 + q2) * (t_mix - x[1]) - (x[1] - T_SINK) / R_HX) / p[2]]


def path(x, z, u, d, p):
    """Rows >= 0 on the algebraic flows: plate flow (kg/s), avionics outlet margin (kW)."""
    return [z[0] - Q_1_MIN, C_P * z[1] * (T_2_MAX - x[1]) - Q_2]


def pump_power(z):
    """Electric power of the pump dp q / (rho eta) (kW, with dp in kPa and q in kg/s)."""
    return z[2] * (z[0] + z[1]) / (RHO * ETA)


def stage_cost(x, z, u, d, p):
    """Energy cost rate of the pump (cost units per second)."""
    return ENERGY_COST * pump_power(z)


def objective(p, x0):
    """Hardware cost: PUMP_COST dp_max + TANK_COST C_t (cost units)."""
    return PUMP_COST * p[0] + TANK_COST * p[2]


def heat_profile(t: np.ndarray, base: float, peak: float) -> np.ndarray:
    """Cold-plate load (kW): ``base`` with ``peak`` on [20, 40) s and [60, 80) s."""
    pulse = ((t >= 20) & (t < 40)) | ((t >= 60) & (t < 80))
    return np.where(pulse, peak, base)


def make(*, n_steps: int = 100, dt: float = 1.0, base: float = 2.0, peak: float = 10.0,
         w_heat: float = 0.3, t_plate_max: float = 45.0) -> Problem:
    """Build the cooling-loop problem.

    Parameters
    ----------
    n_steps, dt : int, float
        Mission: n_steps samples of dt seconds (default 100 x 1 s).
    base, peak : float
        The cold plate's heat load off and during its two pulses (kW).
    w_heat : float
        Half-width of W on the cold plate's heat load (kW).
    t_plate_max : float
        The cold plate's upper temperature bound (C).
    """
    t = dt * np.arange(n_steps)
    return Problem(
        name="cooling_loop",
        states=(Signal("T_p", "C", 10.0, t_plate_max, init_lb=30.0, init_ub=30.0,
                       description="cold plate temperature"),
                Signal("T_t", "C", 10.0, 45.0, init_lb=30.0, init_ub=30.0,
                       description="tank temperature")),
        algebraic=(Signal("q_1", "kg/s", 0.02, 1.0, guess=0.2, description="cold-plate flow"),
                   Signal("q_2", "kg/s", 0.01, 1.0, guess=0.2, description="avionics flow"),
                   Signal("dp", "kPa", 0.0, 400.0, guess=60.0,
                          description="pressure rise of the pump (drop of each branch)"),
                   Signal("T_mix", "C", 0.0, 100.0, guess=30.0,
                          description="adiabatic mixing temperature")),
        inputs=(Signal("w", "1", 0.3, 1.0, rate=0.05, description="normalised pump speed"),),
        disturbances=(Signal("Q_1", "kW", 0.0, np.inf, description="cold-plate heat load"),),
        params=(Signal("dp_max", "kPa", 50.0, 300.0,
                       description="pump size: shut-off pressure at full speed"),
                Signal("K_2", "kPa/(kg/s)^2", 500.0, 30000.0,
                       description="avionics branch orifice (turbulent) resistance"),
                Signal("C_t", "kJ/K", 10.0, 100.0, description="tank thermal capacitance")),
        dynamics=dynamics, alg=residuals, objective=objective, stage_cost=stage_cost,
        path=path, path_names=("plate_flow", "avionics_outlet"),
        dt=dt, n_steps=n_steps, d_nominal=heat_profile(t, base, peak)[:, None],
        w_lb=np.array([-w_heat]), w_ub=np.array([w_heat]),
        constants={"c_p": C_P, "C_plate": C_PLATE, "K_p": K_PUMP, "K_t1": K_T1, "K_l1": K_L1,
                   "K_l2": K_L2, "Q_2": Q_2, "T_sink": T_SINK, "R_hx": R_HX},
        description=(
            "Single-phase cooling loop as a DAE: pump, cold plate and avionics branches with "
            "implicit flows, adiabatic mixing, tank.\n"
            "Co-design pump size, branch orifice and tank capacitance; pump speed input; "
            "pulsed, uncertain cold-plate load."),
    )


# The study's settings (``ccd study cooling_loop``): RK4 with 4 substeps of 0.25 s instead of
# 20 (the plate's fastest mode, c_p q_1 / C_plate at q_1 = 1 kg/s, is 2.1 1/s: h lambda = 0.5);
# OL CCD's J agrees with 20 substeps to 7e-8 and solves in 4 to 7 s, not 26 to 38 (docs page).
STUDY: dict = {"all": {"substeps": 4}}


register("cooling_loop", make)
