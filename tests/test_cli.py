import ccd
from ccd.cli import main


def test_problems_lists_dual_tank(capsys):
    assert main(["problems"]) == 0
    assert "dual_tank" in capsys.readouterr().out


def test_solve_and_show(tmp_path, capsys):
    out = tmp_path / "ol.h5"
    assert main(["solve", "dual_tank", "--method", "olccd", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "C_c" in text and "J*" in text and "2.81" in text
    assert ccd.load(out).method == "olccd"
    assert main(["show", str(out)]) == 0
    assert "M_r,0" in capsys.readouterr().out


def test_errors_are_one_line_and_nonzero(capsys):
    assert main(["solve", "dual_tnk", "--method", "olccd"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Did you mean 'dual_tank'" in err
    assert main(["solve", "dual_tank", "--method", "olccd", "-o", "bogus=1"]) == 2
    assert "unknown option 'bogus'" in capsys.readouterr().err
    assert main(["show", "/nonexistent/x.h5"]) == 2


def test_simulate_prints_the_report_and_flags_violations(tmp_path, capsys, olccd_result):
    path = olccd_result.save(tmp_path / "ol.h5")
    assert main(["simulate", str(path), "--profile", "nominal", "--integrator", "rk4"]) == 0
    assert "all constraints hold" in capsys.readouterr().out
    # the open-loop design fails the lower-than-planned loads (Case Study 2)
    assert main(["simulate", str(path), "--profile", "profile2", "--integrator", "rk4"]) == 1
    assert "T_h lower" in capsys.readouterr().out
    assert main(["simulate", str(path), "--profile", "profil2"]) == 2
    assert "Did you mean 'profile2'" in capsys.readouterr().err


def test_certify_reports_draws_and_the_adversarial_check(tmp_path, capsys, olccd_result):
    path = olccd_result.save(tmp_path / "ol.h5")
    # the open-loop design leaves its bounds under loads inside W: exit status 1
    assert main(["certify", str(path), "--draws", "50"]) == 1
    out = capsys.readouterr().out
    assert "/50 draws" in out and "(1000 state, 400 input, 400 rate, 100 path extremes)" in out
    assert "T_h lower: out by" in out


def test_options_keep_dotted_keys_and_parse_json():
    from ccd.cli import _options
    assert _options(["controller.horizon=5", "tube=\"mission\"", "lqr_r={\"m_f\": 100}",
                     "name=plain"]) == {"controller.horizon": 5, "tube": "mission",
                                        "lqr_r": {"m_f": 100}, "name": "plain"}


def test_dotted_option_reaches_solve_unchanged(monkeypatch, capsys):
    seen = {}

    def fake_solve(problem, method, **options):
        seen.update(options)
        raise ccd.CCDError("stop here")

    monkeypatch.setattr(ccd, "solve", fake_solve)
    assert main(["solve", "dual_tank", "--method", "olccd", "-o", "controller.horizon=5"]) == 2
    assert seen == {"controller.horizon": 5} and "stop here" in capsys.readouterr().err


def test_plot_writes_next_to_the_first_file(tmp_path, capsys, olccd_result):
    path = olccd_result.save(tmp_path / "ol.h5")
    assert main(["plot", str(path)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'ol.png'}"
    assert (tmp_path / "ol.png").stat().st_size > 20_000
