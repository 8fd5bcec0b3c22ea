"""Beyond one machine: sweeps, certificates and rCCD evaluations on Dask (issue 12).

A real ``LocalCluster(n_workers=2, processes=True, threads_per_worker=1)`` and, in the last
test, a scheduler and two workers started by hand with Dask's own commands. Everything listens
on 127.0.0.1 only.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import ccd
from ccd.errors import CCDError, ProblemDefinitionError
from tests.strategies import assert_same_design

distributed = pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
SMALL = {"max_evals": 12, "start": "midpoint", "seed": 3}


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                       host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                       silence_logs=40)
    c = distributed.Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def test_the_base_install_does_not_import_dask():
    code = ("import sys, ccd, ccd.parallel, ccd.sweep; "
            "assert 'distributed' not in sys.modules and 'dask' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_a_missing_dask_names_the_extra_and_bad_choices_fail_before_work(monkeypatch):
    from ccd.parallel import check_executor
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
        for choice in ("dask", "tcp://127.0.0.1:8786"):
            with pytest.raises(CCDError, match=r"install the extra: pip install 'ccd\[dask\]'"):
                check_executor(choice)
            with pytest.raises(CCDError, match=r"ccd\[dask\]"):
                ccd.solve("dual_tank", method="rccd", executor=choice, max_evals=4)
    with pytest.raises(ProblemDefinitionError, match="option executor = 'tcp:/x'"):
        ccd.solve("dual_tank", method="rccd", executor="tcp:/x", max_evals=4)
    with pytest.raises(ProblemDefinitionError, match="workers = 2 with"):
        check_executor("tcp://127.0.0.1:8786", workers=2)
    monkeypatch.setattr("ccd.parallel.CONNECT_TIMEOUT_S", 2.0)
    t0 = time.perf_counter()
    with pytest.raises(CCDError, match="cannot connect to the Dask scheduler"):
        ccd.solve("dual_tank", method="rccd", executor=f"tcp://127.0.0.1:{_free_port()}",
                  max_evals=4)  # refused at once, before the OL CCD start is solved
    assert time.perf_counter() - t0 < 8


def test_rccd_on_dask_gives_the_local_pools_design(client):
    problem = ccd.problems.get("dual_tank")
    local = ccd.solve(problem, method="rccd", workers=2, **SMALL)
    remote = ccd.solve(problem, method="rccd", executor=client, **SMALL)
    assert_same_design(local, remote)
    assert [(t[0], t[2]) for t in local.stats["trace"]] == \
        [(t[0], t[2]) for t in remote.stats["trace"]]
    assert remote.stats["executor"].startswith("dask ") and remote.stats["workers"] == 2
    assert remote.stats["options"]["executor"] == "Client"


def test_a_sweep_on_dask_equals_the_same_runs_done_serially(client, tmp_path):
    grid = {"w_scale": [0.5, 1.5], "controller.horizon": [5, 10]}
    done = ccd.sweep("dual_tank", "rccd", grid=grid, options=SMALL, out=tmp_path, draws=50,
                     executor=client, progress=False)
    assert done.complete and len(done.runs) == 4 and done.figure.stat().st_size > 10_000
    index = json.loads((tmp_path / "sweep.json").read_text())
    assert [g["kind"] for g in index["grid"]] == ["problem", "option"]
    for entry in index["runs"]:
        point = entry["point"]
        serial = ccd.solve(ccd.problems.get("dual_tank", w_scale=point["w_scale"]),
                           method="rccd", workers=1, **SMALL,
                           **{"controller.horizon": point["controller.horizon"]})
        saved = ccd.load(tmp_path / entry["file"])
        assert_same_design(serial, saved)
        assert entry["objective"] == serial.objective
        assert entry["worker"]["pid"] != os.getpid() and "address" in entry["worker"]
        rep = ccd.robustness(serial, n=50, seed=0)
        assert entry["certificate"]["violating"] == int((rep.worst_per_draw > 1e-3).sum())
    # resumable: a second call finds every design and runs nothing
    again = ccd.sweep("dual_tank", "rccd", grid=grid, options=SMALL, out=tmp_path, draws=50,
                      executor=client, progress=False)
    assert [r["times"] for r in again.runs] == [r["times"] for r in index["runs"]]


def test_a_certificate_split_over_two_workers_equals_one_worker(client, olccd_result):
    kw = {"n": 1500, "seed": 7, "chunk": 250}
    two = ccd.robustness(olccd_result, executor=client, **kw)
    with distributed.LocalCluster(n_workers=1, processes=True, threads_per_worker=1,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                  silence_logs=40) as cluster, distributed.Client(cluster) as c1:
        one = ccd.robustness(olccd_result, executor=c1, **kw)
    here = ccd.robustness(olccd_result, n=1500, seed=7, chunk=600)  # other chunks, in process
    for rep in (one, here):
        assert rep.share_violating == two.share_violating and rep.worst == two.worst
        assert rep.failures == two.failures and rep.kinds == two.kinds
        assert np.array_equal(rep.worst_per_draw, two.worst_per_draw)
    assert 0 < two.share_violating < 1  # the open-loop design fails some draws, not all


def test_a_worker_killed_during_a_sweep_is_retried_and_the_sweep_completes(client, tmp_path):
    killed = {}

    def killer():
        seen = {}
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            for addr, keys in client.processing().items():
                if any(str(k).startswith("ccd-_run") for k in keys):
                    seen.setdefault(addr, time.monotonic())
                    if time.monotonic() - seen[addr] > 0.4:
                        pid = client.run(os.getpid, workers=[addr])[addr]
                        os.kill(pid, signal.SIGKILL)
                        killed["pid"] = pid
                        return
            time.sleep(0.02)
    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    options = {"max_evals": 24, "start": "midpoint"}
    done = ccd.sweep("dual_tank", "rccd", grid={"w_scale": [0.6, 0.8, 1.2, 1.4]},
                     options=options, out=tmp_path, draws=0, executor=client,
                     progress=False)
    thread.join(5)
    assert killed, "no run was seen on a worker"
    assert done.complete, done.text()
    assert all(r["worker"]["pid"] != killed["pid"] for r in done.runs)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the worker


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ccd_sweep_on_a_scheduler_and_workers_started_by_hand(tmp_path):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = str(BIN / "dask")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = []
    try:
        procs.append(subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port",
                                       str(port), "--no-dashboard"], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for i in range(2):
            procs.append(subprocess.Popen(
                [dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                 "--nworkers", "1", "--no-nanny", "--no-dashboard", "--name", f"w{i}"],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with distributed.Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=60)
        out = tmp_path / "sweep"
        plant = ROOT / "examples" / "new_plant.py"
        cli = subprocess.Popen(
            [str(BIN / "ccd"), "-q", "sweep", f"{plant}:make", "--grid", "n_steps=30,40",
             "--grid", "controller.horizon=5,8", "-o", "max_evals=8", "-o", "start=midpoint",
             "--draws", "20", "--out", str(out), "--scheduler", address],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        stdout, stderr = cli.communicate(timeout=300)
        assert cli.returncode in (0, 1), stderr
        assert "4/4 runs done" in stdout, stdout + stderr
        runs = json.loads((out / "sweep.json").read_text())["runs"]
        workers = {p.pid for p in procs[1:]}
        assert {r["worker"]["pid"] for r in runs} <= workers  # every run on a worker
        assert all(r["worker"]["pid"] != cli.pid for r in runs)
        assert all(r["worker"]["address"].startswith("tcp://127.0.0.1:") for r in runs)
        for r in runs:
            assert ccd.load(out / r["file"]).problem.source == f"{plant}:make"
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


PLANT = '''
import os
import runpy

_msd = runpy.run_path({path!r}, run_name="plant")
CLIENT = os.getpid()  # a forked worker inherits it


def make(*, n_steps: int = 30, fail: bool = False):
    if fail and os.getpid() != CLIENT:
        raise RuntimeError("this point fails on its worker")
    return _msd["make"](n_steps=n_steps)
'''


def test_a_local_sweep_records_a_failed_run_goes_on_and_resumes(tmp_path):
    plant = tmp_path / "plant.py"
    plant.write_text(PLANT.format(path=str(ROOT / "examples" / "new_plant.py")))
    out = tmp_path / "sweep"
    kw = {"grid": {"fail": [False, True], "n_steps": [20, 30]},
          "options": {"max_evals": 6, "start": "midpoint"}, "out": out, "draws": 10,
          "workers": 2, "progress": False}
    done = ccd.sweep(f"{plant}:make", "rccd", **kw)
    status = {r["name"]: r["status"] for r in done.runs}
    assert status == {"fail=false__n_steps=20": "done", "fail=false__n_steps=30": "done",
                      "fail=true__n_steps=20": "failed", "fail=true__n_steps=30": "failed"}
    failed = [r for r in done.runs if r["status"] == "failed"]
    assert all("this point fails on its worker" in r["error"] for r in failed)
    assert {p.name for p in out.glob("*.h5")} == {"fail=false__n_steps=20.h5",
                                                  "fail=false__n_steps=30.h5"}
    before = {r["name"]: r.get("times") for r in done.runs if r["status"] == "done"}
    again = ccd.sweep(f"{plant}:make", "rccd", **kw)  # the done points are skipped
    assert {r["name"]: r.get("times") for r in again.runs if r["status"] == "done"} == before
    assert again.count("failed") == 2
    with pytest.raises(ProblemDefinitionError, match="holds a sweep with draws = 10"):
        ccd.sweep(f"{plant}:make", "rccd", **{**kw, "draws": 5})
    with pytest.raises(ProblemDefinitionError, match="sweep point 'fail=false__n_steps=20'"):
        ccd.sweep(f"{plant}:make", "rccd", **{**kw, "options": {"horizon": 25}})
    with pytest.raises(CCDError, match="neither an override"):
        ccd.sweep(f"{plant}:make", "rccd", **{**kw, "grid": {"bogus": [1, 2]}})


def test_a_local_worker_killed_during_a_sweep_runs_its_point_again(tmp_path):
    import multiprocessing as mp
    killed = []

    def killer():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            alive = [p for p in mp.active_children() if p.is_alive()]
            if alive:
                time.sleep(0.5)
                if alive[0].is_alive():
                    killed.append(alive[0].pid)
                    os.kill(alive[0].pid, signal.SIGKILL)
                    return
            time.sleep(0.02)
    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    done = ccd.sweep("dual_tank", "rccd", grid={"w_scale": [0.6, 1.4]},
                     options={"max_evals": 24, "start": "midpoint"}, out=tmp_path, draws=0,
                     workers=2, progress=False)
    thread.join(5)
    assert killed and done.complete, done.text()
    assert all(r["worker"]["pid"] not in killed for r in done.runs)


def test_ccd_sweep_stopped_by_sigint_keeps_its_runs_and_resumes(tmp_path):
    out = tmp_path / "sweep"
    cmd = [str(BIN / "ccd"), "-q", "sweep", "dual_tank", "--grid", "w_scale=0.6,0.8,1.2,1.4",
           "-o", "max_evals=40", "-o", "start=midpoint", "--draws", "0", "--workers", "1",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # stop it once a run is done
        try:
            runs = json.loads((out / "sweep.json").read_text())["runs"]
        except (OSError, ValueError, KeyError):
            runs = []
        if any(r["status"] == "done" for r in runs):
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "sweep stopped by SIGINT" in stderr
    runs = json.loads((out / "sweep.json").read_text())["runs"]
    done = [r for r in runs if r["status"] == "done"]
    assert 1 <= len(done) < 4 and all((out / r["file"]).is_file() for r in done)
    assert {r["status"] for r in runs} <= {"done", "interrupted", "pending"}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    runs2 = json.loads((out / "sweep.json").read_text())["runs"]
    assert all(r["status"] == "done" for r in runs2)
    first = {r["name"]: r["times"] for r in done}
    assert all(r["times"] == first[r["name"]] for r in runs2 if r["name"] in first)
