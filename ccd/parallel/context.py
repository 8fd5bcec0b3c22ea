"""Contexts and problem recipes of ``ccd.parallel``: what a task needs, sent to workers.

A :class:`Context` is a key and a recipe (a build function and its arguments) for what a
task needs that is expensive to build; a problem among its arguments travels as a
:class:`ProblemRecipe` (its spec and overrides, rebuilt on the worker and checked against the
client's), or whole when it cannot be rebuilt so (the ``ccd.parallel`` docstring).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import socket
import sys
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ccd.errors import CCDError, ProblemDefinitionError


@dataclass(frozen=True)
class ProblemRecipe:
    """How a worker rebuilds a problem: its spec and overrides, or the problem itself.

    Attributes
    ----------
    spec : str
        What the worker passes to ``ccd.problems.get`` (a registered name, ``FILE.py:make``,
        ``module:make``).
    overrides : dict
        The factory's overrides.
    source : str
        The client's ``Problem.source`` (restored on the rebuilt problem).
    digest : str
        :func:`ccd.checkpoint.problem_digest` of the client's problem.
    problem : Problem or None
        The problem itself, when it cannot be rebuilt from its spec (sent by pickling).
    stamp : str
        A plant file's modification time and size (a changed file is another problem).
    """

    spec: str
    overrides: dict
    source: str
    digest: str
    problem: Any = None
    stamp: str = ""

    def build(self):
        """Return the problem (rebuilt, and checked against the client's)."""
        if self.problem is not None:
            return self.problem
        from ccd import problems
        from ccd.checkpoint import problem_digest
        problem = problems.get(self.spec, **self.overrides)
        if problem.source != self.source:
            problem = problem.replace(source=self.source)
        if problem_digest(problem) != self.digest:
            raise ProblemDefinitionError(
                f"problem {self.source or self.spec!r} rebuilt on worker {socket.gethostname()} "
                f"from {self.spec!r} differs from the client's (names, bounds, W, profiles); "
                "the workers need the same plant file and ccd version.")
        return problem

    def token(self) -> str:
        """Return a text that identifies the problem (for a context's key)."""
        if self.problem is not None:
            return f"object:{id(self.problem)}:{uuid.uuid4().hex}"
        return json.dumps([self.spec, self.source, self.digest, self.stamp,
                           sorted((str(k), repr(v)) for k, v in self.overrides.items())])


def _worker_spec(source: str) -> str | None:
    """Return the spec a worker rebuilds ``source`` from, or None (send the problem whole)."""
    from ccd import problems
    if not source:
        return None
    if ":" in source:
        return source
    try:
        _, factory, _ = problems.resolve(source)
    except CCDError:
        return None
    module = getattr(factory, "__module__", "") or ""
    if module == "ccd" or module.startswith("ccd."):
        return source  # a built-in problem: registered in every process that imports ccd
    qual = getattr(factory, "__qualname__", "")
    if not qual or "<" in qual:
        return None
    if module and module != "__main__" and not module.startswith("_ccd_plant_") \
            and not module.startswith("<"):
        mod = sys.modules.get(module)
        if mod is not None and getattr(mod, "__spec__", None) is not None:
            return f"{module}:{qual}"
    if module == "__main__":
        return None  # loading the script on a worker would run it: send the problem whole
    code = getattr(factory, "__code__", None)
    path = getattr(code, "co_filename", "")
    if path and os.path.isfile(path):
        return f"{os.path.abspath(path)}:{qual}"
    return None


def _same_function(a, b) -> bool:
    if a is b:
        return True
    if a is None or b is None:
        return False
    code_a, code_b = getattr(a, "__code__", None), getattr(b, "__code__", None)
    if code_a is None or code_a is not code_b:
        return False
    cells_a, cells_b = a.__closure__ or (), b.__closure__ or ()
    if len(cells_a) != len(cells_b):
        return False
    for ca_, cb_ in zip(cells_a, cells_b, strict=True):
        va, vb = ca_.cell_contents, cb_.cell_contents
        if va is vb:
            continue
        if not isinstance(va, int | float | str | bool | tuple) or va != vb:
            return False
    return True


def recipe_of(problem) -> ProblemRecipe:
    """Return how workers rebuild ``problem`` (the ``ccd.parallel`` docstring).

    The problem is rebuilt here from its spec and compared (the digest of its arrays and its
    functions); when the rebuilt one differs, or there is no spec, the recipe carries the
    problem itself.
    """
    from ccd import problems
    from ccd.checkpoint import problem_digest
    source = getattr(problem, "source", "") or ""
    overrides = dict(getattr(problem, "build_options", {}) or {})
    digest = problem_digest(problem)
    spec = _worker_spec(source)
    if spec is not None:
        try:
            again = problems.get(spec, **overrides)
        except CCDError:
            again = None
        if again is not None and problem_digest(again) == digest and all(
                _same_function(getattr(problem, f.name), getattr(again, f.name))
                for f in dataclasses.fields(problem) if callable(getattr(problem, f.name))):
            return ProblemRecipe(spec, overrides, source, digest, stamp=_stamp(spec))
    return ProblemRecipe(spec or source, overrides, source, digest, problem)


def _stamp(spec: str) -> str:
    target = spec.rpartition(":")[0]
    if target and (target.endswith(".py") or os.sep in target):
        with contextlib.suppress(OSError):
            st = os.stat(target)
            return f"{st.st_mtime_ns}:{st.st_size}"
    return ""


@dataclass(frozen=True)
class Context:
    """What a task's function receives: ``build(*args)``, built once per worker thread.

    Arguments that are problems travel as :class:`ProblemRecipe` (:meth:`portable`).
    """

    key: str
    build: Callable
    args: tuple

    @classmethod
    def of(cls, build: Callable, args: tuple) -> Context:
        """Return a context keyed by the build function and the arguments' contents."""
        return cls(_key(build, args), build, tuple(args))

    @functools.cached_property
    def portable(self) -> Context:
        """Return the context for other processes: problems as recipes, options ``for_workers``.

        Computed once per context (the problem is rebuilt here once, to compare).
        """
        from ccd.model.problem import Problem
        args = []
        for a in self.args:
            if isinstance(a, Problem):
                a = recipe_of(a)
            elif hasattr(a, "for_workers"):
                a = a.for_workers()
            args.append(a)
        return Context(_key(self.build, tuple(args)), self.build, tuple(args))


def _key(build, args) -> str:
    from ccd.options import Options, as_dict
    parts = [f"{getattr(build, '__module__', '')}.{getattr(build, '__qualname__', build)}"]
    for a in args:
        if isinstance(a, ProblemRecipe):
            parts.append(a.token())
        elif isinstance(a, Options):
            parts.append(type(a).__qualname__ + json.dumps(as_dict(a), sort_keys=True,
                                                           default=repr))
        elif isinstance(a, int | float | str | bool) or a is None:
            parts.append(repr(a))
        else:  # arrays, policies, problems given whole: this context only
            parts.append(f"{type(a).__name__}:{uuid.uuid4().hex}")
    return hashlib.sha256("\x00".join(parts).encode()).hexdigest()[:32]
