"""Running a sweep's points: the task each worker runs and the client's loop over them.

:func:`_run` builds a point's problem on the worker, solves and certifies it and sends the
result back; :func:`_loop` submits every run to the executor and records each one in the
index as it comes back, until all are done or a signal stops the sweep.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import warnings

from ccd.sweep_index import _record, _utc

_WAIT_S = 0.5
_RUN_LOCK = threading.Lock()  # one run at a time per worker process (NOMAD is not re-entrant)


# ------------------------------------------------------------------ the task
def _run(recipe, method: str, module: str, options: dict, draws: int, seed: int,
         name: str) -> dict:
    """One run on a worker: build the problem, solve, certify; return the result (``ccd.sweep``).

    ``module`` defines the method's options (imported first: it registers the method).
    """
    import importlib

    import ccd
    from ccd.parallel import worker_info
    started, t0 = time.time(), time.perf_counter()
    with _RUN_LOCK, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if module and module != "__main__":
            importlib.import_module(module)
        problem = recipe.build()
        result = ccd.solve(problem, method=method, **options)
        cert = None
        if draws and result.policy is not None:
            rep = ccd.robustness(result, n=draws, seed=seed, problem=problem)
            cert = {"n": rep.n, "seed": rep.seed, "threshold": rep.threshold,
                    "violating": int((rep.worst_per_draw > rep.threshold).sum()),
                    "share_violating": rep.share_violating, "worst": rep.worst,
                    "most_failing": rep.most_failing}
    info = worker_info()
    run_s = time.perf_counter() - t0
    result = dataclasses.replace(result, stats={
        **result.stats, "sweep": {"name": name, "worker": info, "certificate": cert,
                                  "run_s": run_s}})
    said = []
    for w in caught:
        text = " ".join(str(w.message).split())
        if text not in said:
            said.append(text)
    return {"result": result, "worker": info, "certificate": cert, "started": started,
            "run_s": run_s, "warnings": said[:20]}


def _loop(ex, todo, draws, seed, out, write, bar, recipe_of, signals) -> str | None:
    """Submit the runs, then record each as it comes back; return the signal that stopped."""
    futures = {}
    stopped = None
    with signals.handled():
        try:
            for p, e in todo:
                recipe = recipe_of(p["problem"])
                fut = ex.submit(_run, recipe, p["method"], p["module"], p["options"], draws,
                                seed, p["name"])
                futures[fut] = (p, e)
                e.update(status="running", times={"submitted": _utc()})
                e.pop("error", None)
            write()
            pending = list(futures)
            while pending and not signals.requested():
                # a signal is looked for between two waits of _WAIT_S (in process, the run
                # handles it itself: its best design so far); a wait is not interrupted, so
                # that a task being started is always one that cancel() can find and end
                done = ex.wait(pending, _WAIT_S)
                for fut in done:
                    pending.remove(fut)
                    _record(fut, *futures[fut], out)
                    write()
                    bar.set_postfix(done=sum(1 for _, e in futures.values()
                                             if e["status"] == "done"),
                                    failed=sum(1 for _, e in futures.values()
                                               if e["status"] == "failed"))
                    bar.update(1)
        except KeyboardInterrupt:
            pass
        stopped = signals.requested()
        for fut in futures:
            if not fut.done():
                fut.cancel()
    return stopped
