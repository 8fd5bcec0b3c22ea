"""Compiled CasADi functions, cached on disk.

CasADi's SX virtual machine spends about 15 ns per instruction; the inner loop's linearisation
(21k instructions) and robust-QP rows (32k) run every mission step. Generated C code, compiled
once and loaded with ``casadi.external``, runs them several times faster
(bench/run.py: ``rmpc_step_qp_s`` with and without). Before code generation an SX function's
common subexpressions are merged (:func:`merged`: the same operations on the same operands,
so the same bits; the robust MPC's fused step has a quarter fewer instructions). The shared
library is cached under ``$CCD_CACHE`` (default ``~/.cache/ccd``) by a hash of the function's
serialisation and of this recipe (``RECIPE``), written under a temporary name and renamed, so
parallel workers and later runs reuse it. Without a C compiler the function is returned
merged but not compiled (CasADi's virtual machine runs it), with a warning in the log.

Whether to compile is an option (the robust MPC's ``compile``). ``CCD_COMPILE=0`` only sets
its default (None: compile when a compiler is found); an explicit ``compile=True`` is obeyed,
and the effective value is recorded in a result's ``stats["options"]``
(:func:`default_compile`).
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

log = logging.getLogger("ccd")

__all__ = ["compiled", "compiler_available", "default_compile", "merged"]

# How a function becomes a shared library (part of the cache key: a library built by an
# earlier recipe is not reused): common subexpressions merged, gcc -O1 (docs/performance.md).
RECIPE = b"cse;-O1"


def default_compile() -> bool:
    """Return the default of the ``compile`` option.

    True when a compiler is found and ``CCD_COMPILE`` is not 0.
    """
    return os.environ.get("CCD_COMPILE", "1") != "0" and compiler_available() is not None


def compiler_available() -> str | None:
    """Path of the C compiler used (``$CC``, cc or gcc), or None."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _cache_dir() -> Path:
    return Path(os.environ.get("CCD_CACHE", Path.home() / ".cache" / "ccd"))


def compiled(fn: ca.Function) -> ca.Function:
    """Return ``fn`` compiled to C and loaded from the cache (``fn`` itself if not possible).

    Parameters
    ----------
    fn : casadi.Function
        An SX function (or one CasADi can generate code for).

    Returns
    -------
    casadi.Function
        Same inputs and outputs as ``fn`` (``merged(fn)`` where it cannot be compiled).
    """
    cc = compiler_available()
    if cc is None:
        return merged(fn)
    key = hashlib.sha256(RECIPE + fn.serialize().encode()).hexdigest()[:20]
    name = f"{fn.name()}_{key}"
    try:
        cache = _cache_dir()
        so = cache / f"{name}.so"
        if not so.exists():
            cache.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=cache) as tmp:
                cg = ca.CodeGenerator(f"{name}.c")
                cg.add(merged(fn))
                cg.generate(tmp + os.sep)
                out = Path(tmp) / f"{name}.so"
                subprocess.run([cc, "-O1", "-shared", "-fPIC", str(Path(tmp) / f"{name}.c"),
                                "-o", str(out)], check=True, capture_output=True, timeout=600)
                os.replace(out, so)
            log.info("compiled %s to %s", fn.name(), so)
        return ca.external(fn.name(), str(so))
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        log.warning("could not compile %s (%s); using CasADi's virtual machine", fn.name(), exc)
        return merged(fn)


def merged(fn: ca.Function) -> ca.Function:
    """Return an SX function with its common subexpressions merged (others unchanged).

    CasADi's ``cse``: nodes with the same operation on the same operands become one, so every
    output is computed by the same floating-point operations in the same order (the same
    bits; tests/test_plant.py and tests/test_rmpc.py check it on random inputs) with fewer
    instructions: 75.8k
    against 57.5k on the dual tank's fused robust-MPC step, 36.4k against 13.8k on its rows.
    """
    if not fn.is_a("SXFunction"):
        return fn
    sx_in = fn.sx_in()
    return ca.Function(fn.name(), sx_in, fn.call(sx_in), fn.name_in(), fn.name_out(),
                       {"cse": True})
