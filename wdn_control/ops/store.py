"""The durable run store: SQLite in WAL mode with runs, every evaluation and deployments.

A batch of evaluations is committed as one transaction as soon as it completes, so a
killed run loses at most the batch in flight and resumes exactly. Deployments are
append-only: a rollback adds a row that points back to an earlier run; nothing stored is
rewritten.

A store is identified before anything is written to it: SQLite's ``application_id``
(:data:`APPLICATION_ID`) and ``user_version`` (:data:`SCHEMA_VERSION`), then
``PRAGMA quick_check``, whose answer must be ``ok``, then the site it belongs to (one
store, one site). Only then is it switched to WAL. A file that fails any of these -- a
0-byte file, another program's database, a damaged one -- is refused and left exactly as
it was; a store is created only where no file exists (built aside, then linked into
place, so that a kill during creation leaves no half store under the name).
"""

from __future__ import annotations

import fcntl
import json
import os
import sqlite3
import time
import urllib.parse
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from wdn_control.errors import WdnError
from wdn_control.fileio import fsync_path
from wdn_control.ops.faults import fault
from wdn_control.optimize.journal import Record, record_dict, record_of

APPLICATION_ID = 0x57444E43  # "WDNC"
"""SQLite ``application_id`` of a wdn-control store."""
SCHEMA_VERSION = 2
"""SQLite ``user_version``: 2 adds ``store_meta`` and ``runs.base_deployment``
(version 1 is an unmarked store of earlier releases, adopted on first open)."""
TABLES = {"runs", "evaluations", "deployments"}

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  site TEXT NOT NULL, night TEXT NOT NULL, started_at TEXT NOT NULL, finished_at TEXT,
  status TEXT NOT NULL, folder TEXT NOT NULL, config_hash TEXT NOT NULL,
  baseline_label TEXT, baseline_cost REAL, best_cost REAL,
  gate_passed INTEGER, gate_reason TEXT, published TEXT, base_deployment INTEGER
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
CREATE TABLE IF NOT EXISTS store_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


class StoreError(WdnError, RuntimeError):
    """The store cannot be used (corrupt, locked, not a database)."""


class LockedError(StoreError):
    """Another nightly run of this site holds the lock."""


class NoStoreError(StoreError):
    """No store at the configured path (a read command never creates one)."""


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
    base_deployment: int | None = None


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


def _connect(path: Path) -> sqlite3.Connection:
    """An existing file opened read-write; never created (``mode=rw``)."""
    uri = f"file:{urllib.parse.quote(str(path.resolve()))}?mode=rw"
    return sqlite3.connect(uri, uri=True, timeout=5.0, isolation_level=None)


def _create(path: Path, site: str) -> None:
    """A new, marked store at ``path``: built whole aside, then hard-linked into place
    (which fails if a file appeared meanwhile: that one is then identified, not replaced)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.new")
    for p in (tmp, Path(f"{tmp}-journal")):
        p.unlink(missing_ok=True)
    db = sqlite3.connect(tmp, isolation_level=None)
    try:
        db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        db.execute("BEGIN IMMEDIATE")
        for stmt in SCHEMA.split(";"):
            if stmt.strip():
                db.execute(stmt)
        db.execute("INSERT INTO store_meta VALUES ('site', ?)", (site,))
        db.execute("COMMIT")
    finally:
        db.close()
    try:
        fsync_path(tmp)
        os.link(tmp, path)
        fsync_path(path.parent)
    except FileExistsError:
        pass
    finally:
        tmp.unlink(missing_ok=True)


class Store:
    """A site's store file.

    Parameters
    ----------
    path : the SQLite file.
    site : the site opening it: a store belongs to one site, and another is refused.
        None: any (inspection and tests).
    create : create the store when no file exists at ``path`` (the nightly job); False
        (read commands): a missing store is a :class:`NoStoreError`.

    Raises
    ------
    StoreError
        the file is not a wdn-control store, is damaged, belongs to another site or is
        locked; it is left untouched.
    """

    def __init__(self, path: str | Path, site: str | None = None, *, create: bool = False) -> None:
        self.path = Path(path)
        if not self.path.exists():
            if not create:
                raise NoStoreError(f"{self.path}: no store here; no night has run for this site yet, "
                                   "or [nightly] store names the wrong file")
            if not site:
                raise ValueError("a new store needs the name of its site")
            try:
                _create(self.path, site)
            except OSError as exc:
                raise StoreError(f"{self.path}: the store cannot be created ({exc.strerror or exc}); "
                                 "check [nightly] store and its folder's permissions") from None
        try:
            self.db = _connect(self.path)
            try:
                self._identify(site)
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute("PRAGMA synchronous=FULL")
                cols = {r[1] for r in self.db.execute("PRAGMA table_info(evaluations)")}
                if "margin" not in cols:  # identified, but written before margins were kept
                    self.db.execute("ALTER TABLE evaluations ADD COLUMN margin REAL")
            except BaseException:
                self.db.close()
                raise
        except sqlite3.DatabaseError as exc:
            msg = str(exc)
            if "locked" in msg:
                raise StoreError(f"{self.path}: the store is locked by another process ({msg}); "
                                 "try again when it has finished") from None
            raise StoreError(f"{self.path}: the store is not a readable SQLite database ({msg}); "
                             "it was left untouched: move it aside or restore a backup") from None

    def _identify(self, site: str | None) -> None:
        """Refuse anything but a sound store of this site; nothing is written before."""
        size = self.path.stat().st_size
        untouched = "it was left untouched: move it aside or restore a backup"
        if size == 0:
            raise StoreError(f"{self.path}: an empty file (0 bytes), not a wdn-control store; {untouched} "
                             "(a store is created only where no file exists)")
        with open(self.path, "rb") as fh:
            if fh.read(16) != b"SQLite format 3\x00":
                raise StoreError(f"{self.path}: the store is not a readable SQLite database (no SQLite "
                                 f"header); {untouched}")
        app = self.db.execute("PRAGMA application_id").fetchone()[0]
        version = self.db.execute("PRAGMA user_version").fetchone()[0]
        tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        legacy = app == 0 and version == 0 and TABLES <= tables
        if app != APPLICATION_ID and not legacy:
            raise StoreError(f"{self.path}: an SQLite database, but not a wdn-control store "
                             f"(application_id {app:#x}, tables: {', '.join(sorted(tables)) or 'none'}); "
                             f"{untouched}")
        if version > SCHEMA_VERSION:
            raise StoreError(f"{self.path}: a store of a newer wdn-control (schema {version}, this one "
                             f"reads {SCHEMA_VERSION}); {untouched}")
        try:
            check = [r[0] for r in self.db.execute("PRAGMA quick_check")]
        except sqlite3.DatabaseError as exc:  # so damaged that the check itself stops
            if "locked" in str(exc):
                raise
            check = [str(exc)]
        if check != ["ok"]:
            raise StoreError(f"{self.path}: the store is damaged (SQLite quick_check: "
                             f"{'; '.join(map(str, check[:5]))}); {untouched}")
        if legacy:
            sites = {r[0] for r in self.db.execute("SELECT site FROM runs UNION SELECT site FROM deployments")}
            owner = site if site and sites <= {site} else (next(iter(sites)) if len(sites) == 1 else None)
            if owner is None:
                raise StoreError(f"{self.path}: a store of an earlier release holding sites "
                                 f"{', '.join(sorted(sites)) or 'none'}; open it with its site's config")
            self._upgrade(owner)
        elif version < SCHEMA_VERSION:  # pragma: no cover - no older marked schema yet
            raise StoreError(f"{self.path}: store schema {version} is not known; {untouched}")
        owner = self.site
        if site is not None and owner != site:
            raise StoreError(f"{self.path}: this store belongs to site {owner!r}, not {site!r}: "
                             "every site needs its own [nightly] store; nothing was changed")

    def _upgrade(self, site: str) -> None:
        """An unmarked store of an earlier release becomes a marked one, in one transaction."""
        cols = {r[1] for r in self.db.execute("PRAGMA table_info(runs)")}
        self.db.execute("BEGIN IMMEDIATE")
        if "base_deployment" not in cols:
            self.db.execute("ALTER TABLE runs ADD COLUMN base_deployment INTEGER")
        self.db.execute("CREATE TABLE IF NOT EXISTS store_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
        self.db.execute("INSERT OR REPLACE INTO store_meta VALUES ('site', ?)", (site,))
        self.db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        self.db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        self.db.execute("COMMIT")

    @property
    def site(self) -> str:
        """The site this store belongs to."""
        r = self.db.execute("SELECT value FROM store_meta WHERE key = 'site'").fetchone()
        return r[0] if r else ""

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
                  folder_of: Callable[[int], str], base_deployment: int | None = None) -> int:
        """A new running run; its work folder, named after its id, in the same transaction.
        ``base_deployment``: the deployment in force as it starts (its baseline)."""
        with self._tx() as db:
            cur = db.execute("INSERT INTO runs (site, night, started_at, status, folder, config_hash, "
                             "base_deployment) VALUES (?, ?, ?, 'running', '', ?, ?)",
                             (site, night, now(), config_hash, base_deployment))
            run_id = int(cur.lastrowid)
            db.execute("UPDATE runs SET folder = ? WHERE id = ?", (folder_of(run_id), run_id))
            return run_id

    def finish_run(self, run_id: int, status: str, **fields: Any) -> None:
        cols = ["status = ?", "finished_at = ?"] + [f"{k} = ?" for k in fields]
        with self._tx() as db:
            db.execute(f"UPDATE runs SET {', '.join(cols)} WHERE id = ?",
                       (status, now(), *fields.values(), run_id))

    def complete_run(self, run_id: int, fields: Mapping[str, Any],
                     deployment: tuple[str, str, list[dict[str, Any]]] | None = None) -> None:
        """The run done and, when ``deployment`` = (kind, folder, thresholds), its
        deployment row -- one transaction: a deployed run is never left running."""
        cols = ["status = 'done'", "finished_at = ?"] + [f"{k} = ?" for k in fields]
        with self._tx() as db:
            db.execute(f"UPDATE runs SET {', '.join(cols)} WHERE id = ?", (now(), *fields.values(), run_id))
            if deployment is not None:
                kind, folder, thresholds = deployment
                site = db.execute("SELECT site FROM runs WHERE id = ?", (run_id,)).fetchone()[0]
                db.execute("INSERT INTO deployments (site, run_id, deployed_at, kind, folder, thresholds) "
                           "VALUES (?, ?, ?, ?, ?, ?)", (site, run_id, now(), kind, folder, json.dumps(thresholds)))

    def mark_publishing(self, run_id: int, folder: str) -> None:
        """The folder a run will publish into, recorded before it is written (a pending
        publication: a resumed run publishes under the same name, never ``-2``)."""
        with self._tx() as db:
            db.execute("UPDATE runs SET published = ? WHERE id = ?", (folder, run_id))

    def done_run(self, site: str, night: str) -> RunRow | None:
        """The site's finished run of ``night``, if any (a night runs at most once)."""
        r = self.db.execute("SELECT * FROM runs WHERE site = ? AND night = ? AND status = 'done' "
                            "ORDER BY id DESC LIMIT 1", (site, night)).fetchone()
        return RunRow(*r) if r else None

    def abandon_stale(self, site: str, config_hash: str) -> list[int]:
        """Running runs of another config (edited since) can never resume: abandoned."""
        with self._tx() as db:
            ids = [i for (i,) in db.execute("SELECT id FROM runs WHERE site = ? AND status = 'running' "
                                            "AND config_hash != ?", (site, config_hash))]
            db.executemany("UPDATE runs SET status = 'abandoned', finished_at = ? WHERE id = ?",
                           [(now(), i) for i in ids])
        return ids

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
            fault("evaluations")  # a kill here loses the whole batch, never half of it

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

    def deployment(self, dep_id: int) -> Deployment | None:
        r = self.db.execute("SELECT id, site, run_id, deployed_at, kind, folder, thresholds "
                            "FROM deployments WHERE id = ?", (dep_id,)).fetchone()
        return None if r is None else Deployment(*r[:6], json.loads(r[6]))

    def chain(self, site: str) -> list[Deployment]:
        """The deployments still in force, oldest first, the current one last.

        A deployment (gate or approval) is pushed (a second one of the same run replaces
        it); a rollback pops the current one and stands for the one it returns to. So
        rolling back twice walks back the chain (1, 2, rollback -> 1, rollback -> nothing
        before 1), it never re-deploys what it just rolled back.
        """
        stack: list[Deployment] = []
        for d in self.deployments(site):
            if d.kind == "rollback":
                if stack:
                    stack.pop()
                while stack and stack[-1].run_id != d.run_id:
                    stack.pop()
                if stack:
                    stack[-1] = d
                else:
                    stack.append(d)
            elif stack and stack[-1].run_id == d.run_id:
                stack[-1] = d
            else:
                stack.append(d)
        return stack

    def current(self, site: str) -> Deployment | None:
        """The deployment in force (what ``latest`` must point at)."""
        c = self.chain(site)
        return c[-1] if c else None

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
        fault("batch-committed")


def _lock_path(store_path: Path) -> Path:
    return store_path.with_suffix(store_path.suffix + ".lock")


@contextmanager
def night_lock(store_path: Path, site: str) -> Iterator[None]:
    """One nightly run per store at a time: an exclusive ``flock`` (released even on
    SIGKILL). The holder writes its site and pid into the lock, so that a refusal names
    the site whose night is running, whichever config asked."""
    lock = _lock_path(store_path)
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise StoreError(f"{lock}: the site's lock cannot be taken ({exc.strerror or exc}); "
                         "check [nightly] store and its folder's permissions") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 300, 0).decode(errors="replace").strip()
        os.close(fd)
        who, _, since = holder.partition("\n")
        held = f"a nightly run of site {who!r}" if since else "a nightly run"
        raise LockedError(f"{held} is already running on store {store_path} ({since or holder or 'another process'}); "
                          f"this one (site {site!r}) is refused (lock {lock})") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{site}\npid {os.getpid()}, since {now()}".encode(), 0)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextmanager
def try_lock(store_path: Path, site: str) -> Iterator[bool]:
    """The lock if it is free (True), else nothing (False): a read command recovers a
    store only when no night is running."""
    held = night_lock(store_path, site)
    try:
        held.__enter__()
    except LockedError:
        yield False
        return
    try:
        yield True
    finally:
        held.__exit__(None, None, None)
