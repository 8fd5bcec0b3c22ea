"""ccd.plot: the generic figure of any problem's designs, and `ccd plot`."""

import math

import numpy as np
import pytest

import ccd
from ccd.cli import main
from ccd.model.problem import Problem, Signal


def _two_state(*, n_steps: int = 10):
    """x1' = -x1 + u + d, x2' = x1; x2 has no upper bound (it must not be drawn)."""
    return Problem(
        name="two_state",
        states=(Signal("x1", "m", -1.0, 1.0, init_lb=0.0, init_ub=0.0),
                Signal("x2", "m s", -5.0, math.inf, init_lb=0.0, init_ub=0.0)),
        inputs=(Signal("u", "N", -1.0, 1.0),),
        disturbances=(Signal("d", "N"),),
        params=(Signal("g", "", 0.5, 2.0),),
        dynamics=lambda x, u, d, p: [-x[0] + p[0] * u[0] + d[0], x[0]],
        objective=lambda p, x0: p[0], dt=0.5, n_steps=n_steps,
        d_nominal=np.full((n_steps, 1), 0.2), w_lb=np.array([-0.05]), w_ub=np.array([0.05]),
    )


@pytest.fixture(scope="module")
def small():
    return ccd.solve(_two_state(), method="olccd")


def _red_dashed(ax):
    return [ln for ln in ax.get_lines() if ln.get_color() == "red" and ln.get_linestyle() == "--"]


def _check_png(path, min_size=10_000):
    assert path.exists() and path.stat().st_size > min_size
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in path.parent.iterdir() if p.name.startswith(".")] == []


def test_dual_tank_design(tmp_path, olccd_result):
    out = tmp_path / "figs" / "ol.png"
    fig = ccd.plot(olccd_result, out=out)
    _check_png(out, 50_000)
    s = olccd_result.problem
    assert len(fig.axes) == len(s.state_names) + len(s.input_names) + len(s.disturbance_names)
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels[:3] == ["M_f (kg)", "M_r (kg)", "T_h (C)"] and "Q_h (kW)" in labels
    # T_h's bounds 45 and 50 C as red dashed lines; the x axis is shared and in s
    assert sorted(ln.get_ydata()[0] for ln in _red_dashed(fig.axes[2])) == [45.0, 50.0]
    assert all(ax.get_shared_x_axes().joined(fig.axes[0], ax) for ax in fig.axes)
    assert {ax.get_xlabel() for ax in fig.axes} == {"", "time (s)"}
    assert len(fig.legends) == 1
    fig.canvas.draw()
    import matplotlib.text
    sizes = [t.get_fontsize() for t in fig.findobj(matplotlib.text.Text) if t.get_text()]
    assert min(sizes) >= 8


def test_several_designs_on_a_profile(tmp_path, olccd_result):
    with pytest.warns(RuntimeWarning, match="did not converge"):
        other = ccd.solve(ccd.problems.get("dual_tank"), method="olccd", max_iter=15)
    fig = ccd.plot([olccd_result, other], profile="profile1", labels=["OL", "OL short"],
                   out=tmp_path / "two.png")
    _check_png(tmp_path / "two.png")
    colours = {ln.get_color() for ln in fig.axes[2].get_lines()} - {"red"}
    assert len(colours) == 2
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert texts[:2] == ["OL", "OL short"] and "bounds" in texts
    assert fig.get_suptitle() == "dual_tank: deployed on profile 'profile1'"


def test_tiny_user_plant(tmp_path, small, olccd_result):
    fig = ccd.plot(small, out=tmp_path / "small.png")
    _check_png(tmp_path / "small.png")
    assert len(fig.axes) == 2 + 1 + 1
    # infinite bounds are skipped: x1 has two bound lines, x2 one, the input two
    assert [len(_red_dashed(ax)) for ax in fig.axes[:3]] == [2, 1, 2]
    assert fig.axes[0].get_ylabel() == "x1 (m)" and fig.axes[1].get_ylabel() == "x2 (m s)"
    dual = ccd.plot(olccd_result)
    assert np.prod(dual.get_size_inches()) > 2 * np.prod(fig.get_size_inches())  # 10 vs 4


def test_user_plant_from_a_file_deployed(tmp_path):
    plant = tmp_path / "plant.py"
    plant.write_text(_FILE_PLANT)
    r = ccd.solve(f"{plant}:make", method="olccd")
    fig = ccd.plot(r, profile="nominal", out=tmp_path / "dep.png")
    _check_png(tmp_path / "dep.png")
    assert len(fig.axes) == 3


_FILE_PLANT = '''
import numpy as np
from ccd.model.problem import Problem, Signal


def make(*, n_steps: int = 10):
    return Problem(
        name="file_plant", states=(Signal("x", "K", -1.0, 1.0, init_lb=0.0, init_ub=0.0),),
        inputs=(Signal("u", "kW", -1.0, 1.0),), disturbances=(Signal("q", "kW"),),
        params=(Signal("c", "kJ/K", 1.0, 2.0),),
        dynamics=lambda x, u, d, p: [(u[0] + d[0]) / p[0]], objective=lambda p, x0: p[0],
        dt=1.0, n_steps=n_steps, d_nominal=np.full((n_steps, 1), 0.1),
        w_lb=np.array([-0.01]), w_ub=np.array([0.01]))
'''


def test_bad_arguments(small, olccd_result):
    with pytest.raises(ccd.ProblemDefinitionError, match="results is empty"):
        ccd.plot([])
    with pytest.raises(ccd.ProblemDefinitionError, match="results\\[0\\] is a str"):
        ccd.plot(["ol.h5"])
    with pytest.raises(ccd.ProblemDefinitionError, match="labels has 2 entries; expected 1"):
        ccd.plot(small, labels=["a", "b"])
    with pytest.raises(ccd.ProblemDefinitionError, match="results\\[1\\] has states"):
        ccd.plot([olccd_result, small])
    with pytest.raises(ccd.UnknownNameError, match="Did you mean 'profile1'"):
        ccd.plot(olccd_result, profile="profil1")


def test_cli_plot(tmp_path, olccd_result, capsys):
    a = olccd_result.save(tmp_path / "a.h5")
    b = olccd_result.save(tmp_path / "b.h5")
    assert main(["plot", str(a), str(b)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'a.png'}"
    _check_png(tmp_path / "a.png")
    out = tmp_path / "sub" / "p1.png"
    assert main(["plot", str(a), "--profile", "profile1", "--out", str(out)]) == 0
    _check_png(out)
    assert main(["plot", str(a), "--profile", "profil1"]) == 2
    assert "Did you mean 'profile1'" in capsys.readouterr().err


def test_robustness_figure_is_generic(tmp_path, small):
    from ccd.plot import robustness_figure
    rep = ccd.robustness(small, n=10, seed=0, problem=_two_state())
    path = robustness_figure(tmp_path / "rob.png", {"small": rep})
    _check_png(path)
