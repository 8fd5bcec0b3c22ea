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

C sources of ccd itself (the mission tube's margin kernel, ``ccd/control/tube_kernel.c``)
are built the same way into CPython extensions (:func:`compiled_extension`), for work numpy
can only do in several passes over memory; without a compiler or Python's headers their
callers run numpy.

Whether to compile is an option (the robust MPC's ``compile``). ``CCD_COMPILE=0`` only sets
its default (None: compile when a compiler is found); an explicit ``compile=True`` is obeyed,
and the effective value is recorded in a result's ``stats["options"]``
(:func:`default_compile`).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import threading
from collections.abc import Callable
from functools import cache
from pathlib import Path
from types import ModuleType

import casadi as ca

log = logging.getLogger("ccd")

__all__ = ["compiled", "compiled_extension", "compiler_available", "default_compile", "merged"]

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


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def _elf_whole(path: Path) -> bool:
    """Whether an ELF shared library holds all its bytes (its section table ends it)."""
    with open(path, "rb") as f:
        head = f.read(64)
        size = os.fstat(f.fileno()).st_size
    if len(head) < 64 or head[:4] != b"\x7fELF" or head[4] != 2:  # ELF, 64-bit
        return False
    order = "little" if head[5] == 1 else "big"
    table = int.from_bytes(head[0x28:0x30], order)
    entry, count = int.from_bytes(head[0x3A:0x3C], order), int.from_bytes(head[0x3C:0x3E], order)
    return 0 < table and table + entry * count <= size


def _in_cache(so: Path, build: Callable[[Path], None]) -> tuple[Path, bool]:
    """Return the library ``so`` of the cache, built by ``build(path)`` if it is not there whole.

    Whole means: beside it, its digest (``so`` + ``.sha256``), written after it, matches its
    bytes. A library cut short (a power loss before the disk had it, a partial copy of a
    cache) would otherwise be loaded and crash the process (a bus error) instead of failing.
    Both files are built under temporary names in the cache's directory, synced, then renamed
    (parallel workers and later runs see them whole or not at all), one process at a time (a
    lock file beside them). A library from before the digests (none beside it) is kept if it
    is a whole ELF file (its digest is written then, where the cache is writable). Also
    returns whether it was built now.
    """
    if _whole(so):
        return so, False
    so.parent.mkdir(parents=True, exist_ok=True)
    # one process builds at a time (the others wait, then find it whole): parallel workers
    # do not compile the same function each, nor pair one's library with another's digest
    with _locked(so.with_name(so.name + ".lock")):
        if _whole(so, warn=True):
            return so, False
        return _build(so, build), True


def _whole(so: Path, warn: bool = False) -> bool:
    """Whether ``so`` is in the cache whole (its digest matches, or an old cache's ELF file)."""
    side = so.with_name(so.name + ".sha256")
    if not so.exists():
        return False
    digest = _digest(so).encode()
    if side.exists():
        if side.read_bytes().strip() == digest:
            return True
        if warn:
            log.warning("%s does not match its digest (cut short?): built again", so.name)
        return False
    if _elf_whole(so):  # a cache from before the digests: adopted
        with contextlib.suppress(OSError):
            _write_whole(side, digest + b"\n")
        return True
    return False


@contextlib.contextmanager
def _locked(path: Path):
    """Hold an exclusive lock on ``path`` (created; no lock where fcntl is missing)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: builds may overlap (each is still written whole)
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _build(so: Path, build: Callable[[Path], None]) -> Path:
    side = so.with_name(so.name + ".sha256")
    with tempfile.TemporaryDirectory(dir=so.parent) as tmp:
        out = Path(tmp) / so.name
        build(out)
        _fsync(out)
        os.replace(out, so)
        _write_whole(side, _digest(so).encode() + b"\n")
    return so


def _write_whole(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` under a temporary name, synced, then renamed."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _run_compiler(argv: list[str]) -> None:
    """Run the compiler; on failure, raise with the end of what it printed."""
    try:
        subprocess.run(argv, check=True, capture_output=True, text=True, timeout=600)
    except subprocess.CalledProcessError as exc:
        tail = " | ".join((exc.stderr or "").strip().splitlines()[-3:])
        raise subprocess.SubprocessError(f"{Path(argv[0]).name} failed: {tail}") from exc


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

    def build(out: Path) -> None:
        cg = ca.CodeGenerator(f"{name}.c")
        cg.add(merged(fn))
        cg.generate(str(out.parent) + os.sep)
        _run_compiler([cc, "-O1", "-shared", "-fPIC", str(out.parent / f"{name}.c"), "-o",
                       str(out)])
    try:
        so, built = _in_cache(_cache_dir() / f"{name}.so", build)
        if built:
            log.info("compiled %s to %s", fn.name(), so)
        return ca.external(fn.name(), str(so))
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        log.warning("could not compile %s (%s); using CasADi's virtual machine", fn.name(), exc)
        return merged(fn)


# How a C source of ccd becomes a CPython extension (part of its cache key, with the source,
# the interpreter's ABI tag and header path): gcc -O2, the vector paths chosen at run time by
# the sources themselves (no -march: a cache may be shared by machines of different CPUs).
EXTENSION_RECIPE = b"ext;-O2;platinclude;darwin-dynamic-lookup"
_EXTENSION_LOCK = threading.Lock()  # threads of one process build and load a module once


def compiled_extension(source: str) -> ModuleType | None:
    """Return the CPython extension built from the C file ``source`` of ccd, or None.

    Built once per source, interpreter and recipe into the cache (as :func:`compiled`'s
    libraries) and loaded from there; kept for the process (a compiled module is a constant
    of the installation). None, with a warning in the log that says why, when there is no C
    compiler or no Python headers, or the source cannot be read, built or loaded: the callers
    then take their numpy path.

    Parameters
    ----------
    source : str
        The C file's path relative to the package (``"control/tube_kernel.c"``). It defines
        its module's init function as ``PyInit_`` + the ``MODULE_SYMBOL`` macro.
    """
    with _EXTENSION_LOCK:
        return _extension(source)


@cache
def _extension(source: str) -> ModuleType | None:
    cc = compiler_available()
    include = sysconfig.get_paths()["include"]
    if cc is None:
        log.warning("no C compiler ($CC, cc or gcc): %s runs in numpy", source)
        return None
    if not (Path(include) / "Python.h").exists():
        log.warning("no Python headers (%s/Python.h): %s runs in numpy", include, source)
        return None
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    path = Path(__file__).parent / source
    try:
        key = hashlib.sha256(EXTENSION_RECIPE + suffix.encode() + include.encode()
                             + path.read_bytes()).hexdigest()[:20]
        symbol = f"{path.stem}_{key}"
        includes = dict.fromkeys([include, sysconfig.get_paths()["platinclude"]])
        # macOS links an extension's Python symbols when the interpreter loads it
        link = ["-undefined", "dynamic_lookup"] if sys.platform == "darwin" else []

        def build(out: Path) -> None:
            _run_compiler([cc, "-O2", "-shared", "-fPIC", *(f"-I{i}" for i in includes),
                           f"-DMODULE_SYMBOL={symbol}", f'-DMODULE_NAME="{symbol}"', str(path),
                           "-o", str(out), *link, "-lm"])
        so, built = _in_cache(_cache_dir() / f"{symbol}{suffix}", build)
        if built:
            log.info("compiled %s to %s", source, so)
    except (OSError, subprocess.SubprocessError) as exc:
        log.warning("could not compile %s (%s): it runs in numpy", source, exc)
        return None
    try:
        spec = importlib.util.spec_from_file_location(symbol, so)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    except (OSError, ImportError) as exc:
        log.warning("could not load %s (%s): it runs in numpy", so, exc)
        return None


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
