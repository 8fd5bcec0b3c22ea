"""Checkpoint and resume of a search: every evaluation, in order, written atomically.

A run with ``checkpoint=FILE`` keeps a :class:`Journal`: each search of the run (the binary
mode's phase one, the search, each back-off round) is one *segment* holding its evaluations in
the order they were made: the decision vector z and what the evaluation gave (design
objective, violation, failing step, reason, whether it raised) and when (seconds since the
segment began). The journal is written whole or not at all every ``checkpoint_every``
evaluations, at the end of each segment and when the run stops for any reason.

``resume=FILE`` reads it back. The search is deterministic for a seed (NOMAD, seeded and reset
before each run, proposes the same points in the same order when it gets the same answers),
so the resumed run asks for the same points: the block loop answers them from the journal
without evaluating them, in order, and evaluates from the first point the journal does not
hold. The resumed run therefore reaches the result of an uninterrupted run. A proposed point
that differs from the journal's (another ccd or NOMAD version) ends the replay of that segment
with a warning; what follows is evaluated.

The file is JSON (floats written with ``repr``, so they read back bit for bit; an infinite
objective is written ``Infinity``): ``format`` ``"ccd-checkpoint"``, ``version`` 1,
``problem`` (name), ``problem_digest`` (SHA-256 of the problem's names, units and arrays),
``options`` (the options that shape the search, compared on resume), ``segments`` (each
``{"label", "evaluations": [[z, f, h, k_fail, reason, raised, t], ...]}``), ``evaluations``
(the total), ``best`` ([z, f] of the best feasible evaluation, or null) and ``written`` (UTC).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from ccd.errors import CCDError, MissingFileError, ProblemDefinitionError

__all__ = ["Journal", "Segment", "CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "IGNORED_OPTIONS",
           "problem_digest", "search_options"]

CHECKPOINT_FORMAT = "ccd-checkpoint"
CHECKPOINT_VERSION = 1
# Options that may change between a run and its resumption: budgets (a longer or shorter run
# replays the same points), machine resources, output and the checkpoint itself.
IGNORED_OPTIONS = ("search.max_evals", "calibrate_evals", "workers", "progress", "checkpoint",
                   "checkpoint_every", "resume", "on_failure")


# Options added since checkpoints were first written, with the value the runs before them had
# (a checkpoint without the key resumes as that value): the mission tube's margins were
# numpy's before the compiled kernel.
ADDED_OPTIONS = {"controller.tube_kernel": False}
# why an option may differ without the user having changed it
_HINTS = {"controller.tube_kernel": "; its default follows compile and what this machine can "
                                    "build: set tube_kernel to the checkpoint's value"}


def problem_digest(problem) -> str:
    """SHA-256 of a problem's names, units, bounds, W, profiles, dt and n_steps."""
    from ccd.result import ProblemSummary
    s = ProblemSummary.from_problem(problem)
    h = hashlib.sha256()
    for key in sorted(vars(s)):
        if key in ("options", "source"):
            continue
        value = getattr(s, key)
        if isinstance(value, dict):
            value = {k: np.asarray(v).tolist() if isinstance(v, np.ndarray) else v
                     for k, v in sorted(value.items())}
        elif isinstance(value, np.ndarray):
            value = value.tolist()
        h.update(key.encode() + json.dumps(value, default=str).encode())
    return h.hexdigest()


def search_options(effective: dict) -> dict:
    """Return the flat dotted options that shape the search (``IGNORED_OPTIONS`` left out)."""
    flat: dict[str, Any] = {}

    def walk(d, prefix):
        for k, v in d.items():
            if isinstance(v, dict) and k in ("controller", "search", "discretisation"):
                walk(v, f"{prefix}{k}.")
            else:
                flat[prefix + k] = v
    walk(effective, "")
    return {k: v for k, v in flat.items() if k not in IGNORED_OPTIONS}


class Segment:
    """One search's evaluations: recorded ones, and the journal's to replay (module docs)."""

    def __init__(self, journal: Journal, label: str, old: list) -> None:
        self.journal, self.label = journal, label
        self.evaluations: list = []
        self._old, self._pos, self.diverged = old, 0, False

    def lookup(self, z: np.ndarray) -> tuple | None:
        """Return the journal's (f, h, k_fail, reason, raised, t) for z if it is next."""
        if self.diverged or self._pos >= len(self._old):
            return None
        entry = self._old[self._pos]
        if not np.array_equal(np.asarray(entry[0], float), np.asarray(z, float)):
            self.diverged = True
            from ccd.methods import warn_user
            warn_user(f"resume: the search proposed another point than the checkpoint at "
                      f"evaluation {self._pos + 1} of {self.label!r}; evaluating from there "
                      "(the result may differ from the interrupted run's).")
            return None
        self._pos += 1
        f, h, k_fail, reason, raised, t = entry[1:7]
        return float(f), float(h), int(k_fail), str(reason), bool(raised), float(t)

    @property
    def replayed(self) -> int:
        """Evaluations answered from the journal so far."""
        return self._pos

    def record(self, z, f, h, k_fail, reason, raised, t) -> None:
        """Keep one evaluation; write the journal every ``every`` new evaluations."""
        self.evaluations.append([[float(v) for v in np.asarray(z, float)], float(f), float(h),
                                 int(k_fail), str(reason), bool(raised), float(t)])
        self.journal.tick()

    def entries(self) -> list:
        """Return what the file holds of this segment.

        The evaluations recorded, then the journal's tail not yet replayed (an interrupted
        resumption loses nothing), unless the replay diverged.
        """
        tail = [] if self.diverged else self._old[self._pos:]
        return self.evaluations + list(tail)


class Journal:
    """The evaluations of one run, for ``checkpoint`` and ``resume`` (module docstring).

    Parameters
    ----------
    path : path-like or None
        Where to write (None: only replay).
    every : int
        New evaluations between two writes.
    header : dict
        ``problem``, ``problem_digest`` and ``options`` of this run.
    replay : list, optional
        Segments read from a checkpoint (:meth:`read`).
    """

    def __init__(self, path, every: int, header: dict, replay: list | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.every, self.header = max(int(every), 1), header
        self.segments: list[Segment] = []
        self._replay = list(replay or [])
        self._since = 0

    def segment(self, label: str) -> Segment:
        """Start the next search's segment (the n-th replays the journal's n-th)."""
        idx = len(self.segments)
        old = self._replay[idx]["evaluations"] if idx < len(self._replay) else []
        seg = Segment(self, label, old)
        self.segments.append(seg)
        return seg

    def tick(self) -> None:
        """Count one new evaluation; write every ``every``."""
        self._since += 1
        if self._since >= self.every:
            self.flush()

    def flush(self) -> None:
        """Write the journal whole or not at all (nothing without a path)."""
        if self.path is None:
            return
        self._since = 0
        segments = [{"label": s.label, "evaluations": s.entries()} for s in self.segments]
        # segments of the journal read but not reached yet (a resumption stopped early)
        segments += self._replay[len(self.segments):]
        best = None
        for seg in segments:
            for e in seg["evaluations"]:
                if e[2] == 0.0 and (best is None or e[1] < best[1]):
                    best = [e[0], e[1]]
        doc = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **self.header,
               "segments": segments,
               "evaluations": sum(len(s["evaluations"]) for s in segments), "best": best,
               "written": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}
        from ccd.result import write_text_atomic
        write_text_atomic(self.path, json.dumps(doc) + "\n")

    @staticmethod
    def read(path, header: dict) -> list:
        """Read a checkpoint's segments, checking that it belongs to this problem and options.

        Raises
        ------
        MissingFileError
            If the file does not exist.
        CCDError
            If it is not a ccd checkpoint or is damaged (the message names the field).
        ProblemDefinitionError
            If it was written for another problem or other options (naming the first one).
        """
        path = Path(path)
        if not path.is_file():
            raise MissingFileError(f"option resume = {str(path)!r}: no such checkpoint file.")
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CCDError(f"option resume = {str(path)!r} is not a readable checkpoint: "
                           f"{type(exc).__name__}: {str(exc).splitlines()[0]}") from exc
        if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
            raise CCDError(f"option resume = {str(path)!r} is not a ccd checkpoint (format "
                           f"{doc.get('format') if isinstance(doc, dict) else None!r}; "
                           f"expected {CHECKPOINT_FORMAT!r}).")
        if doc.get("version") != CHECKPOINT_VERSION:
            raise CCDError(f"checkpoint {str(path)!r} has version {doc.get('version')!r}; "
                           f"this ccd reads {CHECKPOINT_VERSION}.")
        if doc.get("problem_digest") != header["problem_digest"]:
            raise ProblemDefinitionError(
                f"checkpoint {str(path)!r} was written for another problem "
                f"({doc.get('problem')!r}, other names, bounds, W, profiles or mission); "
                f"expected {header['problem']!r} as now built.")
        old, new = doc.get("options"), header["options"]
        if not isinstance(old, dict):
            raise CCDError(f"checkpoint {str(path)!r}: field options is missing.")
        old = {**{k: v for k, v in ADDED_OPTIONS.items() if k in new}, **old}
        for key in sorted(set(old) | set(new)):
            if old.get(key) != new.get(key):
                hint = _HINTS.get(key, "")
                raise ProblemDefinitionError(
                    f"checkpoint {str(path)!r} was written with option {key} = "
                    f"{old.get(key)!r}; this run has {new.get(key)!r} (only "
                    f"{', '.join(IGNORED_OPTIONS[:3])} and the like may change on resume"
                    f"{hint}).")
        segments = doc.get("segments")
        if not isinstance(segments, list) or not all(
                isinstance(s, dict) and isinstance(s.get("evaluations"), list)
                and all(_entry_ok(e) for e in s["evaluations"]) for s in segments):
            raise CCDError(f"checkpoint {str(path)!r}: field segments is damaged; expected "
                           "lists of [z, f, h, k_fail, reason, raised, t].")
        return segments


def _entry_ok(e) -> bool:
    return (isinstance(e, list) and len(e) == 7 and isinstance(e[0], list)
            and all(isinstance(v, int | float) for v in e[0])
            and all(isinstance(v, int | float) for v in (e[1], e[2], e[3], e[6]))
            and isinstance(e[4], str))
