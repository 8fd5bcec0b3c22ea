"""One options mechanism (issue: architecture): nested frozen dataclasses, aliases, dotted
names, parts by name, validation before any work, effective options in the result."""

import pytest

import ccd
from ccd.cli import main
from ccd.methods import make_options
from ccd.methods.rccd import RCCDOptions
from ccd.options import option_names


def test_flat_aliases_and_dotted_names_reach_the_same_option():
    a = make_options("rccd", horizon=12, max_evals=500, integrator="cvodes")
    b = make_options("rccd", **{"controller.horizon": 12, "search.max_evals": 500,
                                "discretisation.method": "cvodes"})
    c = make_options("rccd", controller={"horizon": 12}, search={"max_evals": 500},
                     discretisation={"method": "cvodes"})
    assert a == b == c
    assert a.controller.horizon == 12 and a.search.max_evals == 500
    assert a.discretisation.method == "cvodes"
    assert make_options("rccd").controller.horizon == 10  # the default, defined once


def test_every_option_name_is_reachable_and_listed():
    names = option_names(RCCDOptions)
    for name in ("controller.horizon", "controller.tube", "search.max_evals", "search.seed",
                 "search.frame", "discretisation.substeps", "calibrate", "workers"):
        assert name in names


@pytest.mark.parametrize("options, match", [
    ({"max_eval": 3}, "unknown option 'max_eval'.*Did you mean 'max_evals'"),
    ({"controller.horizn": 3}, "unknown option 'controller.horizn'.*'controller.horizon'"),
    ({"constraint": "binery"}, r"constraint = 'binery'.*Did you mean 'binary'"),
    ({"seed": True}, "seed = True; expected an int"),
    ({"seed": 2**40}, "seed = 1099511627776; expected an int <= 2147483647"),
    ({"nomad": "QUAD_MODEL_SEARCH true"}, "search.params = 'QUAD_MODEL_SEARCH true'; expected a "
                                          "list of str"),
    ({"horizon": 0}, "controller.horizon = 0; expected an int >= 1"),
    ({"frame": 1.5}, "search.frame = 1.5; expected a number <= 1"),
    ({"lqr_r": {"m_f": 0.0}}, r"lqr_r\['m_f'\] = 0.0; expected a number > 0"),
    ({"max_evals": 5, "search.max_evals": 6}, "name the same option"),
    ({"controller": 3}, "controller = 3; expected a name, a mapping or an options object"),
])
def test_bad_options_are_named_before_any_work(options, match):
    with pytest.raises((ccd.ProblemDefinitionError, TypeError, ccd.UnknownNameError),
                       match=match):
        ccd.solve("dual_tank", method="rccd", **options)


def test_an_unknown_option_is_a_type_error_like_an_unknown_keyword():
    with pytest.raises(TypeError):
        make_options("olccd", max_evals=3)


def test_the_result_records_the_options_as_run(dual_tank, olccd_result):
    r = ccd.solve(dual_tank, method="rccd", start=olccd_result, max_evals=8, workers=1,
                  tube="mission", calibrate=0)
    opts = r.stats["options"]
    assert opts["controller"]["kind"] == "rmpc" and opts["controller"]["tube"] == "mission"
    assert isinstance(opts["controller"]["compile"], bool)  # the default resolved, recorded
    assert opts["search"]["kind"] == "nomad" and opts["search"]["max_evals"] == 8
    assert opts["calibrate"] == 0 and opts["start"] == "olccd result"
    for key in ("evaluations", "t_total_s", "stop_reason", "trace", "options"):
        assert key in r.stats and key in olccd_result.stats


def test_the_cli_takes_dotted_options(tmp_path, capsys):
    out = tmp_path / "r.h5"
    code = main(["-q", "solve", "dual_tank", "--method", "rccd", "-o", "controller.horizon=5",
                 "-o", "search.max_evals=8", "-o", "workers=1", "-o", 'start="midpoint"',
                 "--out", str(out)])
    assert code in (0, 1)
    assert ccd.load(out).stats["options"]["controller"]["horizon"] == 5
    assert main(["solve", "dual_tank", "--method", "rccd", "-o", "controller.horizn=5"]) == 2
    assert "Did you mean 'controller.horizon'" in capsys.readouterr().err
