"""The nightly service: store, lock, resume after SIGKILL, gate, publication, rollback,
the scheduler, and a corrupt or locked store."""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import forkcli
import pytest
from conftest import nightly_site

from wdn_control.model.site import load_site
from wdn_control.ops.nightly import run_night
from wdn_control.ops.store import Store, night_lock


def make_site(tmp_path: Path, budget: int = 20, margin: float = 0.01, extra: str = "",
              n_trees: int = 20) -> Path:
    return nightly_site(tmp_path, budget=budget, margin=margin, extra=extra, n_trees=n_trees)


def cli(*args, timeout=600, **kw):
    env = {**os.environ, "COLUMNS": "200"}
    return forkcli.run([*args], capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


def latest(tmp_path: Path) -> Path:
    return (tmp_path / "outbox" / "latest").resolve()


@pytest.mark.slow
def test_first_night_publishes_then_gate_failure_keeps_latest_then_rollback(tmp_path):
    # the demo's own forests: night 2 must beat night 1's rules (20 trees find rules on
    # night 1 that 20 more evaluations do not beat)
    cfg = make_site(tmp_path, n_trees=100)
    r = cli("nightly", "--config", str(cfg), "--once")
    assert r.returncode == 0, r.stderr
    assert "published" in r.stdout and "report:" in r.stdout
    # [nightly] log is written by --once too (the console keeps the progress bar)
    assert "published" in (tmp_path / "nightly.log").read_text()
    first = latest(tmp_path)
    for f in ("rules.txt", "rules.inp", "scada.csv", "report.html", "run.json"):
        assert (first / f).is_file(), f
    run1 = json.loads((first / "run.json").read_text())
    assert run1["gate"]["passed"] and run1["baseline"]["label"] == "current control"
    with Store(tmp_path / "store.sqlite") as st:
        assert len(st.evaluations(run1["gate"]["run_id"])) == run1["evaluations"]
    # night 2: deployed rules are the baseline and the warm start; with no margin to beat,
    # any point strictly cheaper than them passes the gate (its 20 evaluations find one on
    # this site; 4 do not: they find the deployed rules again)
    site = load_site(make_site(tmp_path, margin=0.0, n_trees=100))
    out2 = run_night(site, again=True)  # the same date: once more, on purpose
    assert out2.gate.passed and latest(tmp_path) == out2.folder
    run2 = json.loads((out2.folder / "run.json").read_text())
    assert run2["baseline"]["label"].startswith("deployed rules (run 1)")
    # the trend keeps today's own control as its reference when the baseline moves on
    assert run2["original_cost"] == pytest.approx(run1["baseline"]["cost"], abs=1e-5)  # run.json: 6 decimals
    (t1,) = run2["trend"]
    assert t1["original_cost"] == pytest.approx(run1["baseline"]["cost"], abs=1e-5)
    assert t1["baseline_cost"] == pytest.approx(run1["baseline"]["cost"], abs=1e-5)
    page2 = (out2.folder / "report.html").read_text()
    assert "Cost per night" in page2 and "saving against today&#x27;s control" in page2
    with Store(tmp_path / "store.sqlite") as st:  # the night's journal
        first_x = st.evaluations(out2.run_id)[0]["x"]
    deployed = {f"{t['pump']}/{t['period']}/{k}": t[f"{k}_m"] for t in run1["best"]["thresholds"]
                for k in ("on_below", "off_above")}
    assert first_x == pytest.approx(deployed)  # the deployed thresholds were evaluated first
    # night 3: an impossible margin: the gate fails, latest stays, the report says why
    # (whatever a budget finds: a small one)
    cfg3 = make_site(tmp_path, budget=2, margin=0.99, n_trees=100)
    out3 = run_night(load_site(cfg3), again=True)
    assert not out3.gate.passed and latest(tmp_path) == out2.folder
    assert not (out3.folder / "rules.inp").exists() and (out3.folder / "report.html").exists()
    assert "kept the deployed rules" in (out3.folder / "report.html").read_text()
    # the held night exports nothing loadable: export refuses and names the night in force
    r = cli("export", "--run", str(out3.folder), "--format", "scada", "--out", str(tmp_path / "held.csv"))
    assert r.returncode == 2 and not (tmp_path / "held.csv").exists()
    assert "held by the safety gate" in r.stderr and f"run {out2.run_id}" in r.stderr
    assert "Traceback" not in r.stderr
    r = cli("export", "--run", str(out3.folder), "--format", "scada", "--out",
            str(tmp_path / "held.csv"), "--force-unapproved")
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "held.csv").read_text()
    assert text.startswith("# UNAPPROVED: held by the safety gate")
    from wdn_control.formats.thresholds_csv import read_thresholds_csv
    from wdn_control.model.problem import ThresholdSpace
    assert len(read_thresholds_csv(tmp_path / "held.csv", ThresholdSpace(load_site(cfg3).cfg.pumps)))
    r = cli("export", "--run", str(out3.folder), "--format", "rules", "--out",
            str(tmp_path / "held.txt"), "--force-unapproved")
    assert r.returncode == 0 and (tmp_path / "held.txt").read_text().startswith("; UNAPPROVED:")
    r = cli("runs", "--config", str(cfg3))
    assert r.returncode == 0 and "failed" in r.stdout and "passed" in r.stdout and "current" in r.stdout
    narrow = forkcli.run(["runs", "--config", str(cfg3)],
                            capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "80"})
    rec3 = json.loads((out3.folder / "run.json").read_text())
    night = rec3["night"]
    assert night in narrow.stdout and "failed" in narrow.stdout, narrow.stdout  # never "2026-12…"
    # every column keeps its header and figures at 80 columns, the baseline's too
    assert "baseline" in narrow.stdout and "deployed" in narrow.stdout, narrow.stdout
    assert f"{rec3['baseline']['cost']:.2f}" in narrow.stdout, narrow.stdout
    # rollback: back to night 1's rules
    r = cli("rollback", "--config", str(cfg3))
    assert r.returncode == 0, r.stderr
    assert latest(tmp_path) == first
    with Store(tmp_path / "store.sqlite") as st:
        kinds = [d.kind for d in st.deployments("demo")]
    assert kinds == ["gate", "gate", "rollback"]
    # night 2 was rolled back: its rules are no longer exportable as they were
    r = cli("export", "--run", str(out2.folder), "--format", "inp", "--out", str(tmp_path / "rb.inp"))
    assert r.returncode == 2 and "rolled back" in r.stderr and "run 1" in r.stderr, r.stderr
    from wdn_control.ops.exports import standing
    from wdn_control.records.run import read_run
    assert standing(read_run(first)).approved  # the night in force after the rollback


@pytest.mark.slow
def test_manual_approval(tmp_path):
    cfg = make_site(tmp_path, extra="manual_approval = true")
    out = run_night(load_site(cfg))
    assert out.gate.passed and not out.deployed and "awaiting operator approval" in out.gate.reason
    assert not (tmp_path / "outbox" / "latest").exists()
    # until an operator approves, its rules are not exported as if they were
    r = cli("export", "--run", str(out.folder), "--format", "scada", "--out", str(tmp_path / "w.csv"))
    assert r.returncode == 2 and "awaiting operator approval" in r.stderr, r.stderr
    assert not (tmp_path / "w.csv").exists()
    r = cli("deploy", "--config", str(cfg), "--run", str(out.run_id))
    assert r.returncode == 0, r.stderr
    assert latest(tmp_path) == out.folder
    r = cli("export", "--run", str(out.folder), "--format", "scada", "--out", str(tmp_path / "w.csv"))
    assert r.returncode == 0 and not (tmp_path / "w.csv").read_text().startswith("#"), r.stderr


@pytest.mark.slow
def test_second_concurrent_night_refused(tmp_path):
    cfg = make_site(tmp_path)
    with night_lock(tmp_path / "store.sqlite", "demo"):
        r = cli("nightly", "--config", str(cfg), "--once")
    assert r.returncode == 2 and "already running" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "outbox").exists()


@pytest.mark.slow
def test_sigkill_halfway_resumes_every_evaluation_once(tmp_path):
    cfg = make_site(tmp_path, budget=24)  # killed at 12 of 29 evaluations or later
    env = {**os.environ, "COLUMNS": "200"}
    p = forkcli.Popen(["nightly", "--config", str(cfg), "--once"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    db = tmp_path / "store.sqlite"
    t0 = time.time()
    n = 0
    while time.time() - t0 < 180:
        time.sleep(0.3)
        if db.exists():
            try:
                c = sqlite3.connect(db, timeout=1)
                n = c.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0]
                c.close()
            except sqlite3.Error:
                continue
            if n >= 12:
                break
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert n >= 12
    time.sleep(1.5)  # its worker processes notice and exit
    r = cli("nightly", "--config", str(cfg), "--once")  # resumes automatically
    assert r.returncode == 0, r.stderr
    run = json.loads((latest(tmp_path) / "run.json").read_text())
    assert run["resumed_evaluations"] >= 12
    with Store(db) as st:
        rows = st.evaluations(run["gate"]["run_id"])
        assert [e["i"] for e in rows] == list(range(run["evaluations"]))
        assert [r.status for r in st.runs("demo")] == ["done"]
    assert run["evaluations"] == run["initial_design"] + 24


@pytest.mark.slow
def test_serve_runs_the_job_and_stops_on_sigterm(tmp_path):
    # budget 8: the first budget at which the demo's first night (switching bands of
    # 0.5 m) finds rules cheaper than today's control, so that one night publishes
    cfg = make_site(tmp_path, budget=8)
    env = {**os.environ, "COLUMNS": "200"}
    p = forkcli.Popen(["serve", "--config", str(cfg), "--every", "1"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    log = tmp_path / "nightly.log"
    t0 = time.time()
    while time.time() - t0 < 240 and "already ran" not in (log.read_text() if log.exists() else ""):
        time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    out, errtext = p.communicate(timeout=300)
    assert p.returncode == 0, errtext
    text = log.read_text()
    assert "serving site demo" in text and "night done" in text and "signal SIGTERM" in text
    assert "stopped after 1 night(s)" in text  # every later firing the same date: nothing done
    assert len(list((tmp_path / "outbox").glob("20*"))) == 1
    # APScheduler's own warnings reach the log file, timestamped (the 1-s trigger fires
    # while the first night is still running)
    skipped = [ln for ln in text.splitlines() if "skipped: maximum number of running instances" in ln]
    assert skipped and all(re.match(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} WARNING apscheduler", ln)
                           for ln in skipped)


@pytest.mark.slow
def test_corrupt_store_not_overwritten(tmp_path):
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    db.write_bytes(b"this is not a database" * 100)
    before = db.read_bytes()
    r = cli("nightly", "--config", str(cfg), "--once")
    assert r.returncode == 2 and "not a readable SQLite database" in r.stderr
    assert "Traceback" not in r.stderr and db.read_bytes() == before


@pytest.mark.slow
def test_locked_store_clear_error(tmp_path):
    cfg = make_site(tmp_path)
    db = tmp_path / "store.sqlite"
    Store(db, "demo", create=True).close()
    c = sqlite3.connect(db, isolation_level=None)
    c.execute("PRAGMA journal_mode=DELETE")
    c.execute("BEGIN EXCLUSIVE")
    try:
        r = cli("runs", "--config", str(cfg), timeout=120)
    finally:
        c.execute("ROLLBACK")
        c.close()
    assert r.returncode == 2 and "locked" in r.stderr and "Traceback" not in r.stderr


def test_rollback_with_one_deployed_run_is_refused(tmp_path):
    """Two deployments of the same run (gate, then an operator's approval): there is no
    earlier rule set to go back to; a clear error, nothing stored changes."""
    from wdn_control.errors import InputError
    from wdn_control.ops.nightly import rollback

    cfg = make_site(tmp_path)
    with Store(tmp_path / "store.sqlite", "demo", create=True) as st:
        rid = st.start_run("demo", "2026-12-01", "h", lambda i: str(tmp_path / f"work-{i}"))
        assert st.run(rid).folder == str(tmp_path / f"work-{rid}")
        for kind in ("gate", "approved"):
            st.deploy("demo", rid, kind, str(tmp_path), [])
    with pytest.raises(InputError, match="nothing to roll back to"):
        rollback(load_site(cfg))
    with Store(tmp_path / "store.sqlite") as st:
        assert [d.kind for d in st.deployments("demo")] == ["gate", "approved"]
