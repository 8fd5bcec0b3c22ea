"""Benchmarks of ccd, printed as JSON. Rerun: ``make bench`` or ``python bench/run.py``.

Timings are medians of repeated runs on this machine (shared, noisy): compare ratios measured
side by side in one run, not absolute numbers across runs. ``--only NAME`` runs one section.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import ccd  # noqa: E402
from ccd.model.plant import one_step_map  # noqa: E402

SECTIONS = {}


def section(fn):
    SECTIONS[fn.__name__] = fn
    return fn


def sibling(name: str):
    """Import a script of bench/ (each also runs alone) as a module."""
    import importlib
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)
    return importlib.import_module(name)


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


@section
def olccd(out: dict) -> None:
    problem = ccd.problems.get("dual_tank")
    objs = []

    def run():
        objs.append(ccd.solve(problem, method="olccd").objective)
    out["olccd_solve_s"] = median_time(run, 5)
    out["olccd_objective_kg"] = objs[-1]


@section
def olccd_naive(out: dict) -> None:
    """OL CCD against a plain one-Opti script of the same problem (bench/naive_olccd.py),
    alternating in one run (medians of 5 each)."""
    naive_olccd = sibling("naive_olccd")
    problem = ccd.problems.get("dual_tank")
    times = {"ccd": [], "naive": [], "naive_loop": []}
    for _ in range(5):
        for key, fn in (("ccd", lambda: ccd.solve(problem, method="olccd")),
                        ("naive", lambda: naive_olccd.solve(problem)),
                        ("naive_loop", lambda: naive_olccd.solve(problem, mapped=False))):
            t0 = time.perf_counter()
            fn()
            times[key].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    out["olccd_solve_s"] = med["ccd"]
    out["olccd_naive_s"] = med["naive"]
    out["olccd_naive_loop_s"] = med["naive_loop"]
    out["olccd_over_naive"] = med["ccd"] / med["naive"]
    out["olccd_naive_objective_kg"] = naive_olccd.solve(problem)["objective"]


@section
def one_step(out: dict) -> None:
    problem = ccd.problems.get("dual_tank")
    F = one_step_map(problem)
    x = np.array([0.3, 0.1, 47.0, 35.0, 30.0])
    u = np.array([0.003, 0.15])
    d = problem.d_nominal[0]
    p = np.array([5.0, 5.0, 25.0, 4.5])
    n = 2000

    def run():
        for _ in range(n):
            F(x, u, d, p)
    out["one_step_map_us"] = median_time(run, 5) / n * 1e6
    # the same map through one flat input and CasADi's zero-copy buffers (ccd.model.plant.Packed)
    from ccd.model.plant import Packed
    Fp = Packed(F)

    def run_packed():
        for _ in range(n):
            Fp(x, u, d, p)
    out["one_step_map_packed_us"] = median_time(run_packed, 5) / n * 1e6
    out["one_step_map_call_over_packed"] = out["one_step_map_us"] / out["one_step_map_packed_us"]
    Fc = one_step_map(problem, "cvodes")

    def run_c():
        for _ in range(50):
            Fc(x, u, d, p)
    out["one_step_map_cvodes_us"] = median_time(run_c, 5) / 50 * 1e6


FEASIBLE = np.array([5.0, 5.0, 26.967, 5.0, 0.37, 0.1, 49.514, 42.409, 32.782, 0.02688,
                     0.25878])  # a robustly feasible dual-tank design (z = p, x0, u0)


@section
def rmpc(out: dict) -> None:
    from ccd.control.rmpc import RMPCOptions, RobustMPC
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    problem = ccd.problems.get("dual_tank")
    ev = Evaluator(problem, RCCDOptions.of())
    run = ev.evaluate(FEASIBLE, record=True)
    p = FEASIBLE[:4]
    steps = [(k, run.x[k], run.u[k - 1] if k else FEASIBLE[-2:], ev._previews[k])
             for k in range(0, 100, 5)]
    default = RMPCOptions().solver  # DAQP; qpOASES beside it
    for label, solver, comp in (("qp", default, True), ("qp_qpoases", "qpoases", True),
                                ("qp_vm", default, False), ("nlp", "ipopt", False)):
        mpc = RobustMPC(problem, RMPCOptions(solver=solver, compile=comp))
        state = mpc.initial_state(None, None, p)

        def run_steps(mpc=mpc, state=state):
            # the state threaded as in a mission (the last decomposition is reused, the QP
            # hot-starts), at every fifth step of a design run
            for k, x, u, prev in steps:
                _, state = mpc.step(k, x, u, prev, p, state)
        out[f"rmpc_step_{label}_s"] = median_time(run_steps, 5) / len(steps)
    out["rmpc_step_nlp_over_qp"] = out["rmpc_step_nlp_s"] / out["rmpc_step_qp_s"]
    # the evaluation with its steps unrolled (ccd.control.unrolled, the default) against the
    # same evaluation step by step, alternately
    stepwise = Evaluator(problem, RCCDOptions.of())
    stepwise.controller._unrollable = False
    times = alternating({"unrolled": ev, "stepwise": stepwise}, FEASIBLE)
    out["inner_eval_s"], out["inner_eval_stepwise_s"] = times["unrolled"], times["stepwise"]
    out["inner_eval_unrolled_over_stepwise"] = (out["inner_eval_s"]
                                                / out["inner_eval_stepwise_s"])
    # horizon against mission tube on one design feasible for both (a whole mission each)
    both = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    mission = Evaluator(problem, RCCDOptions.of(tube="mission"))
    assert ev.evaluate(both).feasible and mission.evaluate(both).feasible  # noqa: S101
    numpy_margins = Evaluator(problem, RCCDOptions.of(tube="mission", tube_kernel=False))
    times = alternating({"horizon": ev, "mission": mission, "numpy": numpy_margins}, both)
    out["inner_eval_horizon_s"], out["inner_eval_mission_s"] = times["horizon"], times["mission"]
    out["inner_eval_mission_over_horizon"] = (out["inner_eval_mission_s"]
                                              / out["inner_eval_horizon_s"])
    out["inner_eval_mission_tube_kernel"] = mission.controller.tube_kernel
    out["inner_eval_mission_numpy_margins_s"] = times["numpy"]
    out["inner_eval_mission_numpy_margins_over_horizon"] = times["numpy"] / times["horizon"]
    tube_margins(out, mission, both)


def tube_margins(out: dict, mission, z: np.ndarray) -> None:
    """The margins and shifts of a mission's tubes (Z and H as its steps met them, copied),
    by the compiled kernel and by numpy: microseconds a step, alternating (medians of 9)."""
    from ccd.control.tube import Tube, terms_kernel, tube_terms
    kernel = terms_kernel(mission.controller.tube_kernel)
    if kernel is None:
        return
    seen = []

    def record(Z, tube, out=None, work=None, kernel=None):
        seen.append((np.array(Z, order="F"), tube.H))
        return tube_terms(Z, tube, out, work, kernel)
    import ccd.control.tube_steps as tube_steps
    tube_steps.tube_terms = record
    try:
        mission.evaluate(z)
    finally:
        tube_steps.tube_terms = tube_terms
    tubes = [(Z, Tube(H, mission.problem.n_x)) for Z, H in seen]
    n_rows = tubes[0][0].shape[0]
    res = (np.empty(n_rows), np.empty(n_rows))
    most = max(t.H.shape[1] for _, t in tubes)
    work = (np.empty(most * n_rows), np.ones(most))
    runs = {"kernel": lambda: [tube_terms(Z, t, res, kernel=kernel) for Z, t in tubes],
            "numpy": lambda: [tube_terms(Z, t, res, work) for Z, t in tubes]}
    times = {key: [] for key in runs}
    for _ in range(9):
        for key, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            times[key].append((time.perf_counter() - t0) / len(tubes) * 1e6)
    for key, v in times.items():
        out[f"tube_terms_{key}_us"] = statistics.median(v)
    out["tube_terms_steps"] = len(tubes)
    out["tube_terms_mean_generators"] = float(np.mean([t.n_g for _, t in tubes]))


@section
def unrolled_search(out: dict) -> None:
    """The unrolled evaluation on designs an rCCD search visits (feasible and not), against
    step by step, and the chunk length (steps per unrolled call), alternately."""
    import ccd.control.unrolled as unrolled
    from ccd.methods import blackbox
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    problem = ccd.problems.get("dual_tank")
    points, record = [], blackbox.BlockEvaluator.record

    def keep(self, z, *args, **kw):
        points.append(z)
        return record(self, z, *args, **kw)
    blackbox.BlockEvaluator.record = keep
    try:  # the designs of a 1000-evaluation rCCD from the OL design, in one process
        ol = ccd.solve(problem, method="olccd")
        ccd.solve(problem, method="rccd", start=ol, workers=1, progress=False)
    finally:
        blackbox.BlockEvaluator.record = record
    sample = points[::4]
    default, evaluators = unrolled.CHUNK_STEPS, {}
    for steps in (5, 10, 20):
        unrolled.CHUNK_STEPS = steps
        evaluators[steps] = Evaluator(problem, RCCDOptions.of())
        for z in sample[:10]:
            evaluators[steps].evaluate(z)
    evaluators["stepwise"] = Evaluator(problem, RCCDOptions.of())
    evaluators["stepwise"].controller._unrollable = False
    times = {key: [] for key in evaluators}
    try:
        for _ in range(3):
            for key, ev in evaluators.items():
                unrolled.CHUNK_STEPS = key if key != "stepwise" else default
                t0 = time.perf_counter()
                for z in sample:
                    ev.evaluate(z)
                times[key].append((time.perf_counter() - t0) / len(sample))
    finally:
        unrolled.CHUNK_STEPS = default
    out["search_designs"] = len(sample)
    out["search_eval_stepwise_s"] = statistics.median(times["stepwise"])
    for steps in (5, 10, 20):
        out[f"search_eval_chunk_{steps}_s"] = statistics.median(times[steps])


def alternating(evaluators: dict, z: np.ndarray, rounds: int = 9) -> dict:
    """Median seconds of one evaluation of z by each evaluator, run in turn (so that the
    machine's moods fall on all alike)."""
    times = {key: [] for key in evaluators}
    for _ in range(rounds):
        for key, ev in evaluators.items():
            t0 = time.perf_counter()
            ev.evaluate(z)
            times[key].append(time.perf_counter() - t0)
    return {key: statistics.median(v) for key, v in times.items()}


@section
def dae(out: dict) -> None:
    """The dual tank as a DAE (T_m algebraic) beside its ODE form: OL CCD and one evaluation."""
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    forms = {"ode": ccd.problems.get("dual_tank"), "dae": ccd.problems.get("dual_tank_dae")}
    for key, problem in forms.items():
        out[f"olccd_{key}_s"] = median_time(lambda p=problem: ccd.solve(p, method="olccd"), 3)
        ev = Evaluator(problem, RCCDOptions.of())
        assert ev.evaluate(FEASIBLE).feasible  # noqa: S101
        out[f"inner_eval_{key}_s"] = median_time(lambda ev=ev: ev.evaluate(FEASIBLE), 7)
    for method in ("idas", "collocation"):
        out[f"olccd_dae_{method}_s"] = median_time(
            lambda m=method: ccd.solve(forms["dae"], method="olccd", integrator=m), 1)
    out["olccd_dae_over_ode"] = out["olccd_dae_s"] / out["olccd_ode_s"]
    out["inner_eval_dae_over_ode"] = out["inner_eval_dae_s"] / out["inner_eval_ode_s"]


@section
def scale(out: dict) -> None:
    """Cost of one evaluation against the mission's length (exact mission tube: O(n^2))."""
    from ccd.methods.evaluation import Evaluator
    from ccd.methods.rccd import RCCDOptions
    z = np.array([5.0, 5.0, 26.967, 5.0, 2.0, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
    for t_final in (100, 200, 400):
        problem = ccd.problems.get("dual_tank", t_final=t_final)
        for tube in ("horizon", "mission"):
            ev = Evaluator(problem, RCCDOptions.of(tube=tube))
            assert ev.evaluate(z).feasible  # noqa: S101  (a design robust for 400 s)
            out[f"eval_per_step_{tube}_{t_final}s_us"] = (
                median_time(lambda ev=ev: ev.evaluate(z), 3) / problem.n_steps * 1e6)


@section
def rccd(out: dict) -> None:
    problem = ccd.problems.get("dual_tank")
    ol = ccd.solve(problem, method="olccd")
    t0 = time.perf_counter()
    r = ccd.solve(problem, method="rccd", start=ol)
    out["rccd_solve_s"] = time.perf_counter() - t0
    out["rccd_evaluations"] = r.stats["evaluations"]
    out["rccd_objective_kg"] = r.objective
    out["rccd_gap_over_olccd"] = r.objective / ol.objective - 1
    # 2 workers against 1, same budget, side by side
    times = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        ccd.solve(problem, method="rccd", start=ol, max_evals=160, workers=workers)
        times[workers] = time.perf_counter() - t0
    out["rccd_160evals_1worker_s"] = times[1]
    out["rccd_160evals_2workers_s"] = times[2]
    out["rccd_speedup_workers"] = times[1] / times[2]
    # graded (progressive barrier) against binary (extreme barrier + phase one)
    target = 1.01 * ol.objective
    for constraint in ("graded", "binary"):
        t0 = time.perf_counter()
        res = ccd.solve(problem, method="rccd", start=ol, constraint=constraint)
        hit = next((t for t in res.stats["trace"] if t[2] <= target), None)
        offset = res.stats.get("phase_one_evals", 0)
        out[f"rccd_{constraint}"] = {
            "objective_kg": res.objective, "evaluations": res.stats["evaluations"],
            "time_s": time.perf_counter() - t0,
            "evals_to_within_1pct_of_olccd": None if hit is None else hit[0] + offset,
            "seconds_to_within_1pct_of_olccd": None if hit is None else hit[1]}


@section
def certified(out: dict) -> None:
    """The reproduction's certified rCCD (search + back-off calibration) and its checks."""
    from ccd.paper.reproduce import CERTIFIED
    problem = ccd.problems.get("dual_tank")
    ol = ccd.solve(problem, method="olccd")
    paper = ccd.solve(problem, method="rccd", start=ol, tube="horizon")
    t0 = time.perf_counter()
    r = ccd.solve(problem, method="rccd", start=paper, **CERTIFIED)
    out["certified_solve_s"] = time.perf_counter() - t0
    out["certified_objective_kg"] = r.objective
    out["certified_gap_over_olccd"] = r.objective / ol.objective - 1
    out["certified_gap_over_paper_rccd"] = r.objective / paper.objective - 1
    out["certified_evaluations_total"] = r.stats.get("evaluations_total")
    out["certified_backoff_rounds"] = len(r.stats.get("calibration", [None])) - 1
    out["adversarial_check_s"] = median_time(lambda: ccd.adversarial(r), 3)
    out["robustness_1000_draws_s"] = median_time(lambda: ccd.robustness(r, n=1000), 3)
    out["certified_draws_violating"] = ccd.robustness(r, n=1000, seed=0).summary()["violating"]


@section
def nomad_quad(out: dict) -> None:
    """NOMAD's quadratic-model search, off (ccd's default) against on, side by side."""
    problem = ccd.problems.get("dual_tank")
    ol = ccd.solve(problem, method="olccd")
    for label, extra in (("off", ()), ("on", ("QUAD_MODEL_SEARCH true",))):
        t0 = time.perf_counter()
        r = ccd.solve(problem, method="rccd", start=ol, nomad=extra)
        seconds = time.perf_counter() - t0
        out[f"rccd_quad_{label}"] = {"time_s": seconds, "evaluations": r.stats["evaluations"],
                                     "objective_kg": r.objective,
                                     "s_per_evaluation": seconds / r.stats["evaluations"]}
    out["rccd_quad_on_over_off_time"] = (out["rccd_quad_on"]["time_s"]
                                         / out["rccd_quad_off"]["time_s"])


@section
def certified_start(out: dict) -> None:
    """The certified settings started from the OL design, with and without the m_f weight."""
    problem = ccd.problems.get("dual_tank")
    ol = ccd.solve(problem, method="olccd")
    for label, extra in (("mf100", {"lqr_r": {"m_f": 100.0}}), ("bryson", {})):
        t0 = time.perf_counter()
        r = ccd.solve(problem, method="rccd", start=ol, tube="mission", **extra)
        out[f"certified_from_ol_{label}"] = {
            "time_s": time.perf_counter() - t0, "objective_kg": r.objective,
            "gap_over_olccd": r.objective / ol.objective - 1,
            "calibration_passed": r.stats.get("calibration_passed"),
            "draws_violating": ccd.robustness(r, n=1000, seed=0).summary()["violating"]}


def _noop(x):
    return x


def _spin(_):
    t0 = time.perf_counter()
    s = 0
    for i in range(3_000_000):
        s += i * i
    return time.perf_counter() - t0


def machine_scaling(processes: int) -> float:
    """Throughput of `processes` CPU-bound processes over one, measured now (the machine is
    shared: what it gives at the moment bounds every speed-up measured beside it)."""
    import multiprocessing as mp
    ctx = mp.get_context("fork")
    ratios = []
    for _ in range(3):
        with ctx.Pool(1) as pool:
            one = pool.map(_spin, [0])[0]
        with ctx.Pool(processes) as pool:
            many = pool.map(_spin, range(processes))
        ratios.append(processes * one / max(many))
    return statistics.median(ratios)


@section
def dask(out: dict) -> None:
    """ccd.parallel: a sweep of 8 small rCCD runs serial / local pool / Dask LocalCluster, a
    10^5-draw certificate on 1 vs 2 Dask workers, rCCD blocks on Dask, the per-task overhead."""
    import logging
    import tempfile

    import distributed

    from ccd.parallel import DaskExecutor

    def cluster(n):
        c = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                     host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                     silence_logs=logging.ERROR)
        return c, distributed.Client(c)

    grid = {"w_scale": [0.5, 0.75, 1.25, 1.5], "controller.horizon": [5, 10]}
    options = {"max_evals": 120, "start": "midpoint"}
    cores = os.cpu_count() or 1
    probes = {"start": machine_scaling(cores)}
    out["machine_scaling"] = probes  # throughput of `cores` busy processes over one, now
    t0 = time.perf_counter()
    c2, client2 = cluster(cores)
    out["dask_localcluster_start_s"] = time.perf_counter() - t0
    try:
        times, objectives = {}, {}
        for label, kw in (("serial", {"workers": 1}), ("local", {"workers": cores}),
                          ("dask", {"executor": client2})):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                done = ccd.sweep("dual_tank", "rccd", grid=grid, options=options, out=tmp,
                                 draws=0, progress=False, **kw)
                times[label] = time.perf_counter() - t0
                assert done.complete, done.text()  # noqa: S101
                objectives[label] = [r["objective"] for r in done.runs]
        out["sweep_8_runs_s"] = times
        out["sweep_speedup_local_over_serial"] = times["serial"] / times["local"]
        out["sweep_speedup_dask_over_serial"] = times["serial"] / times["dask"]
        out["sweep_dask_overhead_over_local"] = times["dask"] / times["local"] - 1
        out["sweep_same_designs"] = objectives["serial"] == objectives["local"] \
            == objectives["dask"]
        probes["after_sweeps"] = machine_scaling(cores)
        # per-task overhead: no-op tasks through ccd.parallel on the Dask executor
        ex = DaskExecutor(client2)
        ex.map(_noop, list(range(20)))
        n = 400
        t0 = time.perf_counter()
        ex.map(_noop, list(range(n)))
        out["dask_task_overhead_ms"] = (time.perf_counter() - t0) / n * 1e3
        t0 = time.perf_counter()
        for i in range(50):
            ex.map(_noop, [i])
        out["dask_task_roundtrip_ms"] = (time.perf_counter() - t0) / 50 * 1e3
        # rCCD's blocks of evaluations: local pool against the Dask workers
        problem = ccd.problems.get("dual_tank")
        rk = {"max_evals": 96, "start": "midpoint"}
        t0 = time.perf_counter()
        a = ccd.solve(problem, method="rccd", workers=cores, **rk)
        t_local = time.perf_counter() - t0
        t0 = time.perf_counter()
        b = ccd.solve(problem, method="rccd", executor=client2, **rk)
        t_dask = time.perf_counter() - t0
        out["rccd_96evals_local_s"], out["rccd_96evals_dask_s"] = t_local, t_dask
        out["rccd_dask_over_local_time"] = t_dask / t_local
        out["rccd_same_design"] = bool(a.objective == b.objective and np.array_equal(a.p, b.p))
        # the certificate: 10^5 draws in chunks on 1 and on 2 Dask workers
        design = ccd.solve(problem, method="olccd")
        probes["before_certificates"] = machine_scaling(cores)
        t0 = time.perf_counter()
        two = ccd.robustness(design, n=100_000, seed=0, executor=client2)
        t_two = time.perf_counter() - t0
    finally:
        client2.close()
        c2.close()
    c1, client1 = cluster(1)
    try:
        t0 = time.perf_counter()
        one = ccd.robustness(design, n=100_000, seed=0, executor=client1)
        t_one = time.perf_counter() - t0
    finally:
        client1.close()
        c1.close()
    probes["after_certificates"] = machine_scaling(cores)
    out["certificate_1e5_dask_1worker_s"] = t_one
    out[f"certificate_1e5_dask_{cores}workers_s"] = t_two
    out["certificate_speedup_workers"] = t_one / t_two
    out["certificate_same_report"] = bool(
        one.share_violating == two.share_violating and one.worst == two.worst
        and np.array_equal(one.worst_per_draw, two.worst_per_draw))
    t0 = time.perf_counter()
    ccd.robustness(design, n=100_000, seed=0)  # the single call of before, in this process
    out["certificate_1e5_single_call_s"] = time.perf_counter() - t0


@section
def step_breakdown(out: dict) -> None:
    """The rMPC step in parts (bench/step_breakdown.py), median microseconds."""
    res = sibling("step_breakdown").main()
    out["rmpc_step_breakdown_us"] = res["us"]


@section
def qp_only(out: dict) -> None:
    """A mission's QPs alone in DAQP, qpOASES and proxqp (bench/qp_solvers.py)."""
    qp_solvers = sibling("qp_solvers")
    res = qp_solvers.main()
    out["qp_only_us"] = {k: v["us"] for k, v in res.items() if isinstance(v, dict) and "us" in v}
    out["qp_only_detail"] = res


@section
def nomad_overhead(out: dict) -> None:
    """NOMAD's own milliseconds per evaluation (bench/nomad_overhead.py)."""
    nomad_overhead = sibling("nomad_overhead")
    out["nomad_ms_per_evaluation"] = {k: v["ms_per_evaluation"]
                                      for k, v in nomad_overhead.main().items()}


@section
def instructions(out: dict) -> None:
    """Instructions per evaluation, counted by valgrind (bench/count_instructions.py)."""
    count_instructions = sibling("count_instructions")
    out.update(count_instructions.main())


@section
def nomad_variants(out: dict) -> None:
    """The reproduction's chain (rCCD as in the paper, then certified rCCD from it) with
    NOMAD's defaults and with its cheaper queue order and directions (docs/performance.md)."""
    from ccd.paper.reproduce import CERTIFIED
    problem = ccd.problems.get("dual_tank")
    ol = ccd.solve(problem, method="olccd")
    variants = {"default": (), "queue_sort_dir_last_success": (
        "EVAL_QUEUE_SORT DIR_LAST_SUCCESS",), "both": (
        "EVAL_QUEUE_SORT DIR_LAST_SUCCESS", "DIRECTION_TYPE ORTHO 2N")}
    for name, extra in variants.items():
        t0 = time.perf_counter()
        paper = ccd.solve(problem, method="rccd", start=ol, tube="horizon", nomad=extra,
                          progress=False)
        t1 = time.perf_counter()
        cert = ccd.solve(problem, method="rccd", start=paper, nomad=extra, progress=False,
                         **CERTIFIED)
        t2 = time.perf_counter()
        out[f"nomad_variant_{name}"] = {
            "rccd_s": t1 - t0, "rccd_kg": paper.objective,
            "rccd_evaluations": paper.stats["evaluations"],
            "certified_s": t2 - t1, "certified_kg": cert.objective,
            "certified_draws_violating": ccd.robustness(cert, n=1000, seed=0).summary()[
                "violating"]}


def peak_rss_mb(code: str) -> float:
    """Peak resident memory (MB) of a Python process and its children running ``code``.

    Sampled every 20 ms with psutil: the sum over the process tree (main + pool workers).
    """
    import subprocess

    import psutil
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL)
    peak = 0
    ps = psutil.Process(proc.pid)
    while proc.poll() is None:
        try:
            tree = [ps, *ps.children(recursive=True)]
            peak = max(peak, sum(q.memory_info().rss for q in tree if q.is_running()))
        except psutil.Error:
            pass
        time.sleep(0.02)
    if proc.returncode:
        raise RuntimeError(f"the measured process exited with {proc.returncode}")
    return peak / 2**20


@section
def end_to_end(out: dict) -> None:
    """rCCD to within 1 % of OL CCD, rCCD's default run, certified rCCD, a 10^4-draw
    certificate, the peak memory of rCCD on 2 workers and the reproduction (make run)."""
    import subprocess
    import tempfile

    from ccd.paper.reproduce import CERTIFIED
    problem = ccd.problems.get("dual_tank")
    ol = ccd.solve(problem, method="olccd")
    t0 = time.perf_counter()
    r = ccd.solve(problem, method="rccd", start=ol)
    out["rccd_solve_s"] = time.perf_counter() - t0
    out["rccd_objective_kg"] = r.objective
    target = 1.01 * ol.objective
    hit = next((t for t in r.stats["trace"] if t[2] <= target), None)
    out["rccd_to_1pct_s"] = None if hit is None else hit[1]
    out["rccd_evaluations"] = r.stats["evaluations"]
    t0 = time.perf_counter()
    paper = ccd.solve(problem, method="rccd", start=ol, tube="horizon")
    out["rccd_paper_solve_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cert = ccd.solve(problem, method="rccd", start=paper, **CERTIFIED)
    out["certified_solve_s"] = time.perf_counter() - t0
    out["certified_objective_kg"] = cert.objective
    ccd.robustness(cert, n=100, seed=1)  # build the batch functions once
    t0 = time.perf_counter()
    rob = ccd.robustness(cert, n=10_000, seed=0)
    out["robustness_10k_s"] = time.perf_counter() - t0
    out["robustness_10k_violating"] = rob.summary()["violating"]
    out["rccd_peak_rss_mb"] = peak_rss_mb(
        "import ccd; pr = ccd.problems.get('dual_tank'); "
        "ccd.solve(pr, method='rccd', workers=2, progress=False)")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "ccd.cli", "reproduce", "--out", tmp],
                       check=True, capture_output=True)
        out["make_run_s"] = time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--only", action="append", choices=sorted(SECTIONS))
    args = parser.parse_args()
    out = {"machine": {"cores": os.cpu_count(), "python": platform.python_version(),
                       "ccd": ccd.__version__}}
    try:
        for name in args.only or SECTIONS:
            try:
                SECTIONS[name](out)
            except Exception as exc:  # keep the other sections' numbers
                out.setdefault("errors", {})[name] = f"{type(exc).__name__}: {exc}"
    finally:  # an interrupted run still prints what it measured
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
