import os

import numpy as np
import pytest
from hypothesis import given

import ccd
from ccd.model.plant import linearize, rollout
from tests.strategies import dual_tank_inputs, dual_tank_loads, dual_tank_points

PROBLEM = ccd.problems.get("dual_tank")


@given(dual_tank_points(PROBLEM))
def test_jacobians_match_central_differences(maps, point):
    x, u, d, p = point
    lin = linearize(maps["lin"], x, u, d, p)
    F = maps["F"]

    def fd(which, base):
        cols = []
        for j in range(base.size):
            h = 1e-6 * max(1.0, abs(base[j]))
            args_p = [x, u, d, p]
            args_m = [x, u, d, p]
            e = np.zeros(base.size)
            e[j] = h
            args_p[which] = base + e
            args_m[which] = base - e
            cols.append((np.array(F(*args_p)) - np.array(F(*args_m))).ravel() / (2 * h))
        return np.column_stack(cols)

    for which, base, J in ((0, x, lin.A), (1, u, lin.B), (2, d, lin.E)):
        num = fd(which, base)
        scale = np.maximum(np.abs(J), 1e-3 * np.abs(J).max())
        assert np.max(np.abs(num - J) / scale) < 1e-4, (which, num, J)
    # Affine term is the step itself
    assert np.allclose(lin.g, np.array(F(x, u, d, p)).ravel() - x, rtol=0, atol=1e-12)


@given(dual_tank_points(PROBLEM))
def test_rk4_agrees_with_cvodes(maps, point):
    x, u, d, p = point
    a = np.array(maps["F"](x, u, d, p)).ravel()
    b = np.array(maps["Fc"](x, u, d, p)).ravel()
    assert np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-3)) < 1e-6


N_MASS = 30


@given(dual_tank_points(PROBLEM), dual_tank_inputs(PROBLEM, N_MASS),
       dual_tank_loads(PROBLEM, N_MASS))
def test_total_mass_plus_exit_integral_is_conserved(maps, point, U, D):
    x0, _, _, p = point
    X = rollout(maps["F"], x0, U, D, p)
    exited = np.concatenate([[0.0], np.cumsum(D[:, 2] * PROBLEM.dt)])
    invariant = X[:, 0] + X[:, 1] + exited
    assert np.max(np.abs(invariant - invariant[0])) < 1e-12 * max(1, abs(invariant[0])) * N_MASS


@given(dual_tank_points(PROBLEM), dual_tank_inputs(PROBLEM, 4), dual_tank_loads(PROBLEM, 4))
def test_strategies_draw_inside_the_problem_bounds(point, U, D):
    """The property tests' data: states, inputs, parameters and loads inside their bounds,
    the load sequences the nominal profile plus a point of W at every step."""
    x, u, d, p = point
    for v, group in ((x, "states"), (u, "inputs"), (p, "params"), (U, "inputs")):
        assert np.all(v >= PROBLEM.lb(group)) and np.all(v <= PROBLEM.ub(group)), group
    d_lb = np.array([s.lb for s in PROBLEM.disturbances])
    d_ub = np.array([s.ub for s in PROBLEM.disturbances])
    assert np.all(d >= d_lb) and np.all(d <= d_ub) and np.all(D >= d_lb) and np.all(D <= d_ub)
    w = D - PROBLEM.d_nominal[:4]
    slack = 1e-12 * np.abs(PROBLEM.d_nominal[:4])  # the sum rounds once
    assert np.all(w >= PROBLEM.w_lb - slack) and np.all(w <= PROBLEM.w_ub + slack)
    assert np.all(d >= PROBLEM.d_nominal.min(axis=0) + PROBLEM.w_lb)
    assert np.all(d <= PROBLEM.d_nominal.max(axis=0) + PROBLEM.w_ub)


def test_cvodes_conserves_mass_too(maps):
    x0 = np.array([0.5, 0.3, 47.0, 30.0, 25.0])
    U = np.tile([0.01, 0.1], (10, 1))
    X = rollout(maps["Fc"], x0, U, PROBLEM.d_nominal[:10], np.array([5, 5, 20, 4.5]))
    total = X[:, 0] + X[:, 1] + np.concatenate([[0], np.cumsum(PROBLEM.d_nominal[:10, 2])])
    assert np.max(np.abs(total - total[0])) < 1e-9


def test_unknown_integrator_is_named():
    import pytest

    from ccd.model.plant import Integrator
    with pytest.raises(ccd.ProblemDefinitionError, match="cvode.*Did you mean 'cvodes'"):
        Integrator("cvode")
    with pytest.raises(ccd.ProblemDefinitionError, match="substeps"):
        Integrator("rk4", 0)


def test_compiled_function_matches_and_falls_back(tmp_path, monkeypatch, maps):
    from ccd.compile import compiled
    x = np.array([0.3, 0.1, 47.0, 35.0, 30.0])
    args = (x, np.array([0.003, 0.15]), PROBLEM.d_nominal[0], np.array([5.0, 5.0, 25.0, 4.5]))
    monkeypatch.setenv("CCD_CACHE", str(tmp_path / "cache"))
    from ccd.compile import compiler_available
    fast = compiled(maps["F"])
    if compiler_available():
        assert fast is not maps["F"] and list((tmp_path / "cache").glob("*.so"))
    assert np.array_equal(np.array(fast(*args)), np.array(maps["F"](*args)))
    # CCD_COMPILE=0 changes the compile option's default only; an explicit request is obeyed
    from ccd.compile import default_compile
    from ccd.control.rmpc import resolve_compile
    monkeypatch.setenv("CCD_COMPILE", "0")
    assert not default_compile() and not resolve_compile(None)
    assert resolve_compile(True) is bool(compiler_available())
    monkeypatch.setenv("CCD_COMPILE", "1")
    monkeypatch.setenv("CC", "/nonexistent/cc")
    monkeypatch.setenv("CCD_CACHE", str(tmp_path / "other"))
    monkeypatch.setattr("shutil.which", lambda name: "/nonexistent/cc")
    vm = compiled(maps["F"])  # a broken compiler: the VM function (merged), a warning
    assert vm.is_a("SXFunction") and np.array_equal(np.array(vm(*args)),
                                                   np.array(maps["F"](*args)))


def test_a_library_cut_short_in_the_cache_is_rebuilt_not_loaded(tmp_path, monkeypatch, maps):
    """A cached library whose bytes do not match its digest (a power loss, a partial copy
    of a cache) is rebuilt: loading it would crash the process (a bus error). The same for
    the extensions of ccd's own C, which also say why they fall back to numpy."""
    import logging

    from ccd import compile as cc
    if cc.compiler_available() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("CCD_CACHE", str(tmp_path))
    cc.compiled(maps["F"])
    (so,) = tmp_path.glob("*.so")
    whole = so.read_bytes()
    assert (tmp_path / (so.name + ".sha256")).read_text().strip() == cc._digest(so)
    def put(path, data):  # a new file (this process maps the old one: never write into it)
        (tmp_path / "new").write_bytes(data)
        os.replace(tmp_path / "new", path)
    put(so, whole[:3000])  # cut short
    x = np.array([0.3, 0.1, 47.0, 35.0, 30.0])
    args = (x, np.array([0.003, 0.15]), PROBLEM.d_nominal[0], np.array([5.0, 5.0, 25.0, 4.5]))
    again = cc.compiled(maps["F"])
    assert so.read_bytes() == whole or cc._digest(so) == (
        tmp_path / (so.name + ".sha256")).read_text().strip()
    assert np.array_equal(np.array(again(*args)), np.array(maps["F"](*args)))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(("tmp", ".tmp"))]
    side = tmp_path / (so.name + ".sha256")
    build = so.stat().st_mtime_ns
    side.unlink()  # a cache from before the digests: a whole library is kept, its digest added
    cc.compiled(maps["F"])
    assert so.stat().st_mtime_ns == build and side.read_text().strip() == cc._digest(so)
    side.unlink()
    put(so, whole[:3000])  # ... and one cut short is built again
    cc.compiled(maps["F"])
    assert so.read_bytes() == whole or side.read_text().strip() == cc._digest(so)
    put(side, b"\xff\xfe not a digest")  # a damaged digest: built again, no crash
    cc.compiled(maps["F"])
    assert side.read_text().strip() == cc._digest(so)
    # ccd's own C: a source that is not there is a warning and numpy, not an exception
    monkeypatch.setattr(logging.getLogger("ccd"), "propagate", True)
    assert cc.compiled_extension("control/no_such_kernel.c") is None
    built = cc._in_cache(tmp_path / "x.so", lambda out: out.write_bytes(b"one"))
    assert built == (tmp_path / "x.so", True)
    assert cc._in_cache(tmp_path / "x.so", lambda out: out.write_bytes(b"two"))[1] is False
    (tmp_path / "x.so").write_bytes(b"on")  # cut short: built again
    assert cc._in_cache(tmp_path / "x.so", lambda out: out.write_bytes(b"two"))[1] is True
    assert (tmp_path / "x.so").read_bytes() == b"two"


def test_threads_that_ask_for_an_extension_at_once_get_one_module(tmp_path, monkeypatch):
    """The first use from several threads (an executor's threads) builds and loads once."""
    import concurrent.futures as cf

    from ccd import compile as cc
    if cc.compiler_available() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("CCD_CACHE", str(tmp_path))
    cc._extension.cache_clear()
    try:
        with cf.ThreadPoolExecutor(4) as pool:
            modules = list(pool.map(lambda _: cc.compiled_extension("control/tube_kernel.c"),
                                    range(4)))
        if modules[0] is None:
            pytest.skip("no Python headers")
        assert all(m is modules[0] for m in modules)
        # the module, its digest and the lock its build held
        assert sorted(p.suffix for p in tmp_path.glob("tube_kernel_*")) == [".lock", ".sha256",
                                                                             ".so"]
    finally:
        cc._extension.cache_clear()


@given(dual_tank_points(ccd.problems.get("dual_tank")))
def test_merged_subexpressions_give_the_same_bits(maps, point):
    """ccd.compile.merged (CasADi's cse, applied before code generation and on the VM path):
    fewer instructions, the same bits as the function it came from, on the linearisation."""
    from ccd.compile import merged
    fn = maps["lin"]
    fast = merged(fn)
    assert fast.n_instructions() < fn.n_instructions()
    for got, want in zip(fast(*point), fn(*point), strict=True):
        assert np.array_equal(np.array(got), np.array(want), equal_nan=True)


@given(dual_tank_points(ccd.problems.get("dual_tank")))
def test_packed_buffers_give_the_plain_call(maps, point):
    """Packed calls through CasADi's zero-copy buffers: same numbers as a plain call, also
    after the buffers were used for other arguments."""
    from ccd.model.plant import FlatCall, Packed
    x, u, d, p = point
    packed = Packed(maps["lin"])
    packed(x + 1.0, u, d, p)  # stale inputs must not leak into the next call
    plain = [np.array(v) for v in maps["lin"](x, u, d, p)]
    for got, want in zip(packed(x, u, d, p), plain, strict=True):
        assert got.shape == want.shape and np.array_equal(got, want)
    flat = FlatCall(packed.fn)
    z = np.concatenate([x, u, d, p])
    assert np.array_equal(flat(z), np.concatenate([v.ravel(order="F") for v in plain]))


@given(dual_tank_points(PROBLEM))
def test_flat_and_mapped_calls_give_the_plain_call(maps, point):
    """Packed.flat (the evaluation's plant step) and MappedCall (the certificates' batched
    step, through bound buffers; None keeps an input) against plain CasADi calls."""
    from ccd.model.calls import MappedCall, Packed
    x, u, d, p = point
    F = maps["F"]
    want = np.array(F(x, u, d, p)).ravel()
    step = Packed(F)
    step.flat(x + 1.0, u, d, p)  # stale inputs must not leak into the next call
    assert np.array_equal(step.flat(x, u, d, p), want)
    n = 3
    X = np.stack([x, x * 1.01, x * 0.99])
    U, D, P = np.tile(u, (n, 1)), np.tile(d, (n, 1)), np.tile(p, (n, 1))
    call = MappedCall(F.map(n))
    call(X + 1.0, U, D, P)
    got = call(X, U, D, None)[0].copy()  # P kept from the call before
    plain = np.array(F.map(n)(X.T, U.T, D.T, P.T)).T
    assert np.array_equal(got, plain)
