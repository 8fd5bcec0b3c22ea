import numpy as np
import pytest

import ccd
from ccd.model.problem import Signal


def test_registry_lists_and_builds():
    assert "dual_tank" in ccd.problems.names()
    p = ccd.problems.get("dual_tank")
    assert p.names("states") == ("M_f", "M_r", "T_h", "T_c", "T_r")
    assert p.names("inputs") == ("m_f", "m_r")
    assert p.names("disturbances") == ("Q_h", "T_s", "m_e")
    assert p.names("params") == ("C_c", "C_h", "T_f", "R_s")
    assert p.n_steps == 100 and p.dt == 1.0


def test_unknown_problem_suggests_nearest():
    with pytest.raises(ccd.UnknownNameError, match="'dual_tnk'.*Did you mean 'dual_tank'"):
        ccd.problems.get("dual_tnk")


def test_unknown_override_is_type_error():
    with pytest.raises(TypeError, match="w_scal"):
        ccd.problems.get("dual_tank", w_scal=2)


def test_overrides_are_recorded():
    p = ccd.problems.get("dual_tank", w_scale=0.5)
    assert p.build_options == {"w_scale": 0.5}
    assert np.allclose(p.w_ub, 0.5 * ccd.problems.get("dual_tank").w_ub)


def test_unknown_method_and_option():
    with pytest.raises(ccd.UnknownNameError, match="Did you mean 'rccd'"):
        ccd.solve("dual_tank", method="rcdd")
    with pytest.raises(TypeError, match="unknown option 'max_itr'.*Did you mean 'max_iter'"):
        ccd.solve("dual_tank", method="olccd", max_itr=3)


def test_nan_in_profile_names_field_and_index(dual_tank):
    d = np.array(dual_tank.d_nominal)
    d[7, 2] = np.nan
    with pytest.raises(ccd.ProblemDefinitionError, match=r"d_nominal.*nan.*\(7, 2\)"):
        dual_tank.replace(d_nominal=d)


def test_wrong_profile_shape(dual_tank):
    with pytest.raises(ccd.ProblemDefinitionError, match=r"d_nominal has shape \(99, 3\)"):
        dual_tank.replace(d_nominal=dual_tank.d_nominal[:99])


def test_profile_outside_declared_range(dual_tank):
    d = np.array(dual_tank.d_nominal)
    d[3, 0] = -1.0
    with pytest.raises(ccd.ProblemDefinitionError, match=r"d_nominal\[3, Q_h\] = -1.0 kW"):
        dual_tank.replace(d_nominal=d)


def test_lb_greater_than_ub():
    with pytest.raises(ccd.ProblemDefinitionError, match="'T_h': lb = 50.0 > ub = 45.0"):
        Signal("T_h", "C", 50.0, 45.0)
    with pytest.raises(ccd.ProblemDefinitionError, match="nan"):
        Signal("T_h", "C", float("nan"), 45.0)


def test_w_box_order(dual_tank):
    with pytest.raises(ccd.ProblemDefinitionError, match=r"w_lb\[Q_h\] = 1.0 > w_ub\[Q_h\]"):
        dual_tank.replace(w_lb=np.array([1.0, -1, -1e-4]))
    with pytest.raises(ccd.ProblemDefinitionError, match=r"w_ub has shape \(2,\)"):
        dual_tank.replace(w_ub=np.array([1.0, 1.0]))


def test_dynamics_with_wrong_size_or_numpy_only_ops(dual_tank):
    with pytest.raises(ccd.ProblemDefinitionError, match=r"expected \(5, 1\)"):
        dual_tank.replace(dynamics=lambda x, u, d, p: [x[0], x[1]])

    def numpy_only(x, u, d, p):
        return [float(x[0])] * 5
    with pytest.raises(ccd.ProblemDefinitionError, match="non-finite.*float"):
        dual_tank.replace(dynamics=numpy_only)


def test_vector_from_mapping_names_missing_key(dual_tank):
    with pytest.raises(ccd.ProblemDefinitionError, match="x0 is missing 'T_r'"):
        dual_tank.vector("states", {"M_f": 1, "M_r": 1, "T_h": 47, "T_c": 30}, "x0")


def test_unknown_profile(dual_tank):
    with pytest.raises(ccd.UnknownNameError, match="Did you mean 'profile1'"):
        dual_tank.profile("profil1")
