import h5py
import numpy as np
import pytest

import ccd
from ccd.result import results_equal


def test_save_load_round_trip(tmp_path, olccd_result):
    path = olccd_result.save(tmp_path / "ol.h5")
    back = ccd.load(path)
    assert results_equal(back, olccd_result)
    assert back.design == olccd_result.design


def test_file_layout_is_documented_one(tmp_path, olccd_result):
    path = olccd_result.save(tmp_path / "ol.h5")
    with h5py.File(path) as f:
        assert f.attrs["format"] == "ccd-design" and f.attrs["format_version"] == 2
        assert f.attrs["method"] == "olccd" and f.attrs["problem"] == "dual_tank"
        for key in ("objective", "status", "ccd_version"):
            assert key in f.attrs
        assert f["problem"].attrs["c_p"] == 4.18
        assert [s.decode() for s in f["problem/state_names"][()]] == [
            "M_f", "M_r", "T_h", "T_c", "T_r"]
        assert f["problem/d_nominal"].shape == (100, 3)
        assert f["design/p"].shape == (4,) and f["design/x0"].shape == (5,)
        assert f["design/u0"].shape == (2,)
        assert f["trajectory/t"].shape == (101,) and f["trajectory/x"].shape == (101, 5)
        assert f["trajectory/u"].shape == (100, 2) and f["trajectory/d"].shape == (100, 3)
        assert "schedule" not in f
        assert f["policy"].attrs["kind"] == "open_loop" and f["policy/u"].shape == (100, 2)
        import json
        options = json.loads(f.attrs["options_json"])
        assert options["discretisation"]["method"] == "rk4" and options["max_iter"] == 3000


DATA = __import__("pathlib").Path(__file__).parent / "data"


def test_version_1_files_written_by_the_previous_format_still_load():
    """tests/data holds an OL CCD and an rCCD design saved by ccd with format_version 1."""
    ol = ccd.load(DATA / "v1_olccd.h5")
    assert ol.method == "olccd" and ol.policy.kind == "open_loop"
    assert np.array_equal(ol.policy.u, ol.u) and abs(ol.objective - 2.8123) < 1e-4
    rc = ccd.load(DATA / "v1_rccd.h5")
    assert rc.policy.kind == "affine" and rc.schedule.K.shape == (100, 2, 5)
    # a version-1 design deploys as it did: the schedule replays its own design run
    sim = ccd.simulate(rc, integrator="rk4")
    assert np.allclose(sim.x, rc.x, atol=1e-8) and sim.report.ok


def test_version_2_round_trip_keeps_the_policy(tmp_path):
    rc = ccd.load(DATA / "v1_rccd.h5")
    back = ccd.load(rc.save(tmp_path / "r.h5"))
    assert results_equal(back, rc)
    with h5py.File(tmp_path / "r.h5") as f:
        assert f.attrs["format_version"] == 2 and f["policy"].attrs["kind"] == "affine"
        assert set(f["policy"]) == {"c", "K", "x_e", "u_e"} and "schedule" not in f


def test_failed_save_leaves_no_file(tmp_path, olccd_result, monkeypatch):
    import ccd.result as mod

    def boom(f, r):
        f.create_group("design")
        raise RuntimeError("disk full")
    monkeypatch.setattr(mod, "_write", boom)
    target = tmp_path / "ol.h5"
    with pytest.raises(RuntimeError, match="disk full"):
        olccd_result.save(target)
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_failed_save_keeps_previous_file(tmp_path, olccd_result, monkeypatch):
    import ccd.result as mod
    target = olccd_result.save(tmp_path / "ol.h5")
    before = target.read_bytes()
    monkeypatch.setattr(mod, "_write", lambda f, r: (_ for _ in ()).throw(OSError("io")))
    with pytest.raises(OSError):
        olccd_result.save(target)
    assert target.read_bytes() == before


def test_load_rejects_other_files(tmp_path):
    other = tmp_path / "x.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something"
    with pytest.raises(ccd.CCDError, match="format 'something'"):
        ccd.load(other)
    (tmp_path / "t.txt").write_text("hi")
    with pytest.raises(ccd.CCDError, match="not an HDF5"):
        ccd.load(tmp_path / "t.txt")
    with pytest.raises(FileNotFoundError):
        ccd.load(tmp_path / "missing.h5")


def test_result_is_plain_data(olccd_result):
    import pickle
    back = pickle.loads(pickle.dumps(olccd_result))
    assert results_equal(back, olccd_result)
    assert isinstance(olccd_result.x, np.ndarray)


def test_text_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    from ccd.result import write_text_atomic
    path = write_text_atomic(tmp_path / "a.md", "first\n")
    assert path.read_text() == "first\n"

    class Boom(Exception):
        pass

    def fail(*a, **k):
        raise Boom
    monkeypatch.setattr("ccd.result.os.replace", fail)
    with pytest.raises(Boom):
        write_text_atomic(tmp_path / "a.md", "second\n")
    assert path.read_text() == "first\n"  # the old file stays whole, no temporary is left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.md"]
