"""The store and the outbox when they are not what they should be, one fault at a time:
the store deleted or misnamed, ``latest`` replaced by a real folder or left dangling, a
store on a full disk or a read-only one, its write-ahead log deleted mid-night, the lock
file deleted mid-night, and a rollback killed at each of its steps.

Real processes of the real CLI, real signals (SIGKILL at the named ``WDN_FAULT`` phases,
wdn_control/ops/faults.py), real SQLite, a real file size limit and real read-only
files. Each asserts that nothing is lost (the deployment chain, ``latest``, every
evaluation once), that nothing temporary is left, and that the message names what was
observed (exit 2, no traceback) where a command must stop.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import time
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import forkcli
import numpy as np
import pytest
from conftest import clear_error, nightly_site

from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.site import load_site
from wdn_control.ops.publish import repoint_latest
from wdn_control.ops.store import Store, night_lock
from wdn_control.records.run import thresholds_of

pytestmark = pytest.mark.slow  # every test here runs real CLI processes

SERIAL = ('executor = "processes"', 'executor = "serial"')


# -- helpers (as in test_faults.py) ------------------------------------------------------------
def make_site(tmp_path: Path, budget: int = 2, margin: float = 0.01, store: Path | None = None,
              cfg: str = "site.toml") -> Path:
    return nightly_site(tmp_path, SERIAL, budget=budget, margin=margin, store=store, cfg=cfg)


def cli(*args, fault: str | None = None, timeout=600, **kw):
    env = {**os.environ, "COLUMNS": "200"}
    env.pop("WDN_FAULT", None)
    if fault:
        env["WDN_FAULT"] = fault
    return forkcli.run([*args], check=False, capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


def popen_night(cfg: Path) -> subprocess.Popen:
    env = {**os.environ, "COLUMNS": "200"}
    env.pop("WDN_FAULT", None)
    return forkcli.Popen(["nightly", "--config", str(cfg), "--once"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def night(cfg: Path, *extra: str, **kw):
    return cli("nightly", "--config", str(cfg), "--once", *extra, **kw)


def no_leftovers(tmp_path: Path, db: Path) -> None:
    """Nothing temporary: no hidden file in the outbox, no half-built store beside it."""
    outbox = tmp_path / "outbox"
    hidden = [p.name for p in outbox.iterdir() if p.name.startswith(".")] if outbox.is_dir() else []
    assert hidden == [], hidden
    assert list(db.parent.glob(f".{db.name}.*")) == []


def intact(tmp_path: Path, db: Path | None = None, gone: tuple[str, ...] = ()) -> Store:
    """The outbox and the store agree: no leftovers, ``latest`` the store's current
    deployment (a link to its folder, unless that folder is one of ``gone``), every
    run's evaluations 0..n-1 once, every done run's folder whole (but ``gone``)."""
    db = db or tmp_path / "store.sqlite"
    no_leftovers(tmp_path, db)
    st = Store(db)
    cur = st.current("demo")
    link = tmp_path / "outbox" / "latest"
    if cur is None:
        assert not link.exists()
    elif Path(cur.folder).name not in gone:
        assert link.is_symlink() and link.resolve() == Path(cur.folder).resolve()
    for r in st.runs("demo"):
        idx = [e["i"] for e in st.evaluations(r.id)]
        assert idx == list(range(len(idx)))
        if r.status == "done" and Path(r.published).name not in gone:
            assert (Path(r.published) / "report.html").is_file() and (Path(r.published) / "run.json").is_file()
    return st


def deployed_runs(tmp_path: Path, cfg: Path, k: int, db: Path | None = None) -> list[int]:
    """``k`` done runs of earlier nights whose gate passed, each with a published folder
    ``night-j`` (run.json, rules, report) and the site's real thresholds, deployed in
    order; latest -> the last."""
    space = ThresholdSpace(load_site(cfg).cfg.pumps)
    lo, hi = space.lower_bounds, space.upper_bounds
    ids = []
    with Store(db or tmp_path / "store.sqlite", "demo", create=True) as st:
        for j in range(1, k + 1):
            x = np.where([n.endswith("on_below") for n in space.names], lo + 0.3 * (hi - lo), lo + 0.7 * (hi - lo))
            th = [asdict(t) for t in thresholds_of(space, x)]
            folder = tmp_path / "outbox" / f"night-{j}"
            folder.mkdir(parents=True)
            rid = st.start_run("demo", f"2026-12-0{j}", "h", str)
            (folder / "run.json").write_text(json.dumps({"site": "demo", "night": f"2026-12-0{j}",
                                                         "gate": {"passed": True, "reason": "published",
                                                                  "run_id": rid}}))
            for f in ("rules.inp", "scada.csv", "report.html"):
                (folder / f).write_text("x")
            st.complete_run(rid, {"gate_passed": 1, "gate_reason": "published", "published": str(folder)},
                            ("gate", str(folder), th))
            ids.append(rid)
        repoint_latest(tmp_path / "outbox", folder)
    return ids


def chain(db: Path) -> list[int]:
    with Store(db) as st:
        return [d.run_id for d in st.chain("demo")]


def latest_name(tmp_path: Path) -> str:
    link = tmp_path / "outbox" / "latest"
    assert link.is_symlink(), "latest is not a link"
    return link.resolve().name


def wait_for(pred, timeout: float = 120.0, what: str = "") -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def stored(db: Path, mode: str = "ro") -> int:
    """How many evaluations the store holds (``mode=ro``: as SQLite sees it;
    ``ro&immutable=1``: its file alone, without its write-ahead log)."""
    try:
        c = sqlite3.connect(f"file:{db}?mode={mode}", uri=True, timeout=1)
        try:
            return c.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0]
        finally:
            c.close()
    except sqlite3.Error:
        return 0


@contextmanager
def read_only(path: Path):
    """``path`` (a file or a folder) made read-only for real: its mode for a user; for
    root, whom a mode does not stop, ``chattr +i`` (skipped where that fails)."""
    if os.geteuid() != 0:
        mode = path.stat().st_mode
        path.chmod(mode & ~0o222)
        try:
            yield
        finally:
            path.chmod(mode)
        return
    if shutil.which("chattr") is None:
        pytest.skip("running as root, whom a file mode does not stop, and chattr is not installed "
                    "to make the store immutable")
    r = subprocess.run(["chattr", "+i", str(path)], check=False, capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"running as root, whom a file mode does not stop, and chattr +i fails on this "
                    f"file system ({r.stderr.strip()})")
    try:
        yield
    finally:
        subprocess.run(["chattr", "-i", str(path)], check=True)


# -- 4: the store deleted, or [nightly] store mistyped ----------------------------------------------
def test_missing_store_with_deployed_nights_is_refused(tmp_path):
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    r = night(cfg)
    assert r.returncode == 0, r.stderr
    today = latest_name(tmp_path)
    outbox_before = sorted(p.name for p in (tmp_path / "outbox").iterdir())
    db.rename(tmp_path / "store.saved")  # the store deleted (kept aside by the test)
    for r in (night(cfg), cli("runs", "--config", str(cfg)), cli("rollback", "--config", str(cfg))):
        clear_error(r, str(tmp_path / "outbox"), "holds deployed nights", f"latest -> {today}, run 1 of site 'demo'",
                    f"the store {db} does not exist", "restore it, or point [nightly] store at it",
                    "--fresh-store")
    typo = make_site(tmp_path, store=tmp_path / "stroe.sqlite", cfg="typo.toml")  # [nightly] store mistyped
    clear_error(night(typo), f"the store {tmp_path / 'stroe.sqlite'} does not exist", "holds deployed nights")
    assert not db.exists() and not (tmp_path / "stroe.sqlite").exists()
    assert sorted(p.name for p in (tmp_path / "outbox").iterdir()) == outbox_before  # no <night>-2
    assert latest_name(tmp_path) == today
    (tmp_path / "store.saved").rename(db)  # restored: the night has run, nothing more happens
    r = night(cfg)
    assert r.returncode == 0 and "already ran" in r.stdout and "latest repointed" not in r.stdout, r.stdout
    assert chain(db) == [1]
    # starting over on purpose: --fresh-store (refused while a store exists)
    clear_error(night(cfg, "--fresh-store"), "a store exists", "not replaced")
    db.rename(tmp_path / "store.old")
    r = night(cfg, "--fresh-store")
    assert r.returncode == 0, r.stderr
    assert "a new, empty store was created" in r.stdout and "on purpose (--fresh-store)" in r.stdout
    assert latest_name(tmp_path) == f"{today}-2"  # the new store's night, deployed
    intact(tmp_path).close()
    assert chain(db) == [1] and chain(tmp_path / "store.old") == [1]  # the old chain kept aside


# -- 5: latest replaced by a real folder ----------------------------------------------------------
def test_latest_replaced_by_a_folder_is_moved_aside_and_relinked(tmp_path):
    cfg = make_site(tmp_path)
    deployed_runs(tmp_path, cfg, 2)
    link = tmp_path / "outbox" / "latest"

    def replace_link():
        link.unlink()
        shutil.copytree(tmp_path / "outbox" / "night-2", link)  # an operator's copy over the link

    replace_link()
    r = cli("rollback", "--config", str(cfg))
    assert r.returncode == 0, r.stderr
    assert "rolled back to run 1" in r.stdout and latest_name(tmp_path) == "night-1"
    (aside,) = (tmp_path / "outbox").glob("latest.replaced-*")
    said = r.stdout + r.stderr  # the repair is said (logged: on stderr for rollback)
    assert "was a real folder, not the link: moved aside whole" in said and aside.name in said
    assert sorted(p.name for p in aside.iterdir()) == sorted(p.name for p in (tmp_path / "outbox" / "night-2").iterdir())
    replace_link()
    r = night(cfg)  # the next night runs: the folder moved aside, latest the store's deployment first
    assert r.returncode == 0, r.stderr
    assert "moved aside whole" in r.stdout and "latest made again as the link to" in r.stdout, r.stdout
    assert f"{tmp_path / 'outbox' / 'night-1'}, the store's deployment in force (run 1)" in r.stdout
    assert len(list((tmp_path / "outbox").glob("latest.replaced-*"))) == 2
    deployed = "latest repointed to" in r.stdout  # the night's own verdict, either way said
    assert deployed != ("latest unchanged" in r.stdout), r.stdout
    assert chain(tmp_path / "store.sqlite") == ([1, 3] if deployed else [1])
    intact(tmp_path).close()  # latest: the link to the store's deployment, whichever it is


# -- 6: the deployed night's folder deleted --------------------------------------------------------
def test_dangling_latest_is_said_plainly(tmp_path):
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    r = night(cfg)  # a real night, deployed
    assert r.returncode == 0 and "latest repointed" in r.stdout, r.stdout
    deployed = latest_name(tmp_path)
    with sqlite3.connect(db) as c:  # it becomes an earlier night's, so that tonight runs
        c.execute("UPDATE runs SET night = '2026-12-01'")
    c.close()
    shutil.rmtree(tmp_path / "outbox" / deployed)  # the deployed run's folder deleted
    held = make_site(tmp_path, margin=0.99, cfg="held.toml")  # tonight's gate holds
    r = night(held)
    assert r.returncode == 0, r.stderr
    words = f"the deployment in force, run 1, has lost its published folder {tmp_path / 'outbox' / deployed}"
    assert f"note: {words}" in r.stdout and "latest dangles" in r.stdout, r.stdout
    assert f"latest unchanged: {words}" in r.stdout and "latest repointed" not in r.stdout, r.stdout
    assert "restore the folder from a backup" in r.stdout and "rollback" not in r.stdout  # nothing to roll back to
    assert words in (tmp_path / "nightly.log").read_text()
    assert (tmp_path / "outbox" / f"{deployed}-2" / "report.html").is_file()  # never into latest's name
    assert not (tmp_path / "outbox" / deployed).exists()
    r = cli("runs", "--config", str(held))  # a read command says it too
    assert r.returncode == 0 and f"warning: {words}" in r.stderr, r.stderr
    r = night(held)  # a second start: nothing done, and it says where latest is
    assert r.returncode == 0 and "already ran" in r.stdout, r.stdout
    assert f"latest unchanged: {words}" in r.stdout and "latest repointed" not in r.stdout
    link = tmp_path / "outbox" / "latest"
    assert link.is_symlink() and not link.exists() and os.readlink(link) == deployed  # as it was
    assert chain(db) == [1]
    intact(tmp_path, gone=(deployed,)).close()


# -- 10: the store on a full disk (a file size limit) ----------------------------------------------
def test_store_creation_on_a_full_disk_leaves_nothing(tmp_path):
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    r = night(cfg, file_size_limit=30000)  # a new store needs 32 kB
    clear_error(r, str(db), "could not be created", "file size limit (ulimit -f) is 30000 bytes",
                "SQLite: disk I/O error", "nothing of it was kept")
    assert not db.exists() and list(tmp_path.glob(".store.sqlite.*")) == []  # no .new left
    r = night(cfg)
    assert r.returncode == 0, r.stderr
    intact(tmp_path).close()


def test_store_write_on_a_full_disk_is_rolled_back(tmp_path):
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    deployed_runs(tmp_path, cfg, 2)
    with Store(db) as st:
        before = [(r.id, r.status) for r in st.runs("demo")]
    r = night(cfg, file_size_limit=db.stat().st_size + 8192)  # room for two pages of log
    clear_error(r, str(db), "could not be written", "file size limit (ulimit -f)",
                "rolled back whole", "raise the file size limit")
    st = intact(tmp_path)
    runs = [(r.id, r.status) for r in st.runs("demo")]
    st.close()
    assert runs[:2] == before and all(s == "running" for _, s in runs[2:])  # tonight's: resumable
    assert chain(db) == [1, 2] and latest_name(tmp_path) == "night-2"
    with sqlite3.connect(db) as c:
        assert c.execute("PRAGMA quick_check").fetchall() == [("ok",)]


# -- 11: a read-only store; its write-ahead log deleted mid-night -----------------------------------
@pytest.mark.parametrize("what", ["folder", "file"])
def test_read_only_store_is_read_and_named(tmp_path, what):
    (tmp_path / "db").mkdir()
    db = tmp_path / "db" / "store.sqlite"
    cfg = make_site(tmp_path, store=db)
    deployed_runs(tmp_path, cfg, 2, db=db)
    with night_lock(db, "demo"):  # the lock file exists, as after any night
        pass
    before = db.read_bytes()
    with read_only(db.parent if what == "folder" else db):
        r = cli("runs", "--config", str(cfg))
        assert r.returncode == 0, r.stderr
        assert "2026-12-01" in r.stdout and "2026-12-02" in r.stdout and "current" in r.stdout
        assert "damaged" not in r.stderr and "move it aside" not in r.stderr
        if what == "folder":  # SQLite cannot keep its index beside it: the file is read alone
            assert "the store is read-only" in r.stderr and str(db.parent) in r.stderr, r.stderr
        for r in (night(cfg), cli("rollback", "--config", str(cfg))):
            clear_error(r, str(db), "the store is read-only", "nothing was changed")
            assert "damaged" not in r.stderr and "move it aside" not in r.stderr
    assert db.read_bytes() == before
    assert chain(db) == [1, 2] and latest_name(tmp_path) == "night-2"
    intact(tmp_path, db).close()


def test_wal_deleted_mid_night(tmp_path):
    """The night's write-ahead log deleted while it runs: ``runs`` reads the store's file
    alone and says why (no "damaged"); the night copies every later commit into the file,
    so that even a SIGKILL then loses nothing it had committed."""
    cfg = make_site(tmp_path, budget=200)  # outlasts the reader and two commits; killed
    db = tmp_path / "store.sqlite"
    wal = Path(f"{db}-wal")
    deployed_runs(tmp_path, cfg, 2)
    p = popen_night(cfg)
    try:
        wait_for(lambda: stored(db) >= 3, what="three evaluations")
        # the night held still while the log is gone and the reader reads: its next commit
        # would copy the log into the file at once, and the reader then has nothing to say
        os.kill(p.pid, signal.SIGSTOP)
        try:
            n0 = stored(db)
            wal.unlink()
            r = cli("runs", "--config", str(cfg))
        finally:
            os.kill(p.pid, signal.SIGCONT)
        assert r.returncode == 0, r.stderr
        assert "2026-12-02" in r.stdout and "damaged" not in r.stderr and "move it aside" not in r.stderr
        assert "write-ahead log store.sqlite-wal is missing" in r.stderr and "holds the store" in r.stderr, r.stderr
        assert not wal.exists()  # the reader made no new log under the night
        # the next commit copies the whole night so far into the store's file
        wait_for(lambda: stored(db, "ro&immutable=1") > n0, what="the night's commits in the store's file")
        n1 = stored(db, "ro&immutable=1")
    finally:
        p.kill()
        p.communicate(timeout=60)
    assert p.returncode == -signal.SIGKILL
    st = intact(tmp_path)
    (tonight,) = [r for r in st.runs("demo") if r.id > 2]
    assert len(st.evaluations(tonight.id)) >= n1 > n0
    st.close()
    assert chain(db) == [1, 2] and latest_name(tmp_path) == "night-2"


# -- 14: the lock file deleted mid-night, then a second writer -------------------------------------
def test_deleted_lock_file_never_lets_a_second_writer_in(tmp_path):
    cfg = make_site(tmp_path, budget=200)  # outlasts the two refused commands; SIGINT ends it
    db = tmp_path / "store.sqlite"
    deployed_runs(tmp_path, cfg, 2)
    p = popen_night(cfg)
    try:
        wait_for(lambda: stored(db) >= 2, what="two evaluations")
        Path(f"{db}.lock").unlink()
        for r in (night(cfg), cli("rollback", "--config", str(cfg))):
            clear_error(r, str(db), f"another process (pid {p.pid}) is writing the store",
                        "lock file", "was deleted or replaced while it ran", "refused", "nothing was changed")
            assert "IntegrityError" not in r.stderr
        assert p.poll() is None  # the first night goes on, alone
    finally:
        p.send_signal(signal.SIGINT)  # stopped after the evaluation in flight, resumable
        _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    st = intact(tmp_path)
    tonight = [r for r in st.runs("demo") if r.id > 2]
    st.close()
    assert len(tonight) == 1 and tonight[0].status == "running"  # one writer, one run
    assert chain(db) == [1, 2] and latest_name(tmp_path) == "night-2"


# -- 16: a killed rollback retried steps back once -------------------------------------------------
@pytest.mark.parametrize("phase", ["rollback", "deployed", "latest"])
def test_killed_rollback_retried_steps_back_once(tmp_path, phase):
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    deployed_runs(tmp_path, cfg, 3)
    r = cli("rollback", "--config", str(cfg), fault=phase)
    assert r.returncode == -signal.SIGKILL, r.stderr
    r = cli("rollback", "--config", str(cfg))  # the operator runs it again
    assert r.returncode == 0, r.stderr
    if phase == "rollback":  # killed before its row: this is the rollback
        assert "rolled back to run 2" in r.stdout
    else:
        assert "the rollback to run 2 recorded at" in r.stdout and "whose command was interrupted, is now complete" in r.stdout
        assert "nothing more was rolled back" in r.stdout
    assert latest_name(tmp_path) == "night-2" and chain(db) == [1, 2]
    with Store(db) as st:
        assert [(d.kind, d.run_id) for d in st.deployments("demo")] == [
            ("gate", 1), ("gate", 2), ("gate", 3), ("rollback", 2)]
    r = cli("rollback", "--config", str(cfg))  # a rollback asked for once more: one more step
    assert r.returncode == 0 and "rolled back to run 1" in r.stdout, r.stdout
    assert latest_name(tmp_path) == "night-1" and chain(db) == [1]
    intact(tmp_path).close()
