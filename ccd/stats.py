"""The typed core of every result's stats (:data:`CORE_STATS`) and its provenance record."""

from __future__ import annotations

import platform

import h5py
import numpy as np

__all__ = ["CORE_STATS", "core_stats", "provenance"]


CORE_STATS = {
    "evaluations": "int: evaluations of the method's blackbox (rCCD) or IPOPT iterations",
    "t_total_s": "float: wall time of the solve (s)",
    "stop_reason": "str: the solver's or search's own words on why it stopped",
    "trace": "list of [evaluations, seconds, best objective]: each improvement",
    "options": "dict: the options as run (nested; defaults resolved)",
}


def core_stats(*, evaluations: int, t_total_s: float, stop_reason: str, trace: list,
               options: dict) -> dict:
    """Return the typed core of every result's stats (:data:`CORE_STATS`), checked."""
    out = {"evaluations": int(evaluations), "t_total_s": float(t_total_s),
           "stop_reason": str(stop_reason),
           "trace": [[int(t[0]), float(t[1]), float(t[2])] for t in trace],
           "options": dict(options)}
    return out


def provenance() -> dict:
    """Versions of ccd and of the solvers, the Python version and the time."""
    from importlib.metadata import PackageNotFoundError, version

    import casadi
    import scipy

    from ccd import __version__
    try:
        nomad = version("PyNomadBBO")
    except PackageNotFoundError:
        nomad = "unavailable"
    import datetime as _dt
    return {
        "ccd_version": __version__, "casadi": casadi.__version__, "numpy": np.__version__,
        "scipy": scipy.__version__, "h5py": h5py.__version__, "nomad": nomad,
        "python": platform.python_version(),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
