"""Adding a plant to ccd is one file: this one co-designs a mass-spring-damper.

A 1 kg mass on a spring (stiffness k) and damper (damping b) is pushed by a pulsed external
force; an actuator force u holds the position inside +-5 cm. Cheaper hardware means a softer
spring and a weaker damper: minimise J = k / 10 + b. The recipe:

1. write the dynamics as a pure function f(x, u, d, p) (numbers or CasADi symbols alike);
2. declare every signal with its unit and bounds, the profile and the uncertainty box W;
3. register a factory; then ``ccd.solve("msd", method="olccd")`` (or "rccd") just works.

The initial state is fixed (at rest: ``init_lb == init_ub``); fixed decision variables leave
rCCD's search. Run: ``python examples/new_plant.py [--max-evals N]`` (OL CCD, rCCD as in the
paper and rCCD with the mission tube, then a 200-draw certificate of each).
"""

from __future__ import annotations

import numpy as np

import ccd
from ccd import Problem, Signal

MASS = 1.0  # kg


def dynamics(x, u, d, p):
    """x = [q, v]: m dv/dt = -k q - b v + u + f_ext."""
    q, v = x[0], x[1]
    k, b = p[0], p[1]
    return [v, (-k * q - b * v + u[0] + d[0]) / MASS]


def objective(p, x0):
    """Hardware cost (arbitrary units): k/10 + b."""
    return p[0] / 10 + p[1]


def make(*, n_steps: int = 40, dt: float = 0.1) -> Problem:
    """Mass-spring-damper with a 1 N push on the second quarter of the mission."""
    t = dt * np.arange(n_steps)
    push = np.where((t >= 0.25 * n_steps * dt) & (t < 0.5 * n_steps * dt), 1.0, 0.0)
    return Problem(
        name="msd",
        states=(Signal("q", "m", -0.05, 0.05, init_lb=0.0, init_ub=0.0),
                Signal("v", "m/s", -1.0, 1.0, init_lb=0.0, init_ub=0.0)),
        inputs=(Signal("u", "N", -0.3, 0.3, rate=0.1),),
        disturbances=(Signal("f_ext", "N"),),
        params=(Signal("k", "N/m", 1.0, 50.0), Signal("b", "N s/m", 0.1, 5.0)),
        dynamics=dynamics, objective=objective, dt=dt, n_steps=n_steps,
        d_nominal=push[:, None], w_lb=np.array([-0.02]), w_ub=np.array([0.02]),
        description="Mass-spring-damper: co-design stiffness and damping (example plant).",
    )


ccd.problems.register("msd", make, replace=True)

if __name__ == "__main__":
    import argparse

    from ccd.report import design_table

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-evals", type=int, default=200, help="rCCD budget")
    args = parser.parse_args()
    ol = ccd.solve("msd", method="olccd")
    budget = {"max_evals": args.max_evals, "start": "midpoint"}
    paper = ccd.solve("msd", method="rccd", **budget)
    mission = ccd.solve("msd", method="rccd", tube="mission", **budget)
    print(design_table([ol, paper, mission], ["OL CCD", "rCCD", "rCCD mission"]))
    for label, r in (("OL CCD", ol), ("rCCD", paper), ("rCCD mission", mission)):
        line = f"{label}: status {r.status.value}"
        if r.status.ok:
            rep = ccd.robustness(r, n=200, seed=0)
            line += (f"; max |q| = {np.abs(r.x[:, 0]).max():.4f} m; {rep.summary()['violating']}"
                     f"/200 draws inside W leave a bound")
        print(line)
