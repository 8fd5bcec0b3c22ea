"""The index of a sweep, ``OUT/sweep.json``: its format, each run's entry, resuming.

The settings a resumed sweep must share (:func:`_resume`), a point whose design file is
already in ``OUT`` (:func:`_recovered`) and a run's entry written from what its worker sent
back (:func:`_record`); the fields are in the ``ccd.sweep`` docstring.
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from pathlib import Path
from typing import Any

from ccd.errors import CCDError, ProblemDefinitionError

SWEEP_FORMAT = "ccd-sweep"
SWEEP_VERSION = 1
INDEX = "sweep.json"
FIGURE = "sweep.png"


def _utc(t: float | None = None) -> str:
    when = _dt.datetime.fromtimestamp(time.time() if t is None else t, _dt.UTC)
    return when.isoformat(timespec="seconds")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}"[:500] if text else type(exc).__name__


def _json(value) -> Any:
    """Return a JSON-ready copy (numbers as they are, anything else as its repr)."""
    return json.loads(json.dumps(value, default=repr))


def _record(fut, p: dict, entry: dict, out: Path) -> None:
    from ccd.result import Status
    times = entry.setdefault("times", {})
    times["finished"] = _utc()
    try:
        got = fut.result()
    except BaseException as exc:  # the run's error, or its worker lost every time
        if isinstance(exc, KeyboardInterrupt | SystemExit):
            raise
        entry.update(status="failed", error=_one_line(exc))
        return
    result = got["result"]
    times.update(started=_utc(got["started"]), run_s=got["run_s"])
    entry.update(worker=got["worker"], certificate=_json(got["certificate"]),
                 warnings=got["warnings"], result_status=result.status.value,
                 objective=float(result.objective), message=result.message)
    if result.status is Status.INTERRUPTED:  # a signal reached the worker: run it again
        entry["status"] = "interrupted"
        return
    file = f"{p['name']}.h5"
    result.save(out / file)
    entry.update(status="done", file=file)
    entry.pop("error", None)


def _resume(out: Path, header: dict) -> dict:
    """Return the runs of an earlier sweep in ``out`` (by name), checking its settings."""
    path = out / INDEX
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CCDError(f"out = {str(out)!r}: {INDEX} is not readable ({type(exc).__name__}); "
                       "remove it or use another folder.") from exc
    if not isinstance(doc, dict) or doc.get("format") != SWEEP_FORMAT:
        raise CCDError(f"out = {str(out)!r}: {INDEX} is not a ccd sweep index; use another "
                       "folder.")
    for key in ("source", "method", "variants", "overrides", "options", "draws", "seed"):
        if doc.get(key) != header[key]:
            raise ProblemDefinitionError(
                f"out = {str(out)!r} holds a sweep with {key} = {doc.get(key)!r}; this one has "
                f"{header[key]!r}; use another folder, or the same settings to resume it.")
    return {r["name"]: r for r in doc.get("runs", []) if isinstance(r, dict) and "name" in r}


def _recovered(out: Path, p: dict, entry: dict) -> dict:
    """Return the entry of a point, done when its design file is in ``out`` (recovered)."""
    file = out / f"{p['name']}.h5"
    if not file.is_file():
        if entry["status"] == "done":
            entry = {**entry, "status": "pending"}
        return entry
    from ccd.result import Status, load
    try:
        r = load(file)
    except CCDError:
        return entry
    if r.status is Status.INTERRUPTED:
        return entry
    cert = (r.stats.get("sweep") or {}).get("certificate")
    return {**entry, "status": "done", "file": file.name, "result_status": r.status.value,
            "objective": float(r.objective), "message": r.message, "certificate": cert,
            "worker": (r.stats.get("sweep") or {}).get("worker")}
