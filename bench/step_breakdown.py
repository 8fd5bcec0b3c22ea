"""One robust-MPC step of a dual-tank mission broken into its parts (median microseconds).

Rerun: ``python bench/step_breakdown.py`` (prints JSON) or ``python bench/run.py --only
step_breakdown``.

The controller runs the step as one compiled call (``ccd.control.fused``: linearisation,
decomposition check, Riccati, rows, tightening), the QP, then the solution check. To see
where that call's time goes, each part is also built and compiled alone, as the fused call
embeds it, and timed by itself on the same step's numbers (the parts alone sum to a little
more than the fused call, which shares their common subexpressions). ``python`` is what the
step costs beyond the fused call, the QP and the check: packing, the outcome, the tube.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import ccd  # noqa: E402
from ccd.linalg import lqr_gain_function  # noqa: E402
from ccd.model.calls import FlatCall, flat_function  # noqa: E402

FEASIBLE = np.array([5.0, 5.0, 26.967, 5.0, 0.37, 0.1, 49.514, 42.409, 32.782, 0.02688,
                     0.25878])  # a robustly feasible dual-tank design (z = p, x0, u0)


def per_call_us(fn, calls: int = 2000, rounds: int = 7) -> float:
    """Median over rounds of the mean microseconds per call."""
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(times)


def _part(fn: ca.Function, name: str, values: list) -> FlatCall:
    """The part compiled alone (one flat input and output), its input set to ``values``."""
    call = FlatCall(flat_function(fn, name, compile=True, expand=True))
    call.input[:] = np.concatenate([np.ravel(v, order="F") for v in values])
    return call


def main() -> dict:
    from ccd.control.rows import step_parameters
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    from ccd.model.plant import linearize
    problem = ccd.problems.get("dual_tank")
    ev = Evaluator(problem, RCCDOptions.of())
    mpc = ev.controller
    p, x0, u0 = ev.split(FEASIBLE)
    run = ev.evaluate(FEASIBLE, record=True)
    k = 40
    x, u, preview = run.x[k], run.u[k - 1], ev._previews[k]
    state = mpc.initial_state(x0, u0, p)
    _, state = mpc.step(k, x, u, preview, p, state)       # a state with a decomposition
    dec, n_c = state.decomposition, state.decomposition.n_controllable
    lin = linearize(mpc.lin, x, u, preview[0], p)
    K, _, _ = mpc.lqr.gain(lin, dec)
    args = mpc.qp.args(step_parameters(problem, lin, K, preview, x, u, preview[0]))
    out = {"step": k, "n_controllable": n_c, "qp_variables": mpc.qp.n_var,
           "qp_rows": mpc.qp.n_rows}
    # the parts alone, each compiled as the fused call embeds it
    gain = lqr_gain_function(problem.n_x, problem.n_u, n_c, mpc.Q, mpc.R, mpc.x_range,
                             mpc.u_range)
    A, B, T, Ti = (ca.SX.sym(s, *v.shape) for s, v in
                   (("A", lin.A), ("B", lin.B), ("T", dec.T), ("Ti", dec.T_inv)))
    K_s, res_s, coupling_s = gain(A, B, T, Ti)
    gain_values = [lin.A, lin.B, dec.T, dec.T_inv]
    parts = {
        "linearisation": _part(mpc.plant.lin, "bench_lin", [x, u, preview[0], p]),
        "decomposition_check": _part(ca.Function("bench_coupling", [A, B, T, Ti],
                                                 [coupling_s]), "bench_coupling", gain_values),
        "riccati_and_gain": _part(ca.Function("bench_riccati", [A, B, T, Ti], [K_s, res_s]),
                                  "bench_riccati", gain_values),
        "row_construction": _part(ca.Function("bench_rows", mpc.qp.maps_fn.mx_in(),
                                              mpc.qp.maps_fn.call(mpc.qp.maps_fn.mx_in())[:3]),
                                  "bench_rows", args),
    }
    zeros = np.zeros(mpc.qp.n_rows)
    tighten_in = [*args, 10, -1, mpc.rows.lb, mpc.rows.ub, zeros, zeros, mpc.w_c, mpc.w_r]
    rows_and_tightening = _part(mpc.qp.rows_function, "bench_rows_tight", tighten_in)
    us = {name: per_call_us(call.trigger) for name, call in parts.items()}
    us["tightening"] = max(per_call_us(rows_and_tightening.trigger) - us["row_construction"],
                           0.0)
    fused = mpc._fused[n_c]
    fused(x, u, preview, p, dec, 10, -1, mpc.rows.lb, mpc.rows.ub)
    us["fused_call_compiled"] = per_call_us(fused.call.trigger)
    us["fused_call_with_packing"] = per_call_us(
        lambda: fused(x, u, preview, p, dec, 10, -1, mpc.rows.lb, mpc.rows.ub))
    # the QP as the mission solves it (a fresh instance, then this step's QP again)
    o = fused(x, u, preview, p, dec, 10, -1, mpc.rows.lb, mpc.rows.ub)
    A_rows, lba, uba, _ = mpc.qp.qp_rows(o.a, o.lba, o.uba)
    qp = mpc.qp.new_solver()
    us["qp_solve"] = per_call_us(lambda: qp.solve(A_rows, lba, uba))
    us["qp_trigger_only"] = per_call_us(qp._trigger)
    C = qp.solve(A_rows, lba, uba)

    def check():
        az = A_rows @ C
        return float(np.max(np.maximum(lba - az, az - uba)))
    us["solution_check"] = per_call_us(check)
    us["whole_step"] = per_call_us(lambda: mpc.step(k, x, u, preview, p, state), calls=500)
    us["python"] = max(us["whole_step"] - us["fused_call_compiled"] - us["qp_solve"]
                       - us["solution_check"], 0.0)
    out["us"] = us
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
