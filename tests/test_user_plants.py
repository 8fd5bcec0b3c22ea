"""User plants: a file, a module or an installed entry point, through the API and the CLI."""

import textwrap
from pathlib import Path

import pytest

import ccd
from ccd import problems
from ccd.cli import main

# A one-state plant, modelled on examples/new_plant.py: x' = (-x + g u + d) / 2, J = g.
TINY = textwrap.dedent('''
    """A tiny first-order plant."""
    import numpy as np

    from ccd.model.problem import Problem, Signal


    def dynamics(x, u, d, p):
        return [(-x[0] + p[0] * u[0] + d[0]) / 2.0]


    def objective(p, x0):
        return p[0]


    def make(*, n_steps: int = 10, dt: float = 0.5, name: str = "tiny"):
        return Problem(
            name=name,
            states=(Signal("x", "m", -1.0, 1.0, init_lb=0.0, init_ub=0.0),),
            inputs=(Signal("u", "N", -1.0, 1.0),),
            disturbances=(Signal("f", "N"),),
            params=(Signal("g", "m/N", 0.5, 2.0),),
            dynamics=dynamics, objective=objective, dt=dt, n_steps=n_steps,
            d_nominal=np.full((n_steps, 1), 0.3), w_lb=np.array([-0.05]),
            w_ub=np.array([0.05]), profiles={"high": np.full((n_steps, 1), 0.35)},
            description="Tiny first-order plant (test).",
        )


    def not_a_problem():
        return 42
''')


@pytest.fixture
def plant_file(tmp_path):
    path = tmp_path / "tiny_plant.py"
    path.write_text(TINY)
    return path


@pytest.fixture
def registry(monkeypatch):
    """An isolated copy of the registry (names registered by a test do not leak)."""
    monkeypatch.setattr(problems, "_REGISTRY", dict(problems._REGISTRY))
    return problems._REGISTRY


def _dist_info(root: Path, module: str, entry: str, name: str = "tinyplant") -> None:
    info = root / f"{name}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[ccd.problems]\n{entry} = {module}:make\n")


# ------------------------------------------------------------------ API


def test_file_spec_relative_is_recorded_absolute(plant_file, monkeypatch):
    monkeypatch.chdir(plant_file.parent)
    p = problems.get("tiny_plant.py:make", n_steps=8)
    assert p.name == "tiny" and p.n_steps == 8
    assert p.source == f"{plant_file}:make" and Path(p.source.split(":")[0]).is_absolute()
    assert p.build_options == {"n_steps": 8}
    # the same file again: the module is reused, the problem is fresh
    again = problems.get(f"{plant_file}:make")
    assert again.source == p.source and again.n_steps == 10


def test_file_edited_between_calls_is_loaded_again(plant_file):
    assert problems.get(f"{plant_file}:make").description.startswith("Tiny")
    plant_file.write_text(TINY.replace("Tiny first-order plant (test).", "Edited plant."))
    assert problems.get(f"{plant_file}:make").description == "Edited plant."


def test_module_spec(tmp_path, monkeypatch):
    (tmp_path / "tinyplant_mod.py").write_text(TINY)
    monkeypatch.syspath_prepend(str(tmp_path))
    p = problems.get("tinyplant_mod:make", dt=0.25)
    assert p.source == "tinyplant_mod:make" and p.dt == 0.25 and p.build_options == {"dt": 0.25}


def test_entry_point_is_listed_and_loaded_lazily(tmp_path, monkeypatch, capsys):
    import sys
    (tmp_path / "tinyplant_ep.py").write_text(TINY)
    _dist_info(tmp_path, "tinyplant_ep", "tinyplant")
    assert "tinyplant" not in problems.names()
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "tinyplant" in problems.names() and "dual_tank" in problems.names()
    assert "tinyplant_ep" not in sys.modules  # listing does not import the package
    p = problems.get("tinyplant", n_steps=6)
    assert p.source == "tinyplant" and p.n_steps == 6 and p.build_options == {"n_steps": 6}
    assert problems.describe("tinyplant") == "Tiny first-order plant (test)."
    assert main(["problems"]) == 0
    assert "tinyplant" in capsys.readouterr().out
    # a near miss suggests the entry point too
    with pytest.raises(ccd.UnknownNameError, match="Did you mean 'tinyplant'"):
        problems.get("tinyplnt")


def test_broken_entry_point_is_one_line(tmp_path, monkeypatch, capsys):
    _dist_info(tmp_path, "no_such_module_xyz", "brokenplant", name="brokenplant")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ccd.ProblemDefinitionError,
                       match="'brokenplant'.*no_such_module_xyz:make.*ModuleNotFoundError"):
        problems.get("brokenplant")
    # `ccd problems` still lists the others
    assert main(["problems"]) == 0
    out = capsys.readouterr().out
    assert "dual_tank" in out and "brokenplant" in out and "cannot be built" in out


@pytest.mark.parametrize(("source", "factory", "match"), [
    ("def make(:\n", "make", r"loading .*tiny_plant.py failed with SyntaxError"),
    ("import no_such_module_abc\n", "make", "failed with ModuleNotFoundError"),
    (TINY, "nope", r"has no factory 'nope'; functions defined: dynamics, make, "),
    (TINY, "not_a_problem", "the factory returned a int; expected a ccd Problem"),
    (TINY.replace("n_steps=n_steps,", "n_steps=0,"), "make", "n_steps = 0; expected"),
    (TINY.replace("name=name,", "name=name, unknown_field=1,"), "make",
     "factory failed with TypeError"),
])
def test_broken_user_plants_are_one_line_errors(tmp_path, source, factory, match):
    path = tmp_path / "tiny_plant.py"
    path.write_text(source)
    spec = f"{path}:{factory}"
    with pytest.raises(ccd.ProblemDefinitionError, match=match) as info:
        problems.get(spec)
    message = str(info.value)
    assert "\n" not in message and repr(spec) in message


def test_other_bad_specs(tmp_path):
    with pytest.raises(ccd.ProblemDefinitionError, match="no such file"):
        problems.get(f"{tmp_path}/missing.py:make")
    with pytest.raises(ccd.ProblemDefinitionError,
                       match="importing module 'no_such_pkg_q.plant' failed"):
        problems.get("no_such_pkg_q.plant:make")
    with pytest.raises(ccd.ProblemDefinitionError, match="expected 'plant.py:make'"):
        problems.get("plant.py")
    with pytest.raises(ccd.ProblemDefinitionError, match="not 'FILE.py:FACTORY'"):
        problems.get("plant.py:")
    with pytest.raises(ccd.UnknownNameError, match="Did you mean 'dual_tank'"):
        problems.get("dual_tnk")


def test_unknown_override_of_a_user_plant(plant_file):
    with pytest.raises(TypeError, match="no override 'n_step'"):
        problems.get(f"{plant_file}:make", n_step=3)


def test_register_twice_needs_replace(plant_file, registry):
    first = problems.resolve(f"{plant_file}:make")[1]
    problems.register("tiny_reg", first)
    problems.register("tiny_reg", first)  # the same factory again: fine
    with pytest.raises(ccd.ProblemDefinitionError, match="already registered"):
        problems.register("tiny_reg", lambda: None)
    problems.register("tiny_reg", problems.resolve("dual_tank")[1], replace=True)
    assert problems.get("tiny_reg").name == "dual_tank"


def test_saved_design_rebuilds_its_file_plant(plant_file, tmp_path, monkeypatch):
    from ccd.analysis.simulate import problem_of
    monkeypatch.chdir(plant_file.parent)
    r = ccd.solve("tiny_plant.py:make", method="olccd")
    assert r.status.ok and r.problem.source == f"{plant_file}:make"
    loaded = ccd.load(r.save(tmp_path / "f.h5"))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert problem_of(loaded).source == f"{plant_file}:make"
    assert ccd.simulate(loaded, "high").report.ok


# ------------------------------------------------------------------ command line


def test_cli_file_plant_olccd_round_trip(plant_file, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["solve", "tiny_plant.py:make", "--method", "olccd", "--set", "n_steps=12",
                 "--out", "f.h5"]) == 0
    assert "saved f.h5" in capsys.readouterr().out
    assert ccd.load("f.h5").problem.options == {"n_steps": 12}
    assert main(["show", "f.h5"]) == 0
    assert "olccd design of 'tiny'" in capsys.readouterr().out
    assert main(["simulate", "f.h5", "--profile", "high"]) == 0
    assert "all constraints hold" in capsys.readouterr().out
    assert main(["certify", "f.h5", "--draws", "20"]) == 0
    assert "0/20 draws" in capsys.readouterr().out
    assert main(["plot", "f.h5"]) == 0
    assert "wrote f.png" in capsys.readouterr().out
    assert (tmp_path / "f.png").stat().st_size > 10_000


def test_cli_module_plant(tmp_path, monkeypatch, capsys):
    (tmp_path / "tinyplant_cli.py").write_text(TINY)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "m.h5"
    assert main(["solve", "tinyplant_cli:make", "--method", "olccd", "--out", str(out)]) == 0
    assert ccd.load(out).problem.source == "tinyplant_cli:make"
    assert main(["simulate", str(out)]) == 0
    assert main(["plot", str(out), "--profile", "high", "--out", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_cli_errors_of_user_plants_are_one_line(tmp_path, capsys):
    path = tmp_path / "tiny_plant.py"
    path.write_text(TINY)
    assert main(["solve", f"{path}:nope", "--method", "olccd"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has no factory 'nope'" in err


def test_cli_file_plant_rccd_and_certify(tmp_path, monkeypatch, capsys):
    # a free initial state (with x0 fixed, lb == ub, NOMAD crashed at commit d480c2e)
    plant_file = tmp_path / "tiny_free.py"
    plant_file.write_text(TINY.replace("init_lb=0.0, init_ub=0.0", "init_lb=-0.1, init_ub=0.1"))
    monkeypatch.chdir(tmp_path)
    code = main(["-q", "solve", f"{plant_file.name}:make", "--method", "rccd",
                 "-o", "max_evals=16", "-o", "workers=1", "--out", "r.h5"])
    assert code == 0, capsys.readouterr()
    r = ccd.load("r.h5")
    assert r.method == "rccd" and r.schedule is not None
    assert r.problem.source == f"{plant_file}:make"
    capsys.readouterr()
    assert main(["certify", "r.h5", "--draws", "20"]) in (0, 1)
    out = capsys.readouterr().out
    assert "/20 draws" in out and "adversarial:" in out
