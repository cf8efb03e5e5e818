"""Where a run's evaluations are kept as they complete: the journal behind the loop.

One protocol, two homes: :class:`JsonlJournal` (the ``evaluations.jsonl`` log of an
``optimize`` run folder) and the nightly store (``wdn_control.ops.store``). Both write
and read a record through the same codec (:func:`record_dict`, :func:`record_of`), so an
evaluation has one shape wherever it is kept. A batch is appended as a unit; on resume
the loop replays what the journal holds, in order, and goes on from there.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from wdn_control.errors import InputError
from wdn_control.optimize.optimizer import Trial


@dataclass(frozen=True)
class Record:
    """One journalled evaluation: its index in the run, the trial, and why it was proposed."""

    index: int
    trial: Trial
    note: str = ""


class Journal(Protocol):
    """What the loop needs from a journal."""

    def replay(self) -> list[Record]:
        """The records kept so far, in index order."""
        ...

    def append(self, records: Sequence[Record]) -> None:
        """Keep a batch of new records durably, as one unit."""
        ...


def _finite(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def _nan_if_none(v: float | None) -> float:
    return float("nan") if v is None else float(v)


def record_dict(rec: Record, names: Sequence[str]) -> dict[str, Any]:
    """A record as JSON-ready data: x by coordinate name (m), cost (nan -> None), verdict."""
    t = rec.trial
    return {
        "i": rec.index, "phase": t.phase, "x": dict(zip(names, t.x)),
        "cost": _finite(t.cost), "feasible": t.feasible, "reasons": list(t.reasons),
        "wall_s": round(t.wall_s, 6), "acquisition": _finite(t.acquisition),
        "margin": _finite(t.margin), "failed": [list(f) for f in t.failed], "note": rec.note, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def record_of(d: Mapping[str, Any], names: Sequence[str]) -> Record:
    """The inverse of :func:`record_dict`.

    Raises
    ------
    KeyError, TypeError, ValueError
        when ``d`` is not a record of a space with these coordinate names.
    """
    x = tuple(float(d["x"][k]) for k in names)
    t = Trial(x, float("nan") if d["cost"] is None else float(d["cost"]), bool(d["feasible"]),
              d["phase"], tuple(d.get("reasons") or ()), float(d.get("wall_s") or 0.0),
              d.get("acquisition"), _nan_if_none(d.get("margin")),
              tuple((str(c), str(s), float(m), float(lim), int(n))
                    for c, s, m, lim, n in d.get("failed") or ()))
    return Record(int(d["i"]), t, d.get("note") or "")


class JsonlJournal:
    """A JSON-lines evaluation log, one line per evaluation, fsynced per batch.

    Parameters
    ----------
    path : the log file (``evaluations.jsonl`` of a run folder).
    names : the coordinate names of the run's space.
    """

    def __init__(self, path: str | Path, names: Sequence[str]) -> None:
        self.path = Path(path)
        self.names = tuple(names)

    def replay(self) -> list[Record]:
        """Records of the log; a torn last line (killed while writing) is ignored."""
        out: list[Record] = []
        if not self.path.exists():
            return out
        lines = self.path.read_text(encoding="utf-8").splitlines()
        for n, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                out.append(record_of(json.loads(line), self.names))
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                if n == len(lines):
                    break
                raise InputError(f"{self.path}: line {n}: not an evaluation record ({exc})") from None
        return out

    def append(self, records: Sequence[Record]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write("".join(json.dumps(record_dict(r, self.names)) + "\n" for r in records))
            fh.flush()
            os.fsync(fh.fileno())

    def is_empty(self) -> bool:
        return not self.path.exists() or self.path.stat().st_size == 0
