"""Reliability at the edges (issue 10): every bad input a one-line error naming the field, no
design ever lost, a saved design always judged against the problem it was solved for.

docs/errors.md lists every class of bad input with its message; each class has a test here
that checks the error type and that the message names the field.
"""

import contextlib
import dataclasses
import json
import os
import runpy
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import ccd
from ccd import signals
from ccd.cli import main
from ccd.errors import (
    DesignFileError,
    MissingFileError,
    ProblemDefinitionError,
    ProblemMismatchError,
    UnknownNameError,
)
from ccd.methods.blackbox import BlockEvaluator
from ccd.rebuild import problem_for
from ccd.result import ProblemSummary, Status, results_equal

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"
PLANT = f"{ROOT / 'examples' / 'new_plant.py'}:make"   # the example plant as a file spec
FAST = {"start": "midpoint", "workers": 1}            # rCCD on msd: a second or two


@pytest.fixture(scope="module")
def msd():
    runpy.run_path(str(ROOT / "examples" / "new_plant.py"), run_name="example")
    return ccd.problems.get("msd")


@pytest.fixture(scope="module")
def rc_file(tmp_path_factory, dual_tank):
    """A dual-tank rCCD design in format 2 with every stored array (no solve: tests/data)."""
    r = ccd.load(DATA / "v1_rccd.h5")
    r = dataclasses.replace(r, problem=ProblemSummary.from_problem(dual_tank, {}))
    return r.save(tmp_path_factory.mktemp("rc") / "rccd.h5")


def one_line_error(capsys, argv, code=2) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


# ------------------------------------------------------------------ bad inputs, one line each
@pytest.mark.parametrize("argv, named", [
    (["solve", "dual_tank", "--method", "olccd", "--set", "dt=0"], "dt=0"),
    (["solve", "dual_tank", "--method", "olccd", "--set", "w_scale=[1,2]"], "w_scale=[1, 2]"),
    (["solve", "dual_tank", "--method", "olccd", "--set", "w_scal=1"], "Did you mean 'w_scale'"),
    (["solve", "dual_tank", "-o", "seed=true"], "search.seed = True"),
    (["solve", "dual_tank", "--seed", "99999999999999999999"], "search.seed = 9999"),
    (["solve", "dual_tank", "-o", "horizon=500"], "controller.horizon = 500; expected an int <= "
                                                  "n_steps = 100"),
    (["solve", "dual_tank", "-o", 'nomad="QUAD_MODEL_SEARCH true"'], "search.params"),
    (["solve", "dual_tank", "-o", 'nomad=["QUAD_MODEL_SEARH true"]'],
     "search.params[0] = 'QUAD_MODEL_SEARH true': unknown NOMAD parameter"),
    (["solve", "dual_tank", "-o", 'nomad=["MAX_BB_EVAL abc"]'],  # it segfaulted NOMAD
     "search.params[0] = 'MAX_BB_EVAL abc': NOMAD cannot run with it"),
    (["solve", "dual_tank", "--max-evals", "2147483648"], "search.max_evals = 2147483648; "
                                                         "expected an int <= 2147483647"),
    (["solve", "dual_tank", "-o", "block_size=2147483648"], "search.block_size = 2147483648"),
    (["solve", "dual_tank", "--workers", "100000"], "workers = 100000; expected an int <= 256"),
    (["solve", "dual_tank", "-o", "substeps=1000000"], "discretisation.substeps = 1000000; "
                                                      "expected an int <= 10000"),
    (["solve", "dual_tank", "-o", "lqr_r={\"m_x\": 1}"], "controller.lqr_r: 'm_x'"),
    (["solve", "dual_tank", "-o", "cost_r={\"m_f\": 0}"], "cost_r['m_f'] = 0"),
    (["solve", "dual_tank", "-o", "lqr_q={\"T_h\": 1e400}"], "lqr_q['T_h'] = inf"),
    (["solve", "dual_tank", "-o", "lqr_r={\"m_f\": 1"], "-o lqr_r={\"m_f\": 1: the value is not "
                                                       "valid JSON"),
    (["solve", "dual_tank", "-o", "constraint=binery"], "Did you mean 'binary'"),
    (["solve", "dual_tank", "-o", "start=midpont"], "Did you mean 'midpoint'"),
    (["solve", "dual_tank", "--method", "olccd", "-o", "ipopt={\"max_itr\": 5}"],
     "unknown IPOPT option 'max_itr'; expected one of IPOPT's"),
    (["solve", "dual_tank", "--method", "olccd", "-o", "ipopt={\"tol\": -1}"],
     "ipopt['tol'] = -1; expected"),
    (["solve", "dual_tank", "--method", "olccd", "-o", "profile=profil1"],
     "Did you mean 'profile1'"),
    (["solve", "dual_tank", "-o", "max_evals=2", "-o", "constraint=binary"], "max_evals = 2"),
    (["solve", "dual_tank", "-o", "seed=1", "--seed", "2"], "option seed is given twice"),
    (["solve", "dual_tank", "--resume", "/nonexistent/ck.json"], "option resume"),
    (["solve", "dual_tank", "--out", "/"], "--out = '/' is a folder"),
    (["certify", str(DATA / "v1_olccd.h5"), "--seed", "-1"], "--seed = -1; expected an int >= 0"),
    (["certify", str(DATA / "v1_olccd.h5"), "--draws", "0"], "--draws = 0; expected an int >= 1"),
    (["certify", str(DATA / "v1_olccd.h5"), "--draws", "many"], "argument --draws"),
    (["show", "/nonexistent/x.h5"], "no such result file"),
    (["simulate", str(DATA / "v1_olccd.h5"), "--profile", "profil2"], "Did you mean 'profile2'"),
])
def test_every_cli_failure_is_one_line_naming_the_field_with_status_2(capsys, argv, named):
    t0 = time.perf_counter()
    err = one_line_error(capsys, argv)
    assert err.startswith("ccd: error: ") and named in err, err
    assert time.perf_counter() - t0 < 10  # refused before any work (no solve ran)


def test_an_unwritable_out_is_refused_before_the_solve(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    err = one_line_error(capsys, ["solve", "dual_tank", "--method", "olccd", "--out",
                                  str(blocker / "ol.h5")])
    assert "--out" in err and "is a file, not a folder" in err


def test_an_unexpected_exception_is_an_internal_error_on_one_line(monkeypatch, capsys):
    def boom(*a, **k):
        raise ZeroDivisionError("float division by zero")
    monkeypatch.setattr(ccd, "load", boom)
    err = one_line_error(capsys, ["show", "x.h5"])
    assert err.startswith("ccd: internal error: ZeroDivisionError: float division by zero")
    assert "--debug" in err
    with pytest.raises(ZeroDivisionError):
        main(["--debug", "show", "x.h5"])


@pytest.mark.parametrize("call, error, named", [
    (lambda r, p: ccd.robustness(r, n=0, problem=p), ProblemDefinitionError, "n = 0"),
    (lambda r, p: ccd.robustness(r, n=True, problem=p), ProblemDefinitionError, "n = True"),
    (lambda r, p: ccd.robustness(r, n=10, threshold=float("nan"), problem=p),
     ProblemDefinitionError, "threshold = nan"),
    (lambda r, p: ccd.robustness(r, n=10, threshold=-1.0, problem=p), ProblemDefinitionError,
     "threshold = -1.0"),
    (lambda r, p: ccd.robustness(r, n=10, seed=-3, problem=p), ProblemDefinitionError,
     "seed = -3"),
    (lambda r, p: ccd.robustness(r, n=10, profile=np.zeros((3, 3)), problem=p),
     ProblemDefinitionError, "profile has shape (3, 3)"),
    (lambda r, p: ccd.simulate(r, disturbance=p.d_nominal - [10.0, 0, 0], problem=p,
                               integrator="rk4"),
     ProblemDefinitionError, "disturbance[0, Q_h] = -6.0 kW lies outside the declared range"),
    (lambda r, p: ccd.simulate(r, disturbance=np.full((100, 3), np.nan), problem=p),
     ProblemDefinitionError, "disturbance[0, Q_h] = nan; expected finite"),
    (lambda r, p: ccd.simulate(r, integrator="euler", problem=p), ProblemDefinitionError,
     "'euler'"),
])
def test_analysis_arguments_are_checked_by_type_and_range(call, error, named, dual_tank):
    r = ccd.load(DATA / "v1_rccd.h5")
    with pytest.raises(error) as info:
        call(r, dual_tank)
    assert named in str(info.value)


@pytest.mark.parametrize("options, named", [
    ({"seed": True}, "search.seed = True"),
    ({"seed": -1}, "search.seed = -1"),
    ({"horizon": 101}, "controller.horizon = 101"),
    ({"nomad": "DISPLAY_DEGREE 2"}, "search.params = 'DISPLAY_DEGREE 2'"),
    ({"lqr_q": {"T_x": 1.0}}, "lqr_q: 'T_x'; expected one of 'M_f'"),
    ({"lqr_r": {"m_f": float("inf")}}, "lqr_r['m_f'] = inf"),
    ({"backoff": {"T_hh": 0.1}}, "Did you mean 'T_h'"),
    ({"start": [1.0, 2.0]}, "start has 2 values; expected 11"),
    ({"checkpoint_every": 0}, "checkpoint_every = 0"),
])
def test_rccd_options_are_refused_before_any_work(options, named, dual_tank):
    t0 = time.perf_counter()
    with pytest.raises(ccd.CCDError) as info:
        ccd.solve(dual_tank, method="rccd", **options)
    assert named in str(info.value)
    assert time.perf_counter() - t0 < 2  # no OL start, no evaluation


def test_ipopt_options_are_checked_against_ipopts_own(dual_tank):
    with pytest.raises(UnknownNameError, match="Did you mean 'max_iter'"):
        ccd.solve(dual_tank, method="olccd", ipopt={"max_itr": 5})
    with pytest.raises(ProblemDefinitionError, match=r"ipopt\['mu_strategy'\] = 'fast'; "
                       r"expected one of 'monotone', 'adaptive'"):
        ccd.solve(dual_tank, method="olccd", ipopt={"mu_strategy": "fast"})
    with pytest.raises(ProblemDefinitionError, match=r"ipopt\['max_iter'\] = 'lots'; expected "
                                                     r"a number in 0 <= default 3000"):
        ccd.solve(dual_tank, method="olccd", ipopt={"max_iter": "lots"})
    with pytest.raises(ProblemDefinitionError, match=r"ipopt\['tol'\] = True"):
        ccd.solve(dual_tank, method="olccd", ipopt={"tol": True})


# ------------------------------------------------------------------ design files
def damaged(path: Path, tmp_path: Path, edit) -> Path:
    out = tmp_path / "damaged.h5"
    out.write_bytes(path.read_bytes())
    with h5py.File(out, "a") as f:
        edit(f)
    return out


@pytest.mark.parametrize("edit, named", [
    (lambda f: f.__delitem__("design"), "/design is missing"),
    (lambda f: f.__delitem__("design/x0"), "/design/x0 is missing"),
    (lambda f: (f.__delitem__("trajectory/x"), f.create_dataset("trajectory/x", data=np.zeros(
        (7, 5)))), "/trajectory/x has shape (7, 5); expected shape (101, 5)"),
    (lambda f: (f.__delitem__("design/p"), f.create_dataset("design/p", data=np.array(
        ["a", "b", "c", "d"], dtype=h5py.string_dtype()))), "/design/p has dtype object"),
    (lambda f: f["design/p"].__setitem__(0, np.nan), "/design/p holds a non-finite value"),
    (lambda f: f.attrs.__setitem__("stats_json", "{not json"), "@stats_json is not valid JSON"),
    (lambda f: f.attrs.__setitem__("format_version", "two"), "format_version 'two'"),
    (lambda f: f.attrs.__setitem__("format_version", 7), "format_version 7; this ccd reads"),
    (lambda f: f.attrs.__setitem__("status", "great"), "@status = 'great'; expected one of"),
    (lambda f: f["problem"].attrs.__setitem__("dt", -1.0), "/problem@dt = -1.0"),
    (lambda f: f["problem"].attrs.__setitem__("n_steps", np.arange(3)), "/problem@n_steps is "
                                                                        "an array"),
    (lambda f: f.__delitem__("policy"), "/policy is missing but the status is 'budget'"),
    (lambda f: f.__delitem__("policy/K"), "/policy/K is missing"),
    (lambda f: f["policy"].attrs.__setitem__("kind", "magic"), "'magic'"),
])
def test_a_damaged_file_is_a_design_file_error_naming_the_field(rc_file, tmp_path, edit, named):
    with pytest.raises(DesignFileError if "magic" not in named else UnknownNameError) as info:
        ccd.load(damaged(rc_file, tmp_path, edit))
    assert named in str(info.value), str(info.value)
    assert isinstance(info.value, ccd.CCDError) and not isinstance(info.value, KeyError) or \
        "magic" in named


def test_a_version_1_rccd_file_without_its_schedule_is_refused(tmp_path):
    path = damaged(DATA / "v1_rccd.h5", tmp_path, lambda f: f.__delitem__("schedule"))
    with pytest.raises(DesignFileError, match="/schedule is missing but the status is 'budget'"):
        ccd.load(path)


def test_load_raises_ccd_errors_not_builtin_ones(tmp_path):
    with pytest.raises(MissingFileError) as info:
        ccd.load(tmp_path / "missing.h5")
    assert isinstance(info.value, FileNotFoundError) and isinstance(info.value, ccd.CCDError)
    with pytest.raises(DesignFileError, match="is a folder"):
        ccd.load(tmp_path)


def test_a_file_locked_by_another_writer_says_so(rc_file, tmp_path):
    target = tmp_path / "locked.h5"
    target.write_bytes(rc_file.read_bytes())
    holder = subprocess.Popen([sys.executable, "-c", (
        "import h5py, sys, time\n"
        f"f = h5py.File({str(target)!r}, 'a')\n"
        "print('open', flush=True)\n"
        "sys.stdin.read()\n")], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        with pytest.raises(DesignFileError, match="locked by another writer"):
            ccd.load(target)
        with pytest.raises(DesignFileError, match="locked by another writer"):
            ccd.load(rc_file).save(target)
    finally:
        holder.stdin.close()
        holder.wait(10)


def test_files_honour_the_umask(rc_file, tmp_path):
    r = ccd.load(rc_file)
    old = os.umask(0o027)
    try:
        assert (r.save(tmp_path / "a.h5").stat().st_mode & 0o777) == 0o640
        os.umask(0o002)
        assert (r.save(tmp_path / "b.h5").stat().st_mode & 0o777) == 0o664
        from ccd.result import write_text_atomic
        assert (write_text_atomic(tmp_path / "c.txt", "x").stat().st_mode & 0o777) == 0o664
    finally:
        os.umask(old)


def test_an_interrupted_save_leaves_no_temporary_and_the_old_file(rc_file, tmp_path,
                                                                   monkeypatch):
    import ccd.result as mod
    target = tmp_path / "r.h5"
    target.write_bytes(rc_file.read_bytes())
    before = target.read_bytes()

    def interrupted(f, r):
        f.create_group("design")
        raise KeyboardInterrupt
    monkeypatch.setattr(mod, "_write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ccd.load(rc_file).save(target)
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5"]


def test_named_profiles_and_disturbance_ranges_are_stored(rc_file, dual_tank):
    r = ccd.load(rc_file)
    assert set(r.problem.profiles) == {"profile1", "profile2"}
    assert np.array_equal(r.problem.profiles["profile2"], dual_tank.profile("profile2"))
    assert np.array_equal(r.problem.d_lb, [0.0, -np.inf, 0.0])
    assert results_equal(ccd.load(r.save(rc_file.parent / "again.h5")), r)


# ------------------------------------------------------------------ judged against its problem
def replaced_design(rc_file, tmp_path, problem) -> Path:
    r = ccd.load(rc_file)
    return dataclasses.replace(r, problem=ProblemSummary.from_problem(problem, {})).save(
        tmp_path / "replaced.h5")


def test_a_design_of_a_replaced_problem_is_certified_against_its_own_w_or_refused(
        rc_file, tmp_path, dual_tank, capsys):
    small = dual_tank.replace(w_lb=0.1 * dual_tank.w_lb, w_ub=0.1 * dual_tank.w_ub)
    path = replaced_design(rc_file, tmp_path, small)
    r = ccd.load(path)
    for call in (lambda: ccd.robustness(r, n=20), lambda: ccd.adversarial(r),
                 lambda: ccd.simulate(r, integrator="rk4")):
        with pytest.raises(ProblemMismatchError, match=r"differs from the problem rebuilt "
                           r"from 'dual_tank' in w_lb: stored \[-0.04, -0.1, -2e-05\], "
                           r"rebuilt \[-0.4, -1, -0.0002\] \(and 1 more: w_ub\)"):
            call()
    err = one_line_error(capsys, ["certify", str(path), "--draws", "20"])
    assert "in w_lb" in err and "--stored" in err
    # with the file's arrays, or the problem given: the design's own W, never the registry's
    own = ccd.robustness(r, n=100, problem=problem_for(r, stored=True))
    assert np.array_equal(problem_for(r, stored=True).w_ub, small.w_ub)
    given = ccd.robustness(r, n=100, problem=small)
    assert np.array_equal(own.worst_per_draw, given.worst_per_draw)
    registry = ccd.robustness(r, n=100, problem=dual_tank)
    assert own.worst < registry.worst  # W x 0.1 is an easier certificate than W
    assert main(["certify", str(path), "--draws", "100", "--stored"]) in (0, 1)
    assert f"worst {own.worst:+.3g}" in capsys.readouterr().out


def test_bounds_edited_in_the_file_are_a_mismatch_naming_the_field(rc_file, tmp_path):
    def edit(f):
        f["problem/x_ub"][2] = 49.0
    r = ccd.load(damaged(rc_file, tmp_path, edit))
    with pytest.raises(ProblemMismatchError, match=r"in x_ub: stored \[10, 10, 49, 50, 50\], "
                       r"rebuilt \[10, 10, 50, 50, 50\]"):
        ccd.simulate(r, integrator="rk4")
    assert problem_for(r, stored=True).ub("states")[2] == 49.0


def test_a_profile_stored_differently_is_a_mismatch_naming_step_and_signal(rc_file, tmp_path):
    def edit(f):
        f["problem/profiles"][0, 3, 0] = 5.5
    r = ccd.load(damaged(rc_file, tmp_path, edit))
    with pytest.raises(ProblemMismatchError, match=r"profiles: \['profile1'\] 1 of 300 values, "
                       r"first \[3, Q_h\]: stored 5.5, rebuilt 4.4"):
        problem_for(r)


def test_an_explicit_problem_is_used_as_given_but_must_fit_the_design(rc_file, msd, dual_tank):
    r = ccd.load(rc_file)
    assert problem_for(r, dual_tank) is dual_tank
    with pytest.raises(ProblemMismatchError, match="the design has 4 design parameters .p.; "
                                                   "the problem 'msd' has 2"):
        ccd.simulate(r, problem=msd)


def test_a_file_whose_plant_is_gone_still_shows_and_plots(rc_file, tmp_path, capsys):
    r = ccd.load(rc_file)
    gone = dataclasses.replace(r.problem, source=str(tmp_path / "moved.py") + ":make")
    path = dataclasses.replace(r, problem=gone).save(tmp_path / "orphan.h5")
    assert main(["show", str(path)]) == 0
    out = capsys.readouterr().out
    assert "M_r,0" in out and "cannot be rebuilt from" in out
    assert main(["plot", str(path), "--out", str(tmp_path / "o.png")]) == 0
    assert (tmp_path / "o.png").stat().st_size > 10_000
    capsys.readouterr()
    err = one_line_error(capsys, ["simulate", str(path)])
    assert "cannot be rebuilt from" in err and "--problem" in err
    assert main(["simulate", str(path), "--problem", "dual_tank", "--integrator", "rk4"]) == 0


# ------------------------------------------------------------------ no design is ever lost
def test_a_failed_solve_leaves_the_old_file_byte_for_byte(tmp_path, capsys, msd):
    out = tmp_path / "ol.h5"
    assert main(["-q", "solve", PLANT, "--method", "olccd", "--out", str(out)]) == 0
    before = out.read_bytes()
    capsys.readouterr()
    assert main(["-q", "solve", PLANT, "--method", "olccd", "-o", "max_iter=1", "--out",
                 str(out)]) == 1
    text = capsys.readouterr().out
    assert f"kept the existing {out}" in text and "--force" in text
    assert out.read_bytes() == before
    beside = tmp_path / "ol.failed.h5"
    assert ccd.load(beside).status is Status.FAILED
    # --force lets it replace the file; a good solve always does
    assert main(["-q", "solve", PLANT, "--method", "olccd", "-o", "max_iter=1", "--force",
                 "--out", str(out)]) == 1
    assert ccd.load(out).status is Status.FAILED


def test_budget_is_exact(msd):
    for constraint in ("graded", "binary"):
        r = ccd.solve(msd, method="rccd", max_evals=30, constraint=constraint, **FAST)
        assert r.stats["evaluations"] <= 30, (constraint, r.stats["evaluations"])
        assert r.stats["trace"] and max(t[0] for t in r.stats["trace"]) <= 30
    r = ccd.solve(msd, method="rccd", max_evals=30, **FAST)
    assert r.stats["evaluations"] == 30  # block size 8: the last block is cut at 30


def test_a_resumed_run_equals_an_uninterrupted_run(tmp_path, msd, monkeypatch):
    full = ccd.solve(msd, method="rccd", max_evals=30, **FAST)
    record = BlockEvaluator.record

    def stop_after_13(self, *args, **kwargs):
        out = record(self, *args, **kwargs)
        if len(self.history) == 13:
            signals.request("test stop")  # as SIGTERM would: the next block stops the run
        return out
    ck = tmp_path / "run.ckpt"
    with monkeypatch.context() as m:
        m.setattr(BlockEvaluator, "record", stop_after_13)
        cut = ccd.solve(msd, method="rccd", max_evals=30, checkpoint=str(ck),
                        checkpoint_every=4, **FAST)
    assert cut.status is Status.INTERRUPTED and cut.stats["interrupted_by"] == "test stop"
    saved = json.loads(ck.read_text())
    done = cut.stats["evaluations"]  # the blocks completed when the stop came
    assert saved["format"] == "ccd-checkpoint" and saved["evaluations"] == done
    assert 13 <= done < 30
    resumed = ccd.solve(msd, method="rccd", max_evals=30, resume=str(ck), **FAST)
    assert resumed.stats["checkpoint"]["replayed"] == done
    assert resumed.status is full.status and resumed.objective == full.objective
    for key in ("p", "x0", "u0", "x", "u"):
        assert np.array_equal(getattr(resumed, key), getattr(full, key)), key
    assert resumed.stats["evaluations"] == full.stats["evaluations"] == 30
    assert [t[::2] for t in resumed.stats["trace"]] == [t[::2] for t in full.stats["trace"]]
    assert json.loads(ck.read_text())["evaluations"] == 30  # it went on checkpointing there


def test_a_checkpoint_of_other_options_or_another_problem_is_refused(tmp_path, msd, dual_tank):
    ck = tmp_path / "run.ckpt"
    ccd.solve(msd, method="rccd", max_evals=8, checkpoint=str(ck), **FAST)
    with pytest.raises(ProblemDefinitionError, match="option checkpoint = .* exists; pass "
                                                     "resume"):
        ccd.solve(msd, method="rccd", max_evals=8, checkpoint=str(ck), **FAST)
    with pytest.raises(ProblemDefinitionError, match="written with option search.seed = 0; "
                                                     "this run has 3"):
        ccd.solve(msd, method="rccd", max_evals=8, resume=str(ck), seed=3, **FAST)
    with pytest.raises(ProblemDefinitionError, match="written for another problem"):
        ccd.solve(msd.replace(w_ub=2 * msd.w_ub), method="rccd", max_evals=8,
                  resume=str(ck), **FAST)
    (tmp_path / "bad.ckpt").write_text("{ no")
    with pytest.raises(ccd.CCDError, match="not a readable checkpoint"):
        ccd.solve(msd, method="rccd", max_evals=8, resume=str(tmp_path / "bad.ckpt"), **FAST)
    # written before the option tube_kernel (no such key): its runs had numpy's margins
    doc = json.loads(ck.read_text())
    assert doc["options"].pop("controller.tube_kernel") is False  # the horizon tube: none
    (tmp_path / "old.ckpt").write_text(json.dumps(doc))
    resumed = ccd.solve(msd, method="rccd", max_evals=8, resume=str(tmp_path / "old.ckpt"),
                        **FAST)
    assert resumed.stats["checkpoint"]["replayed"] == 8
    mission = tmp_path / "mission.ckpt"
    ccd.solve(msd, method="rccd", max_evals=8, checkpoint=str(mission), tube="mission",
              calibrate=0, **FAST)
    if json.loads(mission.read_text())["options"]["controller.tube_kernel"]:  # (AVX2 here)
        with pytest.raises(ProblemDefinitionError, match="its default follows compile"):
            ccd.solve(msd, method="rccd", max_evals=8, resume=str(mission), tube="mission",
                      calibrate=0, tube_kernel=False, **FAST)


def test_sigterm_during_rccd_saves_an_interrupted_design(tmp_path):
    """As ``timeout`` does: SIGTERM to the whole process group, workers included."""
    out, ck = tmp_path / "r.h5", tmp_path / "r.ckpt"
    cmd = [sys.executable, "-m", "ccd.cli", "solve", PLANT, "--method", "rccd",
           "--max-evals", "100000", "-o", 'start="midpoint"', "-o", "min_frame=1e-12",
           "--workers", "2", "--out", str(out), "--checkpoint", str(ck),
           "--checkpoint-every", "8"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 40
        while not ck.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert ck.exists(), proc.communicate()
        os.killpg(proc.pid, signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    assert "Traceback" not in stderr and "stopped by SIGTERM" in stderr, stderr
    r = ccd.load(out)
    assert r.status is Status.INTERRUPTED and r.stats["interrupted_by"] == "SIGTERM"
    assert r.stats["evaluations"] >= 8 and r.policy is not None
    with pytest.raises(ProcessLookupError):  # no worker is left behind
        os.killpg(proc.pid, 0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.ckpt", "r.h5"]  # no temporaries
    assert json.loads(ck.read_text())["evaluations"] >= r.stats["evaluations"] - 8


def test_show_into_a_closed_pipe_prints_no_error(rc_file):
    proc = subprocess.run(f"{sys.executable} -m ccd.cli show {rc_file} | head -1", shell=True,
                          capture_output=True, text=True, timeout=60)
    assert proc.stdout.startswith("rccd design of 'dual_tank'") and proc.stderr == ""


# ------------------------------------------------------------------ progress
def test_progress_in_a_log_is_a_line_per_tenth(capsys):
    import io

    from ccd.progress import LineProgress, bar
    log = io.StringIO()
    p = bar(100, "rccd", "eval", stream=log)
    assert isinstance(p, LineProgress)
    for _ in range(100):
        p.update(1)
        p.set_postfix(best="2.8190")
    p.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 10 and lines[-1].startswith("rccd: 100/100 eval (100%)")
    assert "best=2.8190" in lines[-1]

    class Terminal(io.StringIO):
        def isatty(self):
            return True
    from tqdm import tqdm
    t = bar(10, "rccd", "eval", stream=Terminal())
    assert isinstance(t, tqdm)
    t.close()


def test_a_polled_wait_takes_a_signal_at_its_next_look_not_inside_a_finalizer(monkeypatch):
    """A signal that arrives while a finalizer runs, during a pool's
    wait: inside ``signals.polled`` it is only recorded and the wait's ``check`` raises it;
    raised at once, the finalizer would have swallowed it (an 'Exception ignored' traceback
    on stderr, the run's one flaky failure)."""
    ignored = []
    monkeypatch.setattr(sys, "unraisablehook", ignored.append)

    class SignalledWhileCollected:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)  # the handler runs here, inside the finalizer

    for polled in (True, False):
        ignored.clear()
        with signals.handled(), signals.interruptible():
            wait = signals.polled() if polled else contextlib.nullcontext()
            try:
                with wait:
                    SignalledWhileCollected()  # dropped at once: its finalizer runs
                    signals.check()
                raised = None
            except KeyboardInterrupt as exc:
                raised = str(exc)
            finally:
                signals.clear()
        if polled:
            assert raised == "SIGTERM" and not ignored
        else:  # what the pool's wait did before: the finalizer swallows it
            assert len(ignored) == 1 and ignored[0].exc_type is KeyboardInterrupt
            assert raised == "SIGTERM"  # (check() still finds the request)


def test_a_worker_s_error_ends_the_run_with_that_error_not_a_crash(tmp_path):
    """An exception raised while NOMAD waits for a block (a worker that refuses the options
    it is given, here tube_kernel on a machine that cannot build it) must not cross NOMAD's
    C++ callback, where it crashed the process (a segfault) or hung it: the search stops and
    ccd.solve raises it."""
    script = tmp_path / "run.py"
    script.write_text(
        "import threading, concurrent.futures as cf\n"
        "import ccd, ccd.control.rmpc as rmpc\n"
        "from ccd.errors import CCDError\n"
        "real = rmpc.resolve_tube_kernel\n"
        "def refused(options):\n"
        "    if threading.current_thread() is not threading.main_thread() and "
        "options.tube_kernel:\n"
        "        raise CCDError('option tube_kernel = True, but on worker (simulated)')\n"
        "    return real(options)\n"
        "rmpc.resolve_tube_kernel = refused\n"
        "with cf.ThreadPoolExecutor(2) as pool:\n"
        "    try:\n"
        "        ccd.solve(ccd.problems.get('dual_tank'), method='rccd', tube='mission',\n"
        "                  tube_kernel=True, max_evals=4, start='midpoint', calibrate=0,\n"
        "                  executor=pool, progress=False)\n"
        "    except CCDError as exc:\n"
        "        print('raised:', exc)\n")
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "raised: option tube_kernel = True, but on worker (simulated)" in proc.stdout
    assert "Exception ignored" not in proc.stderr, proc.stderr[-2000:]
