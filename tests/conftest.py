import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# Deterministic in CI (derandomize), a little wider on a developer's machine.
settings.register_profile("ci", derandomize=True, max_examples=40, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=60, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci" if os.environ.get("CI") else os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def dual_tank():
    import ccd
    return ccd.problems.get("dual_tank")


@pytest.fixture(scope="session")
def olccd_result(dual_tank):
    import ccd
    return ccd.solve(dual_tank, method="olccd")


@pytest.fixture(scope="session")
def maps(dual_tank):
    from ccd.model.plant import linearization, one_step_map
    F = one_step_map(dual_tank)
    return {"F": F, "Fc": one_step_map(dual_tank, "cvodes"), "lin": linearization(dual_tank, F)}




np.set_printoptions(precision=4, suppress=True)


@pytest.fixture(scope="session")
def rccd_small(dual_tank, olccd_result):
    """A feasible rCCD design from a small budget (enough for deployment tests)."""
    import ccd
    r = ccd.solve(dual_tank, method="rccd", max_evals=60, workers=2, start=olccd_result)
    assert r.status.ok, r.message
    return r
