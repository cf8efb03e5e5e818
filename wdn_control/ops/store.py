"""The durable run store: SQLite in WAL mode with runs, every evaluation and deployments.

Evaluations are committed one by one as they complete, so a killed run loses only the
evaluation in flight. Deployments are append-only: a rollback adds a row that points
back to an earlier run; nothing stored is rewritten.
"""

from __future__ import annotations

import fcntl
import json
import os
import sqlite3
import time
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from wdn_control.errors import WdnError
from wdn_control.optimize.journal import Record, record_dict, record_of

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  site TEXT NOT NULL, night TEXT NOT NULL, started_at TEXT NOT NULL, finished_at TEXT,
  status TEXT NOT NULL, folder TEXT NOT NULL, config_hash TEXT NOT NULL,
  baseline_label TEXT, baseline_cost REAL, best_cost REAL,
  gate_passed INTEGER, gate_reason TEXT, published TEXT
);
CREATE TABLE IF NOT EXISTS evaluations (
  run_id INTEGER NOT NULL REFERENCES runs(id), i INTEGER NOT NULL,
  phase TEXT, x TEXT NOT NULL, cost REAL, feasible INTEGER NOT NULL, reasons TEXT,
  wall_s REAL, acquisition REAL, at TEXT NOT NULL, margin REAL,
  PRIMARY KEY (run_id, i)
);
CREATE TABLE IF NOT EXISTS deployments (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  site TEXT NOT NULL, run_id INTEGER NOT NULL REFERENCES runs(id), deployed_at TEXT NOT NULL,
  kind TEXT NOT NULL, folder TEXT NOT NULL, thresholds TEXT NOT NULL
);
"""


class StoreError(WdnError, RuntimeError):
    """The store cannot be used (corrupt, locked, not a database)."""


class LockedError(StoreError):
    """Another nightly run of this site holds the lock."""


@dataclass(frozen=True)
class RunRow:
    id: int
    site: str
    night: str
    started_at: str
    finished_at: str | None
    status: str
    folder: str
    config_hash: str
    baseline_label: str | None
    baseline_cost: float | None
    best_cost: float | None
    gate_passed: int | None
    gate_reason: str | None
    published: str | None


@dataclass(frozen=True)
class Deployment:
    id: int
    site: str
    run_id: int
    deployed_at: str
    kind: str  # "gate" | "approved" | "rollback"
    folder: str
    thresholds: list[dict[str, Any]]


def now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class Store:
    """A site's store file.

    Parameters
    ----------
    path : the SQLite file (created with its schema when missing).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existed = self.path.exists() and self.path.stat().st_size > 0
        try:
            self.db = sqlite3.connect(self.path, timeout=5.0, isolation_level=None)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")
            if existed:
                self.db.execute("PRAGMA quick_check").fetchone()
                tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
                if not {"runs", "evaluations", "deployments"} <= tables:
                    raise StoreError(f"{self.path}: an SQLite file, but not a wdn-control store "
                                     f"(tables: {', '.join(sorted(tables)) or 'none'}); left untouched")
            self.db.executescript(SCHEMA)
            cols = {r[1] for r in self.db.execute("PRAGMA table_info(evaluations)")}
            if "margin" not in cols:  # a store written before margins were journalled
                self.db.execute("ALTER TABLE evaluations ADD COLUMN margin REAL")
        except sqlite3.DatabaseError as exc:
            msg = str(exc)
            if "locked" in msg:
                raise StoreError(f"{self.path}: the store is locked by another process ({msg}); "
                                 "try again when it has finished") from None
            raise StoreError(f"{self.path}: the store is not a readable SQLite database ({msg}); "
                             "it was left untouched: move it aside or restore a backup") from None

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        try:
            self.db.execute("BEGIN IMMEDIATE")
            yield self.db
            self.db.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            if self.db.in_transaction:
                self.db.execute("ROLLBACK")
            raise StoreError(f"{self.path}: {exc}") from None
        except BaseException:
            if self.db.in_transaction:
                self.db.execute("ROLLBACK")
            raise

    # -- runs -------------------------------------------------------------------------------
    def start_run(self, site: str, night: str, config_hash: str,
                  folder_of: Callable[[int], str]) -> int:
        """A new running run; its work folder, named after its id, in the same transaction."""
        with self._tx() as db:
            cur = db.execute("INSERT INTO runs (site, night, started_at, status, folder, config_hash) "
                             "VALUES (?, ?, ?, 'running', '', ?)", (site, night, now(), config_hash))
            run_id = int(cur.lastrowid)
            db.execute("UPDATE runs SET folder = ? WHERE id = ?", (folder_of(run_id), run_id))
            return run_id

    def finish_run(self, run_id: int, status: str, **fields: Any) -> None:
        cols = ["status = ?", "finished_at = ?"] + [f"{k} = ?" for k in fields]
        with self._tx() as db:
            db.execute(f"UPDATE runs SET {', '.join(cols)} WHERE id = ?",
                       (status, now(), *fields.values(), run_id))

    def run(self, run_id: int) -> RunRow:
        r = self.db.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        if r is None:
            raise StoreError(f"{self.path}: no run with id {run_id}")
        return RunRow(*r)

    def runs(self, site: str) -> list[RunRow]:
        return [RunRow(*r) for r in self.db.execute("SELECT * FROM runs WHERE site = ? ORDER BY id", (site,))]

    def unfinished(self, site: str, config_hash: str) -> RunRow | None:
        r = self.db.execute("SELECT * FROM runs WHERE site = ? AND status = 'running' AND config_hash = ? "
                            "ORDER BY id DESC LIMIT 1", (site, config_hash)).fetchone()
        return RunRow(*r) if r else None

    # -- evaluations ------------------------------------------------------------------------
    def add_evaluations(self, run_id: int, records: Sequence[Mapping[str, Any]]) -> None:
        """A batch of evaluation records (:func:`~wdn_control.optimize.journal.record_dict`
        shape), committed as one transaction."""
        with self._tx() as db:
            db.executemany(
                "INSERT INTO evaluations (run_id, i, phase, x, cost, feasible, reasons, wall_s, "
                "acquisition, at, margin) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", [(
                    run_id, d["i"], d["phase"], json.dumps(d["x"]), d["cost"], int(d["feasible"]),
                    json.dumps(list(d["reasons"])), d["wall_s"], d["acquisition"], now(),
                    d.get("margin")) for d in records])

    def evaluations(self, run_id: int) -> list[dict[str, Any]]:
        """The run's evaluation records, in index order."""
        rows = self.db.execute("SELECT i, phase, x, cost, feasible, reasons, wall_s, acquisition, "
                               "margin FROM evaluations WHERE run_id = ? ORDER BY i", (run_id,))
        return [{"i": i, "phase": ph, "x": json.loads(x), "cost": c, "feasible": bool(f),
                 "reasons": json.loads(r or "[]"), "wall_s": w, "acquisition": a, "margin": m}
                for i, ph, x, c, f, r, w, a, m in rows]

    def best_evaluations(self, site: str, k: int, before_run: int) -> list[dict[str, float]]:
        """The ``k`` cheapest feasible evaluations of the site's runs before ``before_run``."""
        rows = self.db.execute(
            "SELECT e.x FROM evaluations e JOIN runs r ON r.id = e.run_id WHERE r.site = ? "
            "AND r.id < ? AND e.feasible = 1 ORDER BY e.cost ASC, e.run_id, e.i LIMIT ?",
            (site, before_run, k))
        return [json.loads(x) for (x,) in rows]

    # -- deployments ----------------------------------------------------------------------
    def deploy(self, site: str, run_id: int, kind: str, folder: str,
               thresholds: list[dict[str, Any]]) -> int:
        with self._tx() as db:
            cur = db.execute("INSERT INTO deployments (site, run_id, deployed_at, kind, folder, thresholds) "
                             "VALUES (?, ?, ?, ?, ?, ?)", (site, run_id, now(), kind, folder, json.dumps(thresholds)))
            return int(cur.lastrowid)

    def deployments(self, site: str) -> list[Deployment]:
        rows = self.db.execute("SELECT id, site, run_id, deployed_at, kind, folder, thresholds "
                               "FROM deployments WHERE site = ? ORDER BY id", (site,))
        return [Deployment(i, s, r, d, k, f, json.loads(t)) for i, s, r, d, k, f, t in rows]


class StoreJournal:
    """A nightly run's journal in the store: the loop replays and appends its evaluations here.

    Parameters
    ----------
    store : the open store.
    run_id : the run whose evaluations these are.
    names : the coordinate names of the run's space.
    """

    def __init__(self, store: Store, run_id: int, names: Sequence[str]) -> None:
        self.store, self.run_id, self.names = store, run_id, tuple(names)

    def replay(self) -> list[Record]:
        try:
            return [record_of(d, self.names) for d in self.store.evaluations(self.run_id)]
        except (KeyError, TypeError, ValueError) as exc:
            raise StoreError(f"{self.store.path}: run {self.run_id}: an evaluation does not fit "
                             f"the site's pumps and periods ({exc}); start afresh with --fresh") from None

    def append(self, records: Sequence[Record]) -> None:
        self.store.add_evaluations(self.run_id, [record_dict(r, self.names) for r in records])


@contextmanager
def night_lock(store_path: Path, site: str) -> Iterator[None]:
    """One nightly run per site at a time: an exclusive ``flock`` (released even on SIGKILL)."""
    lock = store_path.with_suffix(store_path.suffix + ".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise LockedError(f"a nightly run of site {site!r} is already running ({holder}); "
                          f"this one is refused (lock {lock})") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}, since {now()}".encode(), 0)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
