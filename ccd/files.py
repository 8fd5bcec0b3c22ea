"""Files written whole or not at all, and the checks made before writing one.

A design file (:meth:`ccd.result.Result.save`), a checkpoint or a report is written under a
temporary name beside its target and renamed into place (:func:`atomic_path`), with the
permissions the user's umask gives a new file. :func:`check_writable` and :func:`check_locked`
are run before any work, so that a design is never found and then lost.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import h5py

from ccd.errors import DesignFileError, ProblemDefinitionError

__all__ = ["atomic_path", "write_text_atomic", "check_locked", "check_writable"]


def check_writable(path: str | os.PathLike, option: str) -> None:
    """Raise ProblemDefinitionError unless a file can be written at ``path``, naming ``option``.

    Checked before any work, as saving will do it: the folder is created if needed and a
    temporary file is created in it and removed. An existing file is not touched.
    """
    path = Path(path)
    if path.is_dir():
        raise ProblemDefinitionError(f"{option} = {str(path)!r} is a folder; expected a file.")
    folder = path.parent
    for above in (folder, *folder.parents):  # the nearest existing ancestor must be a folder
        if above.exists():
            if not above.is_dir():
                raise ProblemDefinitionError(
                    f"{option} = {str(path)!r}: {str(above)!r} is a file, not a folder.")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=folder)
    except OSError as exc:
        raise ProblemDefinitionError(
            f"{option} = {str(path)!r}: cannot write a file in {str(folder)!r} "
            f"({exc.strerror or exc}).") from exc
    os.close(fd)
    os.unlink(tmp)


def _umask() -> int:
    """Return the process's umask (read without changing it where the platform allows)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    old = os.umask(0o022)  # elsewhere: read it by setting it, and put it back at once
    os.umask(old)
    return old


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    The file gets the permissions of a new file under the user's umask (0666 & ~umask), not
    the temporary file's 0600. On any exception, KeyboardInterrupt included, the temporary
    file is removed and ``path`` is untouched. The folder is created if needed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_locked(path: str | os.PathLike) -> None:
    """Raise DesignFileError if ``path`` is an HDF5 file another process holds open to write."""
    path = Path(path)
    if not path.is_file():
        return
    try:
        with h5py.File(path, "r"):
            pass
    except BlockingIOError as exc:
        raise DesignFileError(_locked_message(path)) from exc
    except OSError:  # not HDF5 (or unreadable): replacing it is the user's call
        pass


def _locked_message(path: Path) -> str:
    return (f"{str(path)!r} is locked by another writer (an HDF5 program has it open for "
            "writing); wait until it closes the file, or set HDF5_USE_FILE_LOCKING=FALSE to "
            "read it anyway.")


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write a text file whole or not at all (a temporary file, renamed into place)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path

