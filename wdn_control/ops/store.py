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
place, so that a kill during creation leaves no half store under the name; a creation
that fails -- a full disk, a file size limit -- removes what it built).

A writer (the nightly job, deploy, rollback) holds an exclusive ``flock`` on the store
file itself beside the site's lock file, so that a deleted lock file never lets a second
writer in. A read command opens the store read-only, and where SQLite cannot keep its
shared index beside it (a read-only folder), or the write-ahead log is missing while its
index lists committed frames (the ``-wal`` deleted while a night ran), it reads the file
alone (``immutable``) and says so: only ``PRAGMA quick_check`` calls a store damaged.
Every message names what was observed: SQLite's own error, the file size limit, the free
space, the permission the file system refused.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import resource
import sqlite3
import struct
import time
import urllib.parse
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

from wdn_control.errors import WdnError
from wdn_control.fileio import fsync_path, path_problem
from wdn_control.ops.faults import fault
from wdn_control.optimize.journal import Record, record_dict, record_of
from wdn_control.simulation.simulator import pid_alive

APPLICATION_ID = 0x57444E43  # "WDNC"
"""SQLite ``application_id`` of a wdn-control store."""
SCHEMA_VERSION = 2
"""SQLite ``user_version``: 2 adds ``store_meta`` and ``runs.base_deployment``
(version 1 is an unmarked store of earlier releases, adopted on first open)."""
TABLES = {"runs", "evaluations", "deployments"}
ROLLBACK_PENDING = "rollback_pending"
"""``store_meta`` key: the id of a rollback row whose command has not finished (latest
not yet repointed, or its outcome not yet returned): a retry completes it, never steps
back again."""
FULL_DISK_BYTES = 1 << 20
"""Less free space than this (for this user) is reported as a full disk."""

log = logging.getLogger("wdn_control.ops.store")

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
  wall_s REAL, acquisition REAL, at TEXT NOT NULL, margin REAL, failed TEXT,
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


def _connect(path: Path, mode: str = "rw") -> sqlite3.Connection:
    """An existing file opened (``mode`` ``rw``, ``ro`` or ``ro&immutable=1``); never
    created."""
    uri = f"file:{urllib.parse.quote(str(path.resolve()))}?mode={mode}"
    return sqlite3.connect(uri, uri=True, timeout=5.0, isolation_level=None)


def _beside(path: Path) -> tuple[Path, ...]:
    """The files SQLite keeps beside a store: its write-ahead log, its index, a journal."""
    return tuple(Path(f"{path}{s}") for s in ("-wal", "-shm", "-journal"))


def _unwritable(path: Path) -> str | None:
    """Why the store at ``path`` cannot be written, as the file system answers when asked
    (``access``, then the refused open for its reason; a file made in its folder); None:
    it can. The store file is never opened and closed when it is writable: a ``close``
    would drop the POSIX locks SQLite holds on it in this process."""
    if path.exists() and not os.access(path, os.W_OK):
        try:
            os.close(os.open(path, os.O_RDWR))
        except OSError as exc:
            return f"the file {path} cannot be opened for writing ({exc.strerror})"
        return f"the file {path} is not writable for this user"
    probe = path.with_name(f".{path.name}.{os.getpid()}.probe")
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    except FileExistsError:
        pass
    except OSError as exc:
        return (f"its folder {path.parent} takes no new file ({exc.strerror}), and SQLite "
                "keeps the store's write-ahead log and index beside it")
    try:
        probe.unlink()
    except OSError:
        pass
    return None


def _write_cause(path: Path) -> tuple[str, str]:
    """What was observed about writing the store (read-only, the file size limit, the
    free space) and what to do about it. Only what the system reports is named."""
    ro = _unwritable(path)
    if ro is not None:
        return f"the store is read-only: {ro}", "make the store's file and folder writable"
    found, todo = [], []
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if soft != resource.RLIM_INFINITY:
        sizes = ", ".join(f"{p.name} {p.stat().st_size} bytes" for p in
                          (path, *_beside(path), *path.parent.glob(f".{path.name}.*.new*")) if p.is_file())
        found.append(f"this process's file size limit (ulimit -f) is {soft} bytes"
                     + (f" ({sizes})" if sizes else ""))
        todo.append("raise the file size limit (ulimit -f; LimitFSIZE= in a systemd unit)")
    try:
        st = os.statvfs(path.parent)
        free: int | None = st.f_bavail * st.f_frsize
    except OSError:
        free = None
    if free is not None and free < FULL_DISK_BYTES:
        found.append(f"the disk is full ({free} bytes free on the file system of {path.parent})")
        todo.append(f"free space on the file system of {path.parent}")
    if found:
        return "; ".join(found), " and ".join(todo)
    return ("neither a full disk nor a file size limit was seen "
            + (f"({free // (1 << 20)} MB free, no file size limit)" if free is not None else "(no file size limit)"),
            "see SQLite's error")


def _full(exc: BaseException) -> bool:
    """SQLite's error is one of writing (a full disk, a file too large, a short write)."""
    name = getattr(exc, "sqlite_errorname", "")
    return name == "SQLITE_FULL" or (name.startswith("SQLITE_IOERR") and "READ" not in name)


def _sqlite_said(exc: BaseException) -> str:
    name = getattr(exc, "sqlite_errorname", "")
    return f"SQLite: {exc}" + (f", {name}" if name else "")


def _busy(exc: BaseException) -> bool:
    name = getattr(exc, "sqlite_errorname", "")
    return "locked" in str(exc) or name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED"))


def _wal_gap(path: Path) -> tuple[int, int] | None:
    """(frames the index lists, bytes of the -wal; -1: missing) when the store's
    write-ahead log is missing or shorter than its index (``-shm``) says: the log was
    deleted or truncated while the store was open. None: no index, or it agrees."""
    wal, shm = _beside(path)[:2]
    try:
        with open(shm, "rb") as fh:
            hdr = fh.read(20)
    except OSError:
        return None
    if len(hdr) < 20:
        return None
    version, _, _, init, _, szpage, frames = struct.unpack("=IIIBBHI", hdr)
    if version != 3007000 or not init or frames == 0:
        return None
    page = 65536 if szpage == 1 else szpage
    have = wal.stat().st_size if wal.is_file() else -1
    return (frames, have) if have < 32 + frames * (24 + page) else None


def _flock_holder(path: Path) -> int | None:
    """The pid holding an exclusive ``flock`` on ``path`` (Linux's /proc/locks), if any."""
    try:
        st = path.stat()
        rows = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    for row in rows:
        f = row.split()
        if len(f) >= 6 and f[1] == "FLOCK" and f[3] == "WRITE" and f[5] == dev:
            return int(f[4]) if f[4].isdigit() else None
    return None


def _quick_check_alone(path: Path) -> list[str]:
    """``PRAGMA quick_check`` of the store's file alone (read-only, its -wal and -shm
    not read); an error that stops it is its answer."""
    try:
        db = _connect(path, "ro&immutable=1")
        try:
            return [str(r[0]) for r in db.execute("PRAGMA quick_check")]
        finally:
            db.close()
    except sqlite3.Error as exc:
        return [str(exc)]


def _sweep_new(path: Path) -> None:
    """Remove what a killed creation left (``.<store>.<pid>.new``, its journal), when its
    process is gone."""
    for p in path.parent.glob(f".{path.name}.*.new*"):
        pid = p.name[len(path.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and not pid_alive(int(pid)):
            p.unlink(missing_ok=True)


def _create(path: Path, site: str) -> None:
    """A new, marked store at ``path``: built whole aside, then hard-linked into place
    (which fails if a file appeared meanwhile: that one is then identified, not replaced).
    A creation that fails removes what it built.

    Raises
    ------
    StoreError
        SQLite could not write the new store (full disk, file size limit, read-only).
    OSError
        the folder cannot be made or the file linked.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    _sweep_new(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.new")
    built = (tmp, Path(f"{tmp}-journal"))
    for p in built:
        p.unlink(missing_ok=True)
    try:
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
        fsync_path(tmp)
        try:
            os.link(tmp, path)
        except FileExistsError:
            return
        fsync_path(path.parent)
    except sqlite3.Error as exc:
        cause, todo = _write_cause(path)
        raise StoreError(f"{path}: the store could not be created: {cause} ({_sqlite_said(exc)}); "
                         f"nothing of it was kept ({tmp.name} removed) and no store exists yet: "
                         f"{todo}, then run again") from None
    finally:
        for p in built:
            p.unlink(missing_ok=True)


class Store:
    """A site's store file.

    Parameters
    ----------
    path : the SQLite file.
    site : the site opening it: a store belongs to one site, and another is refused.
        None: any (inspection and tests).
    create : create the store when no file exists at ``path`` (the nightly job); False
        (read commands): a missing store is a :class:`NoStoreError`.
    exclusive : a writer: hold an exclusive ``flock`` on the store file while it is open
        (another writer is refused with :class:`LockedError`, even if the site's lock
        file was deleted).
    read_only : a read command: the store opened read-only, never written (no WAL
        switch); a read-only folder, or a write-ahead log gone missing, is read from the
        file alone and said in :attr:`notes`.

    Raises
    ------
    StoreError
        the file is not a wdn-control store, is damaged, belongs to another site, is
        locked, read-only (for a writer) or cannot be written; it is left untouched.
    """

    def __init__(self, path: str | Path, site: str | None = None, *, create: bool = False,
                 exclusive: bool = False, read_only: bool = False) -> None:
        self.path = Path(path)
        self.notes: list[str] = []  # what a reader should know about what it reads
        self._held: int | None = None
        self._wal_ino: int | None = None
        self._wal_lost = False
        self.read_only = read_only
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
        if not read_only and self.path.is_file() and not os.access(self.path, os.W_OK):
            # SQLite would open it read-only, silently, and fail at the first write
            raise StoreError(f"{self.path}: the store is read-only: {_unwritable(self.path)}; this command "
                             "writes the store: make it writable; 'wdn-control runs' reads it as it is; "
                             "nothing was changed")
        try:
            if exclusive:
                self._hold()
            self.db = self._open_read() if read_only else _connect(self.path)
            try:
                self._identify(site)
                if not read_only:
                    self.db.execute("PRAGMA journal_mode=WAL")
                    self.db.execute("PRAGMA synchronous=FULL")
                    cols = {r[1] for r in self.db.execute("PRAGMA table_info(evaluations)")}
                    if "margin" not in cols:  # identified, but written before margins were kept
                        self.db.execute("ALTER TABLE evaluations ADD COLUMN margin REAL")
                    if "failed" not in cols:  # written before the failed limits were kept
                        self.db.execute("ALTER TABLE evaluations ADD COLUMN failed TEXT")
            except BaseException:
                self.db.close()
                raise
        except sqlite3.DatabaseError as exc:
            self._release()
            raise self._open_error(exc) from None
        except BaseException:
            self._release()
            raise

    def _hold(self) -> None:
        """The writer's exclusive ``flock`` on the store file itself (SQLite's own locks
        are POSIX locks, which a ``flock`` does not touch)."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError as exc:
            raise StoreError(f"{self.path}: the store cannot be opened ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            pid = _flock_holder(self.path)
            lock = _lock_path(self.path)
            raise LockedError(f"{self.path}: another process ({f'pid {pid}' if pid else 'its pid not known'}) "
                              f"is writing the store, although the site's lock file {lock} was free: "
                              "that lock file was deleted or replaced while it ran; this command is refused "
                              "and nothing was changed (run it again when that process has finished)") from None
        self._held = fd

    def _release(self) -> None:
        if self._held is not None:
            os.close(self._held)  # closing the descriptor releases its flock
            self._held = None

    def _open_read(self) -> sqlite3.Connection:
        """The store opened read-only: with its write-ahead log where SQLite can use it,
        else the file alone (``immutable``), the reason in :attr:`notes`."""
        gap = _wal_gap(self.path)
        if gap is not None:
            frames, have = gap
            wal = _beside(self.path)[0]
            pid = _flock_holder(self.path)
            held = (f"process {pid} holds the store (a night running) and still has the log open: leave "
                    "the store where it is; SQLite copies those changes into the file when that process "
                    "closes the store" if pid else
                    "no process holds the store; the next nightly opens it as its file has it")
            self.notes.append(f"{self.path}: its write-ahead log {wal.name} is "
                              f"{'missing' if have < 0 else f'{have} bytes long'} although its index lists "
                              f"{frames} committed frames: the changes since the last checkpoint are not in "
                              f"the store's file, and what is shown is the file alone (read-only, nothing "
                              f"changed); {held}")
            return _connect(self.path, "ro&immutable=1")
        db = _connect(self.path, "ro")
        try:
            db.execute("SELECT count(*) FROM sqlite_master").fetchone()
            return db
        except sqlite3.OperationalError as exc:
            db.close()
            ro = _unwritable(self.path)
            if ro is None or _busy(exc):
                raise
        wal = _beside(self.path)[0]
        size = wal.stat().st_size if wal.is_file() else 0
        self.notes.append(f"{self.path}: the store is read-only ({ro}); it is read as its file is, without "
                          "SQLite's shared index" + (f"; its write-ahead log {wal.name} ({size} bytes) is not "
                                                     "read, so changes not yet checkpointed are not shown"
                                                     if size else "")
                          + "; nightly, deploy and rollback need it writable")
        return _connect(self.path, "ro&immutable=1")

    def _open_error(self, exc: sqlite3.DatabaseError) -> StoreError:
        """The store could not be opened: what SQLite said and what was observed, the
        "damaged" advice only where ``PRAGMA quick_check`` finds damage."""
        said = _sqlite_said(exc)
        if _busy(exc):
            return StoreError(f"{self.path}: the store is locked by another process ({exc}); "
                              "try again when it has finished")
        problem = path_problem(self.path)
        if problem is not None:
            return StoreError(f"{self.path}: the store {problem} ({said}); nothing was changed")
        gap = _wal_gap(self.path)
        if gap is not None:
            frames, have = gap
            return StoreError(f"{self.path}: the store's write-ahead log {_beside(self.path)[0].name} is "
                              f"{'missing' if have < 0 else f'{have} bytes long'} although its index lists "
                              f"{frames} committed frames ({said}); nothing was changed: leave the store "
                              "where it is until the process that has it open has closed it")
        if not self.read_only:
            ro = _unwritable(self.path)
            if ro is not None:
                return StoreError(f"{self.path}: the store is read-only: {ro} ({said}); this command writes "
                                  "the store: make it writable (its file and its folder); 'wdn-control runs' "
                                  "reads it as it is; nothing was changed")
            if _full(exc):
                cause, todo = _write_cause(self.path)
                return StoreError(f"{self.path}: the store could not be opened for writing: {cause} ({said}); "
                                  f"nothing was changed: {todo}, then run again")
        check = _quick_check_alone(self.path)
        if check == ["ok"]:
            beside = ", ".join(f"{p.name} {p.stat().st_size} bytes" for p in _beside(self.path) if p.is_file())
            return StoreError(f"{self.path}: SQLite could not open the store ({said}), yet its file is "
                              "sound (PRAGMA quick_check: ok, the file read alone)"
                              + (f"; beside it: {beside}" if beside else "") + "; nothing was changed")
        return StoreError(f"{self.path}: the store is damaged or not a readable SQLite database ({said}; "
                          f"PRAGMA quick_check of its file: {'; '.join(check[:5])}); it was left untouched: "
                          "move it aside or restore a backup")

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
            if getattr(exc, "sqlite_errorname", "") not in ("SQLITE_CORRUPT", "SQLITE_NOTADB"):
                raise  # not the file's damage (I/O, a lock): named by _open_error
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
            if self.read_only:  # marked by the next writer; read as it is
                self._owner = owner
            else:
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
        if getattr(self, "_owner", None):
            return self._owner
        r = self.db.execute("SELECT value FROM store_meta WHERE key = 'site'").fetchone()
        return r[0] if r else ""

    def close(self) -> None:
        try:
            if self._wal_lost and not self.read_only:
                self._checkpoint()
            self.db.close()
        finally:
            self._release()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """One transaction. One that SQLite cannot write (a full disk, a file size limit, a
        read-only store) is rolled back whole and is a :class:`StoreError` naming what
        was observed."""
        try:
            self.db.execute("BEGIN IMMEDIATE")
            yield self.db
            self.db.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            self._abort()
            if _busy(exc):
                raise StoreError(f"{self.path}: the store is locked by another process ({exc}); "
                                 "nothing was changed: try again when it has finished") from None
            cause, todo = _write_cause(self.path)
            raise StoreError(f"{self.path}: the store could not be written: {cause} ({_sqlite_said(exc)}); "
                             "that step was rolled back whole and the store holds everything committed "
                             f"before it: {todo}, then run the command again") from None
        except BaseException:
            self._abort()
            raise
        self._watch_wal()

    def _abort(self) -> None:
        if self.db.in_transaction:
            try:
                self.db.execute("ROLLBACK")
            except sqlite3.Error:  # SQLite rolled it back itself
                pass

    def _watch_wal(self) -> None:
        """After a commit: if the store's write-ahead log was deleted or replaced under
        this connection (which keeps writing the unlinked file), every commit is
        checkpointed into the store file, so that nothing committed depends on a log
        that no other process can see."""
        try:
            ino: int | None = os.stat(_beside(self.path)[0]).st_ino
        except OSError:
            ino = None
        if not self._wal_lost:
            if ino is not None and self._wal_ino in (None, ino):
                self._wal_ino = ino
                return
            if ino is None and self._wal_ino is None:
                return  # not in WAL mode yet
            self._wal_lost = True
            log.warning("%s: its write-ahead log was deleted or replaced while this process had the store "
                        "open; each commit is now copied into the store file at once", self.path)
        self._checkpoint()

    def _checkpoint(self) -> None:
        try:
            self.db.execute("PRAGMA wal_checkpoint(FULL)").fetchall()
        except sqlite3.DatabaseError as exc:
            log.warning("%s: checkpoint failed (%s)", self.path, _sqlite_said(exc))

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
        rows = [RunRow(*r) for r in self.db.execute("SELECT * FROM runs WHERE site = ? ORDER BY id", (site,))]
        for r in rows:  # SQLite keeps any value in any column: an edited store is said, not run on
            for name in ("baseline_cost", "best_cost", "gate_passed"):
                v = getattr(r, name)
                if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                    raise self._damaged("runs", r.id, name, v, "a number or NULL")
        return rows

    def _damaged(self, table: str, row: int, column: str, value: object, expected: str) -> StoreError:
        shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
        return StoreError(f"{self.path}: table {table}, row {row}, column {column}: {shown}; "
                          f"expected {expected}. The store was edited or damaged outside the "
                          "tool: restore it from a backup (nothing was changed)")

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
                "acquisition, at, margin, failed) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", [(
                    run_id, d["i"], d["phase"], json.dumps(d["x"]), d["cost"], int(d["feasible"]),
                    json.dumps(list(d["reasons"])), d["wall_s"], d["acquisition"], now(),
                    d.get("margin"), json.dumps(list(d.get("failed") or ()))) for d in records])
            fault("evaluations")  # a kill here loses the whole batch, never half of it

    def evaluations(self, run_id: int) -> list[dict[str, Any]]:
        """The run's evaluation records, in index order."""
        # a read-only store of an earlier release may lack the failed limits: read as none
        cols = {r[1] for r in self.db.execute("PRAGMA table_info(evaluations)")}
        failed = "failed" if "failed" in cols else "NULL"
        rows = self.db.execute("SELECT i, phase, x, cost, feasible, reasons, wall_s, acquisition, "
                               f"margin, {failed} FROM evaluations WHERE run_id = ? ORDER BY i",
                               (run_id,))
        return [{"i": i, "phase": ph, "x": json.loads(x), "cost": c, "feasible": bool(f),
                 "reasons": json.loads(r or "[]"), "wall_s": w, "acquisition": a, "margin": m,
                 "failed": json.loads(fl or "[]")}
                for i, ph, x, c, f, r, w, a, m, fl in rows]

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

    def roll_back(self, site: str, to: Deployment) -> int:
        """A rollback row back to ``to`` and its pending mark (:data:`ROLLBACK_PENDING`), one
        transaction: until :meth:`rollback_done`, a retried rollback completes this one."""
        with self._tx() as db:
            cur = db.execute("INSERT INTO deployments (site, run_id, deployed_at, kind, folder, thresholds) "
                             "VALUES (?, ?, ?, 'rollback', ?, ?)",
                             (site, to.run_id, now(), to.folder, json.dumps(to.thresholds)))
            dep = int(cur.lastrowid)
            db.execute("INSERT OR REPLACE INTO store_meta VALUES (?, ?)", (ROLLBACK_PENDING, str(dep)))
            return dep

    def pending_rollback(self, site: str) -> Deployment | None:
        """The rollback whose command did not finish (killed after its row), if it is
        still the deployment in force; a deployment made since supersedes it."""
        r = self.db.execute("SELECT value FROM store_meta WHERE key = ?", (ROLLBACK_PENDING,)).fetchone()
        cur = self.current(site)
        if r is None or cur is None or cur.kind != "rollback" or str(cur.id) != r[0]:
            return None
        return cur

    def rollback_done(self, dep_id: int) -> None:
        """The rollback ``dep_id`` finished: ``latest`` points at it and its command returns."""
        with self._tx() as db:
            db.execute("DELETE FROM store_meta WHERE key = ? AND value = ?", (ROLLBACK_PENDING, str(dep_id)))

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
        out = []
        for i, s, r, d, k, f, t in rows:
            try:
                th = json.loads(t)
            except (TypeError, ValueError):
                raise self._damaged("deployments", i, "thresholds", t, "the deployed thresholds as JSON") from None
            if not isinstance(th, list):
                raise self._damaged("deployments", i, "thresholds", t, "the deployed thresholds as JSON")
            out.append(Deployment(i, s, r, d, k, f, th))
        return out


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


def _open_lock(lock: Path) -> int:
    """The lock file's descriptor, locked: retried when the file was deleted or replaced
    between its opening and its locking (the lock must be on the file the path names)."""
    for _ in range(5):
        try:
            lock.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            folder = "" if os.access(lock.parent, os.W_OK) else f": its folder {lock.parent} is not writable"
            raise StoreError(f"{lock}: the site's lock cannot be taken ({exc.strerror or exc}){folder}; "
                             "nightly, deploy and rollback write there: make [nightly] store's folder "
                             "writable ('wdn-control runs' reads the store as it is)") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BaseException:
            os.close(fd)
            raise
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)
    raise StoreError(f"{lock}: the lock file keeps being deleted or replaced while it is taken; "
                     "nothing was changed")


@contextmanager
def night_lock(store_path: Path, site: str) -> Iterator[None]:
    """One nightly run per store at a time: an exclusive ``flock`` (released even on
    SIGKILL). The holder writes its site and pid into the lock, so that a refusal names
    the site whose night is running, whichever config asked. A writer also holds a
    ``flock`` on the store file itself (``Store(exclusive=True)``): should this lock file
    be deleted while a night runs, the next writer is refused there."""
    lock = _lock_path(store_path)
    try:
        fd = _open_lock(lock)
    except BlockingIOError:
        try:
            with open(lock, "rb") as fh:
                holder = fh.read(300).decode(errors="replace").strip()
        except OSError:
            holder = ""
        who, _, since = holder.partition("\n")
        held = f"a nightly run of site {who!r}" if since else "a nightly run"
        raise LockedError(f"{held} is already running on store {store_path} ({since or holder or 'another process'}); "
                          f"this one (site {site!r}) is refused (lock {lock})") from None
    try:
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{site}\npid {os.getpid()}, since {now()}".encode(), 0)
        except OSError as exc:  # the lock holds; only its note for a refused run is missing
            log.warning("%s: the lock is held, but its holder could not be written (%s)", lock, exc.strerror)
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
