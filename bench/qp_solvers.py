"""The robust MPC's QPs alone, in several exact solvers, on QPs recorded from a mission.

Rerun: ``python bench/qp_solvers.py`` (prints JSON) or ``python bench/run.py --only qp_only``.

The QPs are those of one dual-tank evaluation (100 steps, 20 variables, 100 rows, dense), recorded
as the robust MPC built them. Each solver solves the mission's QPs in order through CasADi's
conic interface with zero-copy buffers (the way ``ccd.control.qp`` calls them), so a solver
with a hot or warm start gets the previous step's problem as its start, as in a mission. Every
solution is compared with the one the robust MPC recorded (its default solver, DAQP): the QP
is strictly convex, so an exact solver must agree to round-off.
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
from ccd.control.qp import QP_PLUGINS, quiet_stdout  # noqa: E402

FEASIBLE = np.array([5.0, 5.0, 26.967, 5.0, 0.37, 0.1, 49.514, 42.409, 32.782, 0.02688,
                     0.25878])  # a robustly feasible dual-tank design (z = p, x0, u0)

# name -> (CasADi conic plugin, its options): DAQP and qpOASES with ccd's own options (the
# robust MPC's check tolerance, 1e-8), proxqp (a proximal interior-point method) at 1e-12;
# HiGHS's QP solver and CasADi's qrqp are left out: on these QPs they failed on some steps or
# returned solutions 0.08 away from the others' (measured with their default options).
CHECK_TOL = 1e-8  # the robust MPC's default solution check (RMPCOptions.check_tol)
SOLVERS = {  # name -> (plugin, options(n_var, n_rows))
    "qpoases": ("qpoases", lambda nv, nr: QP_PLUGINS["qpoases"](nv, nr, CHECK_TOL)),
    "daqp": ("daqp", lambda nv, nr: QP_PLUGINS["daqp"](nv, nr, CHECK_TOL)),
    "proxqp": ("proxqp", lambda nv, nr: {"proxqp": {"eps_abs": 1e-12, "eps_rel": 0.0,
                                                    "max_iter": 10000}}),
}


def record(problem_name: str = "dual_tank") -> list[dict]:
    """Run one evaluation step by step and return each step's QP (H, A, lba, uba)."""
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    problem = ccd.problems.get(problem_name)
    ev = Evaluator(problem, RCCDOptions.of())
    mpc = ev.controller
    p, x0, u0 = ev.split(FEASIBLE)
    state = mpc.initial_state(x0, u0, p)
    x, u = x0.copy(), u0.copy()
    qps = []
    for k in range(problem.n_steps):
        out, state = mpc.step(k, x, u, ev._previews[k], p, state)
        if not out.feasible:
            raise RuntimeError(f"recording run failed at step {k}: {out.reason}")
        arrays = state.qp.arrays
        qps.append({"h": arrays["h"].copy(), "a": arrays["a"].copy(),
                    "lba": arrays["lba"].copy(), "uba": arrays["uba"].copy(),
                    "x": out.info["C"].copy()})
        x = ev.F_step(x, out.u, ev.D[k], p)[0].ravel()
        u = out.u
    return qps


class Buffered:
    """One CasADi conic instance called through zero-copy buffers, its start the last solution."""

    def __init__(self, plugin: str, options: dict, n_var: int, n_rows: int) -> None:
        with quiet_stdout():
            self.fn = ca.conic("bench", plugin, {"h": ca.Sparsity.dense(n_var, n_var),
                                                 "a": ca.Sparsity.dense(n_rows, n_var)},
                               {**options, "error_on_fail": False})
            self.buf, self.trigger = self.fn.buffer()
        self.arrays = {"h": np.zeros(n_var * n_var), "g": np.zeros(n_var),
                       "a": np.zeros(n_rows * n_var), "lba": np.zeros(n_rows),
                       "uba": np.zeros(n_rows), "lbx": np.full(n_var, -np.inf),
                       "ubx": np.full(n_var, np.inf), "x0": np.zeros(n_var),
                       "lam_x0": np.zeros(n_var), "lam_a0": np.zeros(n_rows)}
        for name, arr in self.arrays.items():
            self.buf.set_arg(self.fn.index_in(name), memoryview(arr))
        self.x = np.zeros(n_var)
        self.lam_a = np.zeros(n_rows)
        self.buf.set_res(self.fn.index_out("x"), memoryview(self.x))
        self.buf.set_res(self.fn.index_out("lam_a"), memoryview(self.lam_a))

    def load(self, qp: dict) -> None:
        for name in ("h", "a", "lba", "uba"):
            self.arrays[name][:] = qp[name]

    def solve(self) -> None:
        self.trigger()
        self.arrays["x0"][:] = self.x        # the next solve starts from this solution
        self.arrays["lam_a0"][:] = self.lam_a


def time_solver(name: str, qps: list[dict], rounds: int = 5) -> dict:
    """Median microseconds per QP over the mission (loading excluded) and the worst error."""
    plugin, make_options = SOLVERS[name]
    n_var, n_rows = qps[0]["x"].size, qps[0]["lba"].size
    options = make_options(n_var, n_rows)
    per_round, err, failed = [], 0.0, 0
    for _ in range(rounds):
        solver = Buffered(plugin, options, n_var, n_rows)  # a fresh instance per mission
        total = 0.0
        for qp in qps:
            solver.load(qp)
            t0 = time.perf_counter()
            solver.solve()
            total += time.perf_counter() - t0
            if not solver.buf.stats().get("success", False):
                failed += 1
            err = max(err, float(np.max(np.abs(solver.x - qp["x"]))))
        per_round.append(total / len(qps) * 1e6)
    return {"us": statistics.median(per_round), "max_abs_diff_vs_recorded": err,
            "failed_solves": failed // rounds}


def main() -> dict:
    qps = record()
    out = {"qps": len(qps), "n_var": int(qps[0]["x"].size), "n_rows": int(qps[0]["lba"].size)}
    for name in SOLVERS:
        try:
            out[name] = time_solver(name, qps)
        except RuntimeError as exc:  # a plugin missing from this CasADi build
            out[name] = {"error": str(exc).splitlines()[0]}
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
