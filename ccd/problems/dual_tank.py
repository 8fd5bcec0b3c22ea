"""Dual-tank aircraft fuel thermal-management system (Nash, Pangborn, Jain, Eq. 1).

States x = [M_f, M_r, T_h, T_c, T_r], inputs u = [m_f, m_r], disturbances d = [Q_h, T_s, m_e],
design p = [C_c, C_h, T_f, R_s]. Units throughout: kg, kg/s, C (temperature differences in K),
kW, kJ/K, K/kW, s.

The mixing temperature T_m = (m_f T_f + m_r T_r) / m_m is substituted so that no division by
the mixed flow occurs (it is 0/0 when both flows are zero)::

    dM_f/dt   = -m_f
    dM_r/dt   =  m_f - m_e
    C_h dT_h/dt = c_p [m_f (T_f - T_h) + m_r (T_r - T_h)] + Q_h
    C_c dT_c/dt = (m_f + m_r - m_e) c_p (T_h - T_c) + (T_s - T_c) / R_s
    M_r dT_r/dt = (m_f + m_r - m_e) (T_c - T_r)

Path constraint: no reverse flow through the cooler, m_f + m_r - m_e >= 0.
Objective: M_sys = (C_c + C_h) / c_p + M_f0 + M_r0 (the working-fluid mass, Eq. 4).
Bounds of the design and of the initial state are Table 1's; every value the paper leaves open
is chosen and justified in docs/scenario.md.
"""

from __future__ import annotations

import numpy as np

from ccd.model.problem import Problem, Signal
from ccd.problems import register

C_P = 4.18  # kJ/(kg K), water (paper: "we use water as the working fluid")


def dynamics(x, u, d, p):
    """Right-hand side of Eq. 1 (pure; numbers or CasADi SX/MX)."""
    M_r, T_h, T_c, T_r = x[1], x[2], x[3], x[4]  # M_f (x[0]) enters no equation
    m_f, m_r = u[0], u[1]
    Q_h, T_s, m_e = d[0], d[1], d[2]
    C_c, C_h, T_f, R_s = p[0], p[1], p[2], p[3]
    m_loop = m_f + m_r - m_e  # flow through the cooler back to the recirculation tank
    return [
        -m_f,
        m_f - m_e,
        (C_P * (m_f * (T_f - T_h) + m_r * (T_r - T_h)) + Q_h) / C_h,
        (m_loop * C_P * (T_h - T_c) + (T_s - T_c) / R_s) / C_c,
        m_loop * (T_c - T_r) / M_r,
    ]


def dynamics_dae(x, z, u, d, p):
    """Eq. 1 as written in the paper, with the mixing temperature T_m an algebraic state."""
    M_r, T_h, T_c, T_r = x[1], x[2], x[3], x[4]
    T_m = z[0]
    m_f, m_r = u[0], u[1]
    Q_h, T_s, m_e = d[0], d[1], d[2]
    C_c, C_h, R_s = p[0], p[1], p[3]
    m_m = m_f + m_r
    return [
        -m_f,
        m_f - m_e,
        (m_m * C_P * (T_m - T_h) + Q_h) / C_h,
        ((m_m - m_e) * C_P * (T_h - T_c) + (T_s - T_c) / R_s) / C_c,
        (m_m - m_e) * (T_c - T_r) / M_r,
    ]


def mixing(x, z, u, d, p):
    """Return the residual of the mixing equation m_m T_m = m_f T_f + m_r T_r (kg/s K).

    dg/dT_m = m_m > 0 wherever the loop-flow path row m_m >= m_e > 0 holds.
    """
    return [(u[0] + u[1]) * z[0] - u[0] * p[2] - u[1] * x[4]]


def path_dae(x, z, u, d, p):
    """No reverse flow through the cooler (the DAE form's signature)."""
    return path(x, u, d, p)


def objective(p, x0):
    """M_sys = (C_c + C_h)/c_p + M_f0 + M_r0 (kg)."""
    return (p[0] + p[1]) / C_P + x0[0] + x0[1]


def smaller_recirculation_tank(p, x0):
    """Tie-break among designs of equal M_sys: the smaller recirculation tank M_r0 (kg).

    J depends on M_f0 + M_r0 only; the recirculation tank is dedicated hardware sized by its
    fill, while the reservoir's fluid is consumed, so a tie goes to the smaller M_r0
    (Table 1 has M_r0 at its lower bound in both columns). docs/scenario.md.
    """
    return x0[1]


def path(x, u, d, p):
    """No reverse flow through the cooler: m_f + m_r - m_e >= 0 (kg/s)."""
    return [u[0] + u[1] - d[2]]


def nominal_profile(t: np.ndarray) -> np.ndarray:
    """Planned loads at sample instants t (s): columns Q_h (kW), T_s (C), m_e (kg/s).

    Q_h: 4 kW base with 8 kW pulses on [10, 30) s and [50, 70) s; T_s = 0 C; m_e = 2.2 g/s
    (docs/scenario.md).
    """
    pulse = ((t >= 10) & (t < 30)) | ((t >= 50) & (t < 70))
    q_h = np.where(pulse, 8.0, 4.0)
    return np.column_stack([q_h, np.zeros_like(t), np.full_like(t, 2.2e-3)])


def make(*, w_scale: float = 1.0, dt: float = 1.0, t_final: float = 100.0) -> Problem:
    """Build the dual-tank problem.

    Parameters
    ----------
    w_scale : float
        Multiplies the uncertainty box W (1.0: Q_h +-0.4 kW, T_s +-1 K, m_e +-0.2 g/s).
    dt : float
        Sample time tau_s (s); the paper uses 1 s.
    t_final : float
        Mission length t_f (s); the paper uses 100 s.
    """
    n_steps = int(round(t_final / dt))
    t = dt * np.arange(n_steps)
    d_nom = nominal_profile(t)
    w = w_scale * np.array([0.4, 1.0, 0.2e-3])  # kW, K, kg/s (docs/scenario.md)
    profiles = {
        # Fig. 4a in spirit: loads above (profile1) / below (profile2) the plan, inside W.
        "profile1": d_nom + np.array([w[0], 0.0, w[2]]),
        "profile2": np.maximum(d_nom - np.array([w[0], 0.0, w[2]]), 0.0),  # loads stay >= 0
    }
    return Problem(
        name="dual_tank",
        states=(
            Signal("M_f", "kg", 0.1, 10.0, description="reservoir tank mass (uncontrollable)"),
            Signal("M_r", "kg", 0.1, 10.0, description="recirculation tank mass"),
            Signal("T_h", "C", 45.0, 50.0, description="heater fluid temperature"),
            Signal("T_c", "C", 7.5, 50.0, description="cooler fluid temperature"),
            Signal("T_r", "C", 7.5, 50.0, description="recirculation tank temperature"),
        ),
        inputs=(
            Signal("m_f", "kg/s", 0.0, 0.1, rate=0.01, description="reservoir tank flow"),
            Signal("m_r", "kg/s", 0.0, 0.3, rate=0.03, description="recirculation tank flow"),
        ),
        disturbances=(
            Signal("Q_h", "kW", 0.0, np.inf, description="heat load"),
            Signal("T_s", "C", -np.inf, np.inf, description="secondary sink temperature"),
            Signal("m_e", "kg/s", 0.0, np.inf, description="flow leaving the loop (to engine)"),
        ),
        params=(
            Signal("C_c", "kJ/K", 5.0, 20.0, description="cooler thermal capacitance"),
            Signal("C_h", "kJ/K", 5.0, 20.0, description="heater thermal capacitance"),
            Signal("T_f", "C", 20.0, 30.0, description="reservoir fluid temperature"),
            Signal("R_s", "K/kW", 4.0, 5.0, description="cooler-to-sink thermal resistance"),
        ),
        dynamics=dynamics,
        objective=objective,
        path=path,
        path_names=("loop_flow",),
        dt=dt,
        n_steps=n_steps,
        d_nominal=d_nom,
        w_lb=-w,
        w_ub=w,
        constants={"c_p": C_P},
        tie_break=smaller_recirculation_tank,
        profiles=profiles,
        description=(
            "Dual-tank aircraft fuel thermal-management system (Nash, Pangborn, Jain, Eq. 1): "
            "minimise working-fluid mass M_sys.\n"
            "Design C_c, C_h, T_f, R_s and initial state; inputs m_f, m_r; loads Q_h, T_s, m_e."
        ),
    )


def make_dae(*, w_scale: float = 1.0, dt: float = 1.0, t_final: float = 100.0) -> Problem:
    """Build the dual tank as a DAE: Eq. 1 with T_m an algebraic state (same overrides as ``make``).

    Its designs equal the ODE form's (the substitution of T_m is exact); it exercises the
    DAE path of every method.
    """
    ode = make(w_scale=w_scale, dt=dt, t_final=t_final)
    return ode.replace(
        name="dual_tank_dae", dynamics=dynamics_dae, path=path_dae,
        algebraic=(Signal("T_m", "C", guess=25.0, description="mixed fluid temperature"),),
        alg=mixing,
        description=("Dual-tank thermal-management system as a DAE (Eq. 1 with the mixing "
                     "temperature T_m algebraic).\n" + ode.description.split("\n", 1)[1]))


register("dual_tank", make)
register("dual_tank_dae", make_dae)
