"""A night that always ends on the inputs it started with: nights interrupted and started
on a later date, a clock in the past, a history revised or an INP edited between a kill
and its resume or while the night runs, a historian feed that stopped, a broken INP when
a rollback is needed, and SIGTERM (once, twice) to ``nightly --once`` and ``serve``.

Real processes, real signals (SIGKILL through ``WDN_FAULT``, SIGTERM from outside), real
SQLite. Each asserts what the engineer on call needs: a night that ends, a message that
names what was observed, nothing lost (the stored evaluations equal an uninterrupted
run's), ``latest`` valid.
"""

from __future__ import annotations

import io
import json
import logging
import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import forkcli
import pytest
from conftest import NET3_INP, ROOT, fake_runs, nightly_site

from wdn_control.errors import InputError
from wdn_control.model.site import load_site
from wdn_control.ops.nightly import run_night
from wdn_control.ops.service import Stopper
from wdn_control.ops.store import Store

SERIAL = ('executor = "processes"', 'executor = "serial"')
DRIVER = ("import sys\nfrom wdn_control.model.site import load_site\n"
          "from wdn_control.ops.nightly import run_night\n"
          "o = run_night(load_site(sys.argv[1]), today=sys.argv[2],\n"
          "              resume=False if sys.argv[3:] == ['fresh'] else None)\n"
          "print(o.note); print(o.gate.reason)\n")


def site(tmp_path: Path, *rep: tuple[str, str], budget: int = 2, executor: str = "serial",
         margin: float = 0.0) -> Path:
    rep = ((SERIAL,) if executor == "serial" else ()) + rep
    return nightly_site(tmp_path, *rep, budget=budget, margin=margin)


def env(fault: str | None = None) -> dict[str, str]:
    e = {**os.environ, "COLUMNS": "200"}
    e.pop("WDN_FAULT", None)
    if fault:
        e["WDN_FAULT"] = fault
    return e


def drive(cfg: Path, night: str, fault: str | None = None, fresh: bool = False,
          timeout: int = 600):
    """One night of ``run_night`` at the date ``night``, in its own process."""
    return forkcli.run([str(cfg), night, *(["fresh"] if fresh else [])], code=DRIVER,
                       capture_output=True, text=True, timeout=timeout, env=env(fault))


def cli(*args: str, fault: str | None = None, timeout: int = 600):
    return forkcli.run([*args], capture_output=True,
                          text=True, timeout=timeout, env=env(fault))


def stored(db: Path) -> list[tuple]:
    """Every stored evaluation as (run, night, status, i, x, cost, feasible)."""
    with Store(db) as st:
        return [(r.id, r.night, r.status, e["i"], tuple(sorted(e["x"].items())), e["cost"],
                 e["feasible"]) for r in st.runs("demo") for e in st.evaluations(r.id)]


def points(db: Path, run_id: int) -> list[tuple]:
    """One run's evaluations as (i, x, cost, feasible): what must equal a reference."""
    return [e[3:] for e in stored(db) if e[0] == run_id]


def runs(db: Path) -> list[tuple[int, str, str]]:
    with Store(db) as st:
        return [(r.id, r.night, r.status) for r in st.runs("demo")]


def no_traceback(r) -> None:
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr


# -- 2: a night killed on one date and started on the next ------------------------------------
@pytest.mark.slow
def test_a_night_killed_yesterday_is_superseded_and_tonight_runs(tmp_path):
    cfg = site(tmp_path)
    db = tmp_path / "store.sqlite"
    r = drive(cfg, "2026-11-20", fault="evaluations@3")
    assert r.returncode == -signal.SIGKILL, r.stderr
    kept = len(stored(db))
    assert kept > 0
    r = drive(cfg, "2026-11-21")
    assert r.returncode == 0, r.stderr
    assert "run 1 of night 2026-11-20 was interrupted and is abandoned" in r.stdout
    assert "superseded by tonight's night 2026-11-21" in r.stdout
    assert runs(db) == [(1, "2026-11-20", "abandoned"), (2, "2026-11-21", "done")]
    assert len([e for e in stored(db) if e[0] == 1]) == kept  # nothing of it lost
    assert (tmp_path / "outbox" / "2026-11-21" / "run.json").is_file()


@pytest.mark.slow
def test_a_clock_set_back_leaves_a_later_interrupted_night_for_its_own_night(tmp_path):
    cfg = site(tmp_path)
    db = tmp_path / "store.sqlite"
    assert drive(cfg, "2026-11-20").returncode == 0
    assert drive(cfg, "2026-11-21", fault="evaluations@3").returncode == -signal.SIGKILL
    kept = len(points(db, 2))
    r = drive(cfg, "2026-11-20")  # the clock back on a night that ran: nothing done
    assert r.returncode == 0, r.stderr
    assert "run 2 of the later night 2026-11-21 is interrupted; the clock says 2026-11-20" in r.stdout
    assert runs(db) == [(1, "2026-11-20", "done"), (2, "2026-11-21", "running")]
    r = drive(cfg, "2026-11-21")  # the clock right again: the night resumes, nothing lost
    assert r.returncode == 0, r.stderr
    assert runs(db) == [(1, "2026-11-20", "done"), (2, "2026-11-21", "done")]
    assert len(points(db, 2)) > kept


# -- 3: a clock in the past ---------------------------------------------------------------
def test_a_clock_in_the_past_starts_no_run_and_says_why(tmp_path):
    cfg = site(tmp_path)
    s = load_site(cfg)
    with pytest.raises(InputError, match=r"all on or after the night's date 2001-01-01.*system clock"):
        run_night(s, today="2001-01-01")
    db = tmp_path / "store.sqlite"
    assert runs(db) == []  # no row left "running" for every later start to trip on
    # a run that an earlier release left running on such a night is closed, not resumed
    with Store(db) as st:
        st.start_run("demo", "2001-01-01", "0" * 16, lambda i: str(tmp_path / f"w{i}"), None)
    out = run_night(s, today="2026-11-21")
    assert "run 1 of night 2001-01-01 was interrupted and is abandoned" in out.note
    assert runs(db) == [(1, "2001-01-01", "abandoned"), (2, "2026-11-21", "done")]


# -- 7: the history revised, or only extended, between a kill and its resume ------------------
def _revise(history: Path, out: Path, before: str, factor: float) -> None:
    lines = history.read_text().splitlines()
    head, rows = lines[0], lines[1:]
    new = []
    for row in rows:
        t, v = row.split(",")
        new.append(f"{t},{float(v) * factor:.2f}" if t[:10] < before and v.strip() else row)
    out.write_text("\n".join([head, *new]) + "\n")


def _with_history(tmp_path: Path, history: Path) -> Path:
    return site(tmp_path, (f'"{ROOT}/sample_networks/net3/history.csv"', f'"{history}"'))


@pytest.mark.slow
def test_a_revised_history_abandons_the_interrupted_night(tmp_path):
    hist = tmp_path / "history.csv"
    hist.write_text((ROOT / "sample_networks/net3/history.csv").read_text())
    cfg = _with_history(tmp_path, hist)
    db = tmp_path / "store.sqlite"
    assert drive(cfg, "2026-11-21", fault="evaluations@3").returncode == -signal.SIGKILL
    kept = len(stored(db))
    killed = tmp_path / "killed.sqlite"
    shutil.copy(db, killed)
    _revise(hist, hist, "2026-11-21", 1.05)  # the utility re-exported the days: 5 % more
    r = drive(cfg, "2026-11-21")
    assert r.returncode == 0, r.stderr
    assert f"the demand history ({hist}) was revised" in r.stdout
    assert runs(db) == [(1, "2026-11-21", "abandoned"), (2, "2026-11-21", "done")]
    # the new run is the night run afresh on the revised history from the same store, to
    # the cent (the abandoned run's points join its design, as they join the reference's)
    ref = tmp_path / "ref"
    ref.mkdir()
    shutil.copy(killed, ref / "store.sqlite")
    ref_hist = ref / "history.csv"
    ref_hist.write_text(hist.read_text())
    rcfg = _with_history(ref, ref_hist)
    assert drive(rcfg, "2026-11-21", fresh=True).returncode == 0
    assert points(db, 2) == points(ref / "store.sqlite", 2)
    assert len(points(db, 1)) == kept  # nothing of the abandoned run lost


@pytest.mark.slow
def test_days_appended_after_the_night_do_not_stop_its_resume(tmp_path):
    src = (ROOT / "sample_networks/net3/history.csv").read_text()
    hist = tmp_path / "history.csv"
    hist.write_text(src)
    cfg = _with_history(tmp_path, hist)
    db = tmp_path / "store.sqlite"
    assert drive(cfg, "2026-11-21", fault="evaluations@3").returncode == -signal.SIGKILL
    kept = len(stored(db))
    _revise(hist, hist, "2026-11-21", 1.0)
    with hist.open("a") as f:  # the feed delivered the night's own day meanwhile
        f.write("".join(f"2026-11-30 {h:02d}:00:00,2000.00\n" for h in range(24)))
    r = drive(cfg, "2026-11-21")
    assert r.returncode == 0, r.stderr
    assert "abandoned" not in r.stdout
    assert runs(db) == [(1, "2026-11-21", "done")]
    ref = tmp_path / "ref"
    ref.mkdir()
    rcfg = site(ref)
    assert drive(rcfg, "2026-11-21").returncode == 0
    assert points(db, 1) == points(ref / "store.sqlite", 1)
    assert len(points(db, 1)) > kept


# -- 8: the INP edited while the night runs -------------------------------------------------
@pytest.mark.slow
def test_an_inp_edited_mid_night_reaches_no_evaluation_and_no_export(tmp_path):
    """Two workers; the INP's demand doubled once evaluations are stored, then a worker
    killed so that its replacement starts after the edit: every evaluation, the best and
    rules.inp are those of the INP the night started with."""
    inp = tmp_path / "Net3.inp"
    inp.write_bytes((ROOT / "sample_networks/net3/Net3.inp").read_bytes())
    rep = (f'"{NET3_INP}"', f'"{inp}"')
    cfg = site(tmp_path, rep, budget=8, executor="processes")
    ref = tmp_path / "ref"
    ref.mkdir()
    rcfg = site(ref, budget=8, executor="processes")
    assert cli("nightly", "--config", str(rcfg), "--once").returncode == 0
    db = tmp_path / "store.sqlite"
    p = forkcli.Popen(["nightly", "--config", str(cfg),
                          "--once"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env())
    t0 = time.time()
    while time.time() - t0 < 300 and _count(db) < 4:
        time.sleep(0.2)
    text = inp.read_text()
    assert "Demand Multiplier  \t1.0" in text
    inp.write_text(text.replace("Demand Multiplier  \t1.0", "Demand Multiplier  \t2.0"))
    from test_faults_exec import pool_workers

    workers = pool_workers(p.pid)
    assert workers, "the night runs on a process pool"
    os.kill(workers[0], signal.SIGKILL)  # its replacement starts after the edit
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    assert "was edited during the night" in out, out
    assert points(db, 1) == points(ref / "store.sqlite", 1)
    pub = next(d for d in (tmp_path / "outbox").iterdir() if d.is_dir() and not d.is_symlink())
    ref_pub = next(d for d in (ref / "outbox").iterdir() if d.is_dir() and not d.is_symlink())
    a, b = json.loads((pub / "run.json").read_text()), json.loads((ref_pub / "run.json").read_text())
    assert a["best"]["cost"] == b["best"]["cost"] and a["network"] == "Net3.inp"
    if (ref_pub / "rules.inp").is_file():  # WNTR writes the line "DEMAND MULTIPLIER    1"
        mult = next(x for x in (pub / "rules.inp").read_text().splitlines()
                    if x.strip().upper().startswith("DEMAND MULTIPLIER"))
        assert float(mult.split()[-1]) == 1.0, mult  # the night's INP, not the edit's 2.0


# -- 9: a historian feed that stopped -------------------------------------------------------
@pytest.mark.slow
def test_stale_history_is_said_then_holds_the_night(tmp_path):
    cfg = site(tmp_path, ("synthetic = true", "synthetic = false"),
               ("max_gap_hours = 2", "max_gap_hours = 2\nmax_age_days = 3\nhold_age_days = 10"))
    s = load_site(cfg)
    # the sample history's newest day is 2026-11-29
    warned = run_night(s, today="2026-12-04")
    assert warned.deployed, warned.gate.reason
    assert "newest clean day is 2026-11-29, 5 days before the night 2026-12-04" in warned.gate.reason
    assert "max_age_days = 3" in warned.gate.reason
    held = run_night(s, today="2026-12-15")
    assert not held.gate.passed and not held.deployed
    assert held.gate.reason.startswith("kept the deployed rules: the demand history's newest clean "
                                       "day is 2026-11-29, 16 days before")
    assert (tmp_path / "outbox" / "latest").resolve() == warned.folder.resolve()


# -- 12: a rollback while the INP is broken -------------------------------------------------
@pytest.mark.slow
def test_runs_and_rollback_work_while_the_inp_is_missing(tmp_path):
    inp = tmp_path / "Net3.inp"
    inp.write_bytes(NET3_INP.read_bytes())
    cfg = site(tmp_path, (f'"{NET3_INP}"', f'"{inp}"'))
    fake_runs(tmp_path, 2)
    inp.unlink()
    r = cli("runs", "--config", str(cfg))
    assert r.returncode == 0, r.stderr
    assert "2026-12-01" in r.stdout and "2026-12-02" in r.stdout
    r = cli("rollback", "--config", str(cfg))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "outbox" / "latest").resolve().name == "night-1"
    r = cli("nightly", "--config", str(cfg), "--once")  # the night itself needs the model
    assert r.returncode == 2 and "INP file" in r.stderr, r.stderr
    no_traceback(r)


# -- 13: SIGTERM, once and twice ----------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("signals", [1, 2])
def test_sigterm_stops_nightly_once_resumably(tmp_path, signals):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    cfg = site(tmp_path, budget=40, executor="processes")
    db = tmp_path / "store.sqlite"
    p = forkcli.Popen(["nightly", "--config", str(cfg),
                          "--once"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**env(), "TMPDIR": str(tmp)})
    t0 = time.time()
    while time.time() - t0 < 300 and not (db.exists() and _count(db) >= 6):
        time.sleep(0.2)
    for _ in range(signals):
        p.send_signal(signal.SIGTERM)
        time.sleep(0.05)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, (p.returncode, err)
    assert "Traceback" not in err and "leaked semaphore" not in err, err
    assert "run again to resume" in err
    ((_, _, status),) = runs(db)
    assert status == "running"  # resumable
    time.sleep(1.0)
    assert list(tmp.glob("wdn-sim-*")) == []
    log = (tmp_path / "nightly.log").read_text()
    assert "signal SIGTERM: stopping after the batch in flight" in log
    if signals == 2:
        assert "second signal (SIGTERM): stopping at once" in log


def _count(db: Path) -> int:
    try:
        return len(stored(db))
    except Exception:  # noqa: BLE001 - the store is being created
        return 0


def test_signals_taken_inside_a_log_write_write_nothing_there(monkeypatch):
    """A signal handler runs between two bytecodes of the main thread, inside a handler's
    write to the console too, where a second write fails ("reentrant call inside
    BufferedWriter", a traceback on the console). Two SIGTERMs taken inside such a write:
    the first shuts the scheduler down once, the second is a second signal (at once), no
    write is re-entered, and both lines are written after the write they interrupted."""
    from wdn_control.ops import service

    monkeypatch.setattr(service, "SAY_WAIT_S", 0.2)  # the write they wait on is this test's
    stop = threading.Event()
    calls: list[str] = []
    stopper = Stopper(stop, lambda: calls.append("at once"), first=lambda: calls.append("shutdown"))

    class Console(io.StringIO):
        inside = False

        def write(self, text: str) -> int:
            if self.inside:
                raise RuntimeError("reentrant call inside <_io.BufferedWriter name=2>")
            self.inside = True
            try:
                if "the night goes on" in text:  # both signals land inside this write
                    stopper(signal.SIGTERM, None)
                    stopper(signal.SIGTERM, None)
                return super().write(text)
            finally:
                self.inside = False

    console = Console()
    lg = logging.getLogger("wdn_control.ops.service")
    h, level = logging.StreamHandler(console), lg.level
    lg.addHandler(h)
    lg.setLevel(logging.INFO)
    try:
        lg.info("the night goes on")
        t0 = time.time()
        while "second signal" not in console.getvalue() and time.time() - t0 < 10:
            time.sleep(0.01)
    finally:
        lg.removeHandler(h)
        lg.setLevel(level)
    assert stop.is_set()
    assert calls == ["shutdown", "at once"]
    lines = console.getvalue().splitlines()
    assert lines[0] == "the night goes on", lines
    assert lines[1].startswith("signal SIGTERM: stopping after the batch"), lines
    assert lines[2].startswith("second signal (SIGTERM): stopping at once"), lines
    stopper(signal.SIGINT, None)  # a third: at once again, never a second shutdown
    assert calls == ["shutdown", "at once", "at once"]


@pytest.mark.slow
def test_a_second_sigterm_to_serve_ends_it_without_a_traceback(tmp_path):
    cfg = site(tmp_path, budget=40, executor="serial")  # still running at the signals
    db = tmp_path / "store.sqlite"
    p = forkcli.Popen(["serve", "--config", str(cfg),
                          "--every", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env())
    t0 = time.time()
    while time.time() - t0 < 300 and _count(db) < 3:
        time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    # the second as soon as the service has taken the first, while the night is still
    # finishing its batch in flight (a fixed pause could outlast that: about 0.2 s here)
    log = tmp_path / "nightly.log"
    t1 = time.time()
    while time.time() - t1 < 60 and "signal SIGTERM: stopping after the batch" not in log.read_text():
        time.sleep(0.01)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode in (0, 130), (p.returncode, err)
    assert "Traceback" not in err and "SchedulerNotRunningError" not in err, err
    log = (tmp_path / "nightly.log").read_text()
    assert "second signal (SIGTERM): stopping at once" in log
    with Store(db) as st:
        (row,) = st.runs("demo")
        assert row.status == "running"  # resumable
    r = cli("nightly", "--config", str(cfg), "--once")
    assert r.returncode == 0, r.stderr
