import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np

import ccd

ROOT = Path(__file__).resolve().parents[1]


def test_new_plant_example_registers_and_solves():
    ns = runpy.run_path(str(ROOT / "examples" / "new_plant.py"), run_name="example")
    assert "msd" in ccd.problems.names()
    r = ccd.solve("msd", method="olccd")
    assert r.status is ccd.Status.SUCCESS
    # the spring has to carry the 1 N push beyond the 0.3 N actuator: k > 1 N/m is co-designed
    assert 1.5 < r.design["k"] < 50
    assert np.max(np.abs(r.x[:, 0])) <= 0.05 + 1e-7
    assert callable(ns["make"])


def test_new_plant_example_runs_olccd_rccd_and_the_mission_tube():
    """The example plant (fixed initial state, one input) through OL CCD, rCCD as in the paper
    and rCCD with the mission tube, each certified on 200 draws inside W."""
    run = subprocess.run([sys.executable, str(ROOT / "examples" / "new_plant.py"),
                          "--max-evals", "60"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]  # the example's traceback, if any
    out = run.stdout
    assert "J*" in out and "OL CCD: status success" in out
    lines = {line.split(":")[0]: line for line in out.splitlines() if ": status " in line}
    assert set(lines) == {"OL CCD", "rCCD", "rCCD mission"}
    for label in ("rCCD", "rCCD mission"):
        assert "status budget" in lines[label] or "status success" in lines[label]
    # the mission tube's design holds every draw; the open loop fails many
    assert lines["rCCD mission"].endswith(" 0/200 draws inside W leave a bound")
    assert not lines["OL CCD"].endswith(" 0/200 draws inside W leave a bound")


def test_w_sweep_example_writes_its_summary_and_figure(tmp_path):
    import json
    out = tmp_path / "sweep"
    subprocess.run([sys.executable, str(ROOT / "examples" / "w_sweep.py"), "--scales", "0.5",
                    "--max-evals", "16", "--draws", "20", "--out", str(out)],
                   capture_output=True, text=True, timeout=600, check=True)
    rows = json.loads((out / "summary.json").read_text())
    assert [r["w_scale"] for r in rows] == [0.5]
    assert rows[0]["olccd"]["status"] == "success" and "violating" in rows[0]["olccd"]
    assert (out / "w_sweep.png").stat().st_size > 10_000
    assert {p.name for p in out.glob("*.h5")} >= {"olccd_w0.5.h5", "rccd_w0.5.h5"}
