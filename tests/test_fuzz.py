"""Fuzz (issue 10): corrupt design files and option dictionaries drawn by Hypothesis.

Every outcome must be a result (or options) or one of ccd's own errors (``ccd.CCDError``),
never another exception: a missing group, a wrong shape or dtype, NaN, a wrong format_version,
garbage attributes or a damaged JSON text are all one-line errors naming the field.
"""

import dataclasses
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import ccd
from ccd.cli import _options
from ccd.methods import make_options
from ccd.methods.rccd import RCCDOptions
from ccd.options import option_names
from ccd.rebuild import problem_for
from ccd.report import design_table
from ccd.result import ProblemSummary

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def base_file(tmp_path_factory, dual_tank):
    """A whole format-2 rCCD file (every group, the named profiles) to damage."""
    r = ccd.load(DATA / "v1_rccd.h5")
    r = dataclasses.replace(r, problem=ProblemSummary.from_problem(dual_tank, {}))
    return r.save(tmp_path_factory.mktemp("fuzz") / "base.h5").read_bytes()


def _paths(f: h5py.File) -> list[str]:
    out = []
    f.visit(out.append)
    return sorted(out)


GARBAGE = st.one_of(
    st.text(max_size=12), st.integers(-2**70, 2**70).map(lambda i: np.int64(i % 2**62)),
    st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
    st.binary(max_size=8).map(np.void), st.just(np.arange(3.0)), st.just(np.array(["a", "b"],
                                                                                  dtype="S")),
    st.just("{\"truncated\": "), st.just("[1, 2]"), st.just("null"))

ARRAYS = st.one_of(
    st.just(np.zeros((2, 2))), st.just(np.full(5, np.nan)), st.just(np.arange(4)),
    st.just(np.array([1 + 2j, 3j])), st.just(np.array([True, False])), st.just(np.float64(3)),
    st.just(np.array(["x", "y"], dtype=h5py.string_dtype())), st.just(np.zeros((0,))),
    st.just(np.full((101, 5), np.inf)), st.just(np.zeros((100, 2, 5))))


@st.composite
def damage(draw, paths: list[str]):
    """A list of edits: delete a node, replace a dataset, set an attribute."""
    edits = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete", "replace", "attr", "version", "nan"]))
        path = draw(st.sampled_from(paths))
        if kind == "delete":
            edits.append(("delete", path, None))
        elif kind == "replace":
            edits.append(("replace", path, draw(ARRAYS)))
        elif kind == "nan":
            edits.append(("nan", path, None))
        elif kind == "version":
            edits.append(("attr", "/", ("format_version", draw(GARBAGE | st.integers(-3, 5)))))
        else:
            where = draw(st.sampled_from(["/", "/problem", "/policy"]))
            name = draw(st.sampled_from(["format", "status", "method", "objective", "message",
                                         "stats_json", "provenance_json", "options_json",
                                         "problem", "dt", "n_steps", "constants", "c_p",
                                         "source", "kind"]))
            edits.append(("attr", where, (name, draw(GARBAGE))))
    return edits


def _apply(f: h5py.File, edits) -> None:
    for kind, path, value in edits:
        try:
            if kind == "delete" and path in f:
                del f[path]
            elif kind == "replace" and path in f and isinstance(f[path], h5py.Dataset):
                del f[path]
                f.create_dataset(path, data=value)
            elif kind == "nan" and path in f and isinstance(f[path], h5py.Dataset) \
                    and f[path].dtype.kind == "f" and f[path].size:
                data = f[path][()]
                data.reshape(-1)[0] = np.nan
                f[path][...] = data
            elif kind == "attr" and path in f:
                f[path].attrs[value[0]] = value[1]
        except (TypeError, ValueError, KeyError, OSError):  # h5py refuses that edit: skip
            pass


def _load_and_use(path: Path) -> None:
    """What a user does with a file: load it, show it, rebuild its problem."""
    try:
        r = ccd.load(path)
    except ccd.CCDError:
        return
    assert isinstance(r, ccd.Result)
    design_table([r])
    try:
        problem_for(r)
    except ccd.CCDError:
        pass


def test_corrupt_design_files_give_a_result_or_a_ccd_error(base_file):
    with tempfile.TemporaryDirectory() as folder:
        template = Path(folder) / "t.h5"
        template.write_bytes(base_file)
        with h5py.File(template) as f:
            paths = _paths(f)

    @given(damage(paths))
    def check(edits):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "d.h5"
            path.write_bytes(base_file)
            with h5py.File(path, "a") as f:
                _apply(f, edits)
            _load_and_use(path)
    check()


@given(st.binary(min_size=0, max_size=64), st.integers(0, 2048))
def test_truncated_or_garbage_bytes_are_a_ccd_error(garbage, cut):
    base = (DATA / "v1_olccd.h5").read_bytes()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "g.h5"
        path.write_bytes(base[:cut] + garbage)
        _load_and_use(path)


# every option but the checkpoint's files (a drawn path would create folders; test_reliability)
NAMES = [n for n in [*option_names(RCCDOptions), *RCCDOptions.ALIASES]
         if n not in ("checkpoint", "resume")] + ["max_eval", "horizn", "controller.x"]
VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-2**40, 2**40), st.floats(allow_nan=True),
    st.text(max_size=10), st.sampled_from(["olccd", "midpoint", "mission", "binary", "rmpc",
                                           "nomad", "qpoases", "rk4"]),
    st.lists(st.floats(-10, 10), max_size=12), st.lists(st.text(max_size=5), max_size=3),
    st.dictionaries(st.sampled_from(["m_f", "m_r", "T_h", "kind", "horizon", "x"]),
                    st.one_of(st.floats(allow_nan=True), st.integers(-5, 5), st.text(max_size=4)),
                    max_size=3))


@given(st.dictionaries(st.sampled_from(NAMES), VALUES, max_size=4))
def test_option_dictionaries_give_options_or_a_ccd_error(dual_tank, options):
    try:
        opts = make_options("rccd", **options)
    except ccd.CCDError:
        return
    try:
        opts.check_problem(dual_tank)
    except ccd.CCDError:
        pass


OL_NAMES = ["profile", "max_iter", "tol", "ipopt", "on_failure", "integrator", "substeps",
            "discretisation.rtol"]
IPOPT = st.dictionaries(st.sampled_from(["tol", "max_iter", "mu_strategy", "print_level",
                                         "max_itr", "linear_solver"]),
                        st.one_of(st.integers(-5, 5000), st.floats(allow_nan=True),
                                  st.text(max_size=8), st.booleans(), st.none()), max_size=3)


@given(st.dictionaries(st.sampled_from(OL_NAMES), VALUES | IPOPT, max_size=3))
def test_olccd_option_dictionaries_give_options_or_a_ccd_error(dual_tank, options):
    try:
        opts = make_options("olccd", **options)
        opts.check_problem(dual_tank)
    except ccd.CCDError:
        pass


@given(st.lists(st.text(max_size=20), max_size=4))
def test_command_line_option_text_gives_values_or_a_ccd_error(pairs):
    try:
        out = _options(pairs)
    except ccd.CCDError:
        return
    assert isinstance(out, dict)


def test_the_fuzz_covers_the_classes_of_the_issue(base_file):
    """Each damage class once, deterministically (Hypothesis may not draw all of them)."""
    cases = [("delete", "design", None), ("replace", "trajectory/x", np.zeros((2, 2))),
             ("replace", "design/p", np.array(["a"], dtype=h5py.string_dtype())),
             ("nan", "problem/w_lb", None), ("attr", "/", ("format_version", "x")),
             ("attr", "/", ("stats_json", "{")), ("attr", "/problem", ("dt", np.arange(2)))]
    for case in cases:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "d.h5"
            path.write_bytes(base_file)
            with h5py.File(path, "a") as f:
                _apply(f, [case])
            with pytest.raises(ccd.CCDError):
                ccd.load(path)
