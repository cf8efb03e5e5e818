"""The nightly job's worst night, one fault at a time: real SIGKILLs of the real CLI at
named phases (``WDN_FAULT``, ``wdn_control/ops/faults.py``), damaged and foreign stores,
an outbox that is read-only or full, rollbacks to nothing, a DST night, two sites on one
store, dying process-pool workers, Ctrl-C, and the temp folders every exit leaves.

Each asserts what an operator needs: nothing lost, nothing duplicated, ``latest`` the
store's current deployment, the resumed run equal to the uninterrupted one, and a clear
message (exit 2, no traceback) where the job must stop.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

import forkcli
import numpy as np
import pytest
from conftest import clear_error, consistent, fake_runs, nightly_site, shared_folder

from wdn_control.model.site import load_site
from wdn_control.ops.store import APPLICATION_ID, Store, night_lock

SERIAL = ('executor = "processes"', 'executor = "serial"')


def make_site(tmp_path: Path, budget: int = 4, margin: float = 0.01, name: str = "demo",
              store: Path | None = None, executor: str = "serial", cfg: str = "site.toml") -> Path:
    rep = []
    if executor == "serial":
        rep.append(SERIAL)
    if name != "demo":
        rep.append(('name = "demo"', f'name = "{name}"'))
    return nightly_site(tmp_path, *rep, budget=budget, margin=margin, store=store, cfg=cfg)


def cli(*args, fault: str | None = None, env_extra: dict | None = None, timeout=600, **kw):
    env = {**os.environ, "COLUMNS": "200", **(env_extra or {})}
    env.pop("WDN_FAULT", None)
    if fault:
        env["WDN_FAULT"] = fault
    return forkcli.run([*args], capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


def night(cfg: Path, **kw):
    return cli("nightly", "--config", str(cfg), "--once", **kw)


def evaluations(db: Path) -> list[tuple]:
    """Every stored evaluation as (run, i, x, cost, feasible)."""
    with Store(db) as st:
        return [(r.id, e["i"], tuple(sorted(e["x"].items())), e["cost"], e["feasible"])
                for r in st.runs("demo") for e in st.evaluations(r.id)]


# -- F2: a kill inside a batch, or between its commit and the optimizer ------------------------
@pytest.fixture(scope="module")
def batch_reference(tmp_path_factory) -> Path:
    """The uninterrupted night of the batch tests (budget 8, two-worker pool), run once
    for every worker; its folder (store and outbox) is only read."""
    def build(d: Path) -> None:
        r = night(make_site(d, budget=8, executor="processes"))
        assert r.returncode == 0, r.stderr

    return shared_folder(tmp_path_factory, "faults_batch_reference", build)


@pytest.mark.slow
@pytest.mark.parametrize("phase", ["evaluations@3", "batch-committed@3"])
def test_kill_in_a_batch_resumes_to_the_uninterrupted_run(tmp_path, phase, batch_reference):
    """Two-worker process pool, two proposals a batch: SIGKILL while the third batch is
    inside its transaction (nothing of it is kept) or just after its commit (all of it
    is); the resumed night equals the uninterrupted one with the same seed."""
    ref_dir, run_dir = batch_reference, tmp_path / "run"
    run_dir.mkdir()
    cfg = make_site(run_dir, budget=8, executor="processes")
    r = night(cfg, fault=phase)
    assert r.returncode == -signal.SIGKILL, r.stderr
    kept = len(evaluations(run_dir / "store.sqlite"))
    assert kept == (4 if phase.startswith("evaluations") else 6)  # whole batches only
    r = night(cfg)
    assert r.returncode == 0, r.stderr
    a, b = evaluations(ref_dir / "store.sqlite"), evaluations(run_dir / "store.sqlite")
    assert [e[1:] for e in a] == [e[1:] for e in b]  # same points, same costs, same order
    # the night's published folder (whether its gate passed and latest moved or not)
    ra, rb = (json.loads(next(p for p in (d / "outbox").iterdir() if p.is_dir() and not p.is_symlink()
                              and not p.name.startswith(".")).joinpath("run.json").read_text())
              for d in (ref_dir, run_dir))
    assert rb["resumed_evaluations"] == kept and rb["best"]["cost"] == ra["best"]["cost"]
    assert rb["best_seen"] == ra["best_seen"]
    consistent(run_dir)


# -- F3, F8: a kill in the publication window ---------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("phase", ["start", "publishing", "publish-files", "published", "deployed", "latest"])
def test_kill_while_publishing_is_finished_on_the_next_start(tmp_path, phase):
    cfg = make_site(tmp_path)
    r = night(cfg, fault=phase)
    assert r.returncode == -signal.SIGKILL, r.stderr
    if phase == "publish-files":  # the half folder is there, under its temporary name
        partial = [p for p in (tmp_path / "outbox").iterdir() if p.name.endswith(".partial")]
        assert len(partial) == 1 and (partial[0] / "run.json").exists()
        assert not (partial[0] / "report.html").exists()
    r = night(cfg)
    assert r.returncode == 0, r.stderr
    consistent(tmp_path)
    with Store(tmp_path / "store.sqlite") as st:
        runs, deps = st.runs("demo"), st.deployments("demo")
    folders = sorted(p.name for p in (tmp_path / "outbox").iterdir() if p.name != "latest")
    assert len(runs) == 1 and runs[0].status == "done" and folders == [runs[0].night]  # never <night>-2
    assert [d.run_id for d in deps] == [runs[0].id]  # deployed once
    run = json.loads((tmp_path / "outbox" / "latest" / "run.json").read_text())
    assert len(evaluations(tmp_path / "store.sqlite")) == run["evaluations"]
    if phase in ("deployed", "latest"):  # the night had completed: the second start did nothing
        assert "already ran" in r.stdout


@pytest.mark.slow
def test_kill_between_rollback_row_and_latest(tmp_path):
    cfg = make_site(tmp_path)
    fake_runs(tmp_path, 2)
    r = cli("rollback", "--config", str(cfg), fault="deployed")
    assert r.returncode == -signal.SIGKILL
    assert (tmp_path / "outbox" / "latest").resolve().name == "night-2"  # not moved yet
    r = cli("runs", "--config", str(cfg))  # a read command: no repair, no store change
    assert r.returncode == 0
    r = cli("rollback", "--config", str(cfg))  # the retry repoints, and completes that rollback only
    assert r.returncode == 0 and "whose command was interrupted, is now complete" in r.stdout, r.stdout
    consistent(tmp_path)
    assert (tmp_path / "outbox" / "latest").resolve().name == "night-1"


# -- F4, F5, F6: stores that are not what they seem ---------------------------------------------
@pytest.mark.slow
def test_empty_store_file_is_refused_not_recreated(tmp_path):
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    db.touch()
    for r in (night(cfg), cli("runs", "--config", str(cfg))):
        clear_error(r, "empty file (0 bytes)", str(db))
    assert db.stat().st_size == 0 and not (tmp_path / "outbox").exists()
    assert not Path(f"{db}-wal").exists()


def _filled_store(db: Path) -> None:
    with Store(db, "demo", create=True) as st:
        rid = st.start_run("demo", "2026-12-01", "h", str)
        st.add_evaluations(rid, [{"i": i, "phase": "init", "x": {"a": float(i), "b": "x" * 200},
                                  "cost": 1.0 * i, "feasible": True, "reasons": [], "wall_s": 0.0,
                                  "acquisition": None} for i in range(400)])
    c = sqlite3.connect(db)
    c.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    c.close()


@pytest.mark.slow
def test_damaged_store_is_refused(tmp_path):
    """A B-tree page of the evaluations table overwritten: quick_check finds it, every
    command refuses the store and leaves it as it was."""
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    _filled_store(db)
    c = sqlite3.connect(db)
    page = c.execute("PRAGMA page_size").fetchone()[0]
    pages = c.execute("PRAGMA page_count").fetchone()[0]
    c.close()
    data = bytearray(db.read_bytes())
    k = pages // 2  # a leaf page in the middle of the table
    data[k * page + 8: (k + 1) * page] = np.random.default_rng(0).integers(0, 256, page - 8, dtype=np.uint8).tobytes()
    db.write_bytes(bytes(data))
    before = db.read_bytes()
    for r in (night(cfg), cli("runs", "--config", str(cfg)), cli("rollback", "--config", str(cfg))):
        clear_error(r, "damaged", "quick_check", "left untouched")
    assert db.read_bytes() == before


@pytest.mark.slow
def test_another_programs_database_is_left_exactly_as_it_was(tmp_path):
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    c = sqlite3.connect(db)
    c.execute("CREATE TABLE customers (id INTEGER, name TEXT)")
    c.execute("INSERT INTO customers VALUES (1, 'x')")
    c.commit()
    c.close()
    before = db.read_bytes()
    assert before[18:20] == b"\x01\x01"  # rollback-journal mode
    r = night(cfg)
    clear_error(r, "not a wdn-control store", "customers")
    assert db.read_bytes() == before and not Path(f"{db}-wal").exists()


def test_new_store_is_marked(tmp_path):
    db = tmp_path / "s.sqlite"
    Store(db, "demo", create=True).close()
    c = sqlite3.connect(db)
    assert c.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    assert c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    c.close()


# -- F7: an outbox that is read-only or full ----------------------------------------------------
@pytest.mark.slow
def test_read_only_outbox_stops_before_the_night(tmp_path):
    if shutil.which("chattr") is None:
        pytest.skip("chattr is not available")
    cfg = make_site(tmp_path)
    (tmp_path / "outbox").mkdir()
    if subprocess.run(["chattr", "+i", str(tmp_path / "outbox")]).returncode != 0:
        pytest.skip("cannot make a folder immutable here")
    try:
        t0 = time.time()
        r = night(cfg)
    finally:
        subprocess.run(["chattr", "-i", str(tmp_path / "outbox")])
    clear_error(r, "the outbox cannot be written", str(tmp_path / "outbox"))
    with Store(tmp_path / "store.sqlite") as st:
        assert st.runs("demo") == []  # refused before any work
    assert list((tmp_path / "outbox").iterdir()) == []
    assert time.time() - t0 < 60


@pytest.mark.slow
def test_full_outbox_keeps_the_night_resumable(tmp_path):
    """A 1 MB file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored): the report cannot be
    written (EFBIG). The night's evaluations stay stored, nothing half is left, and the
    next start publishes without evaluating again."""
    cfg = make_site(tmp_path)
    r = night(cfg, file_size_limit=1 << 20)
    clear_error(r, "could not be written", "nothing was published")
    assert [p.name for p in (tmp_path / "outbox").iterdir()] == []
    n = len(evaluations(tmp_path / "store.sqlite"))
    assert n > 0
    r = night(cfg)
    assert r.returncode == 0, r.stderr
    run = json.loads((tmp_path / "outbox" / "latest" / "run.json").read_text())
    assert run["resumed_evaluations"] == n == run["evaluations"]
    consistent(tmp_path)


# -- F9, F10: rollback and deploy ----------------------------------------------------------------
@pytest.mark.slow
def test_rollback_walks_back_the_chain(tmp_path):
    cfg = make_site(tmp_path)
    fake_runs(tmp_path, 3)
    for want in ("night-2", "night-1"):
        r = cli("rollback", "--config", str(cfg))
        assert r.returncode == 0, r.stderr
        assert (tmp_path / "outbox" / "latest").resolve().name == want
    r = cli("rollback", "--config", str(cfg))  # nothing before run 1: never forth to 2 again
    clear_error(r, "nothing to roll back to", "run 1")
    with Store(tmp_path / "store.sqlite") as st:
        assert [(d.kind, d.run_id) for d in st.deployments("demo")] == [
            ("gate", 1), ("gate", 2), ("gate", 3), ("rollback", 2), ("rollback", 1)]
        assert st.current("demo").run_id == 1
    assert (tmp_path / "outbox" / "latest").resolve().name == "night-1"


@pytest.mark.slow
def test_rollback_to_a_missing_folder_leaves_latest(tmp_path):
    cfg = make_site(tmp_path)
    fake_runs(tmp_path, 2)
    shutil.rmtree(tmp_path / "outbox" / "night-1")
    r = cli("rollback", "--config", str(cfg))
    clear_error(r, "gone", "night-1", "latest is still run 2")
    assert (tmp_path / "outbox" / "latest").resolve().name == "night-2"
    with Store(tmp_path / "store.sqlite") as st:
        assert len(st.deployments("demo")) == 2


@pytest.mark.slow
def test_deploy_of_a_missing_folder_leaves_latest(tmp_path):
    cfg = make_site(tmp_path)
    ids = fake_runs(tmp_path, 2, deploy=False)
    shutil.rmtree(tmp_path / "outbox" / "night-2")
    r = cli("deploy", "--config", str(cfg), "--run", str(ids[1]))
    clear_error(r, "gone", "cannot deploy")
    assert not (tmp_path / "outbox" / "latest").exists()
    with Store(tmp_path / "store.sqlite") as st:
        assert st.deployments("demo") == []


@pytest.mark.slow
def test_read_commands_never_create_a_store(tmp_path):
    cfg = make_site(tmp_path)
    for args in (("runs",), ("rollback",), ("deploy", "--run", "1")):
        r = cli(*args, "--config", str(cfg))
        clear_error(r, "no store here", str(tmp_path / "store.sqlite"))
    assert not (tmp_path / "store.sqlite").exists()


# -- F14: the DST night ----------------------------------------------------------------------------
@pytest.mark.slow
def test_dst_night_fired_twice_runs_once(tmp_path):
    """APScheduler's CronTrigger for "0 2 * * *" in Europe/Rome fires twice on
    2026-10-25 (02:00+02:00 and 02:00+01:00); the job at both fire times, on a fixed
    clock, runs one night, publishes one folder and deploys once."""
    import threading

    from apscheduler.triggers.cron import CronTrigger

    from wdn_control.ops.service import night_job

    tz = ZoneInfo("Europe/Rome")
    trig = CronTrigger.from_crontab("0 2 * * *", timezone="Europe/Rome")
    prev, now, fires = None, datetime(2026, 10, 24, 12, 0, tzinfo=tz), []
    for _ in range(4):  # the scheduler's own sequence: the next fire time after the last
        prev = trig.get_next_fire_time(prev, now)
        now = (prev.astimezone(timezone.utc) + timedelta(seconds=1)).astimezone(tz)
        if prev.date().isoformat() == "2026-10-25":
            fires.append(prev)
    assert [f.utcoffset() for f in fires] == [timedelta(hours=2), timedelta(hours=1)]  # the fault
    site = load_site(make_site(tmp_path))
    nights = {"ok": 0}
    for f in fires:
        night_job(site, threading.Event(), nights, clock=lambda f=f: f)()
    assert nights["ok"] == 1
    assert sorted(p.name for p in (tmp_path / "outbox").iterdir() if p.name != "latest") == ["2026-10-25"]
    with Store(tmp_path / "store.sqlite") as st:
        assert [r.night for r in st.runs("demo")] == ["2026-10-25"]
        assert len(st.deployments("demo")) <= 1


# -- F15: one store, one site ----------------------------------------------------------------------
@pytest.mark.slow
def test_a_store_belongs_to_one_site(tmp_path):
    a = make_site(tmp_path, budget=2)
    b = make_site(tmp_path, budget=2, name="other", cfg="other.toml")
    r = night(a, fault="evaluations@2")  # A killed mid-night
    assert r.returncode == -signal.SIGKILL
    before = evaluations(tmp_path / "store.sqlite")
    for args in (("nightly", "--once"), ("runs",), ("rollback",)):
        r = cli(*args, "--config", str(b))
        clear_error(r, "belongs to site 'demo', not 'other'")
    assert evaluations(tmp_path / "store.sqlite") == before
    with night_lock(tmp_path / "store.sqlite", "demo"):  # A's night running: B is told whose
        r = night(b)
    clear_error(r, "site 'demo' is already running", "this one (site 'other') is refused")
    r = night(a)  # A resumes its own night against its own baseline
    assert r.returncode == 0, r.stderr
    run = json.loads((tmp_path / "outbox" / "latest" / "run.json").read_text()) if (
        tmp_path / "outbox" / "latest").exists() else None
    with Store(tmp_path / "store.sqlite") as st:
        (row,) = st.runs("demo")
        assert row.status == "done" and row.baseline_label == "current control"
    if run is not None:
        assert run["resumed_evaluations"] == len(before)


# -- F13 and Ctrl-C: workers and their temp folders -------------------------------------------------
@pytest.mark.slow
def test_no_temp_folder_survives_a_night_or_a_kill(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    cfg = make_site(tmp_path, budget=2, executor="processes")
    env = {"TMPDIR": str(tmp)}
    r = night(cfg, env_extra=env)
    assert r.returncode == 0, r.stderr
    assert list(tmp.glob("wdn-sim-*")) == []
    (tmp_path / "k").mkdir()  # another site folder: a night SIGKILLed mid-batch
    cfg2 = make_site(tmp_path / "k", budget=2, executor="processes")
    r = night(cfg2, env_extra=env, fault="evaluations@2")
    assert r.returncode == -signal.SIGKILL
    time.sleep(2.5)  # the orphaned workers notice and exit
    assert list(tmp.glob("wdn-sim-*")), "the kill should have left the pool's folder"
    r = night(cfg2, env_extra=env)
    assert r.returncode == 0, r.stderr
    assert list(tmp.glob("wdn-sim-*")) == []


@pytest.mark.slow
def test_ctrl_c_leaves_no_worker_traceback(tmp_path):
    cfg = make_site(tmp_path, budget=60, executor="processes")
    env = {**os.environ, "COLUMNS": "200"}
    env.pop("WDN_FAULT", None)
    # a new session (so that the whole group can be interrupted), with Python's own
    # KeyboardInterrupt handler (forkcli's child sets it, as a terminal's command has it)
    p = forkcli.Popen(["nightly", "--config", str(cfg), "--once"], stdout=subprocess.PIPE,
                      stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
    db = tmp_path / "store.sqlite"
    t0 = time.time()
    while time.time() - t0 < 180:
        time.sleep(0.3)
        try:
            if db.exists() and len(evaluations(db)) >= 8:
                break
        except Exception:  # noqa: BLE001 - the store is being created
            continue
    os.killpg(p.pid, signal.SIGINT)  # as a terminal does: the whole process group
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "run again to resume" in err
    with Store(db) as st:
        (row,) = st.runs("demo")
        assert row.status == "running"
