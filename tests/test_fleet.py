"""A fleet of sites (``--fleet DIR``): every site's night runs, one site's broken input is
that site's failure with its reason and no other's, ``runs --fleet`` tables the last night
of each, and the window estimate by hand."""

from __future__ import annotations

import shutil
import subprocess
from datetime import datetime, timezone
from pathlib import Path

import forkcli
import pytest
from conftest import clear_error

from wdn_control.model.site import load_site
from wdn_control.onboard.init import init_site
from wdn_control.ops.fleet import FLEET_LOG, fleet_fit, fleet_night, fleet_runs, pace_s
from wdn_control.ops.store import Store

ROOT = Path(__file__).resolve().parents[1]
NET1 = ROOT / "sample_networks" / "net1" / "Net1.inp"


def _site(folder: Path, name: str, tz: str) -> Path:
    """A Net1 site from ``init``, with a small [nightly] of its own beside it."""
    net = folder / f"{name}.inp"
    shutil.copy(NET1, net)
    res = init_site(net, folder / f"{name}.toml")
    text = res.path.read_text().replace('name = "' + net.stem + '"', f'name = "{name}"', 1)
    text = text.replace("initial_design = 10", "initial_design = 3\nn_trees = 10")
    text = text.replace('executor = "processes"', 'executor = "serial"')
    text += f"""
[nightly]
store = "runs/{name}/store.sqlite"
outbox = "runs/{name}/outbox"
workdir = "runs/{name}/work"
log = "runs/{name}/nightly.log"
schedule = "0 2 * * *"
timezone = "{tz}"
budget = 2
warm_best = 0
"""
    res.path.write_text(text)
    return res.path


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """Four sites; the third's INP deleted after init (as an edit mid-week would), the
    first's store damaged (not SQLite)."""
    d = tmp_path_factory.mktemp("fleet")
    paths = [_site(d, "north", "Europe/Rome"), _site(d, "south", "America/New_York"),
             _site(d, "west", "UTC"), _site(d, "aaa", "UTC")]
    (d / "west.inp").unlink()
    (d / "runs" / "aaa").mkdir(parents=True)
    (d / "runs" / "aaa" / "store.sqlite").write_bytes(b"this is not a database" * 100)
    nights = fleet_night(d, today="2026-12-22")
    return d, paths, nights


def test_sites_that_share_a_name_or_a_nightly_path_are_refused_but_the_first(tmp_path):
    """init writes the [nightly] paths relative to the site's file: two sites in one
    folder would share the store, the outbox (one's rules published as the other's
    latest), the workdir and the log; two sites of one name, one job of the service.
    Each later one is named with what it shares, the first runs; a site in a folder of
    its own does not clash."""
    from wdn_control.ops.fleet import fleet_clashes

    a, b = _site(tmp_path, "north", "UTC"), _site(tmp_path, "south", "UTC")
    b.write_text(b.read_text().replace("runs/south/", "runs/north/"))  # the same paths
    twin = _site(tmp_path, "east", "UTC")
    twin.write_text(twin.read_text().replace('name = "east"', 'name = "north"'))
    own = _site(tmp_path, "west", "UTC")
    sites = [load_site(p) for p in (a, b, twin, own)]
    why = fleet_clashes(sites)
    assert set(why) == {b.resolve(), twin.resolve()}
    assert "[nightly] store" in why[b.resolve()] and "north.toml" in why[b.resolve()]
    assert "[site] name 'north'" in why[twin.resolve()]


def test_every_site_runs_and_a_broken_one_is_its_own(fleet):
    d, paths, nights = fleet
    by = {n.site: n for n in nights}
    assert [n.config.name for n in nights] == ["aaa.toml", "north.toml", "south.toml", "west.toml"]
    aaa = by["aaa"]  # the damaged store: refused, left as it was, and the next site ran
    assert aaa.outcome is None and "store.sqlite" in aaa.error
    assert (d / "runs" / "aaa" / "store.sqlite").read_bytes() == b"this is not a database" * 100
    for name in ("north", "south"):
        o = by[name].outcome
        assert o is not None and o.folder.is_dir() and (o.folder / "run.json").is_file()
        assert (d / "runs" / name / "store.sqlite").is_file()
    west = [n for n in nights if n.config.name == "west.toml"][0]
    assert west.outcome is None and "west.inp" in west.error and "not found" in west.error
    assert not (d / "runs" / "west").exists()  # nothing was made for the broken site
    log = (d / FLEET_LOG).read_text()
    for name in ("north", "south"):
        assert f"site {name} (" in log
    assert "site west (west.toml): failed" in log and "2 ran, 2 failed" in log


def test_runs_tables_the_last_night_of_every_site(fleet):
    d, paths, nights = fleet
    rows = {r.config.name: r for r in fleet_runs(d)}
    for name in ("north", "south"):
        st = Store(d / "runs" / name / "store.sqlite")
        try:
            last = st.runs(name)[-1]
        finally:
            st.close()
        assert rows[f"{name}.toml"].last.id == last.id and rows[f"{name}.toml"].last.night == "2026-12-22"
    assert rows["west.toml"].last is None  # its store was never made: no night yet
    assert rows["aaa.toml"].last is None and "store.sqlite" in rows["aaa.toml"].error
    r = forkcli.run(["runs", "--fleet", str(d)],
                       capture_output=True, text=True, env={"COLUMNS": "200", "PATH": ""})
    assert r.returncode == 0, r.stderr
    for word in ("north", "south", "west", "aaa", "2026-12-22"):
        assert word in r.stdout


def test_the_cli_says_which_site_did_not_run(fleet, tmp_path):
    d, paths, _ = fleet
    # a second fleet folder holding only the broken site: exit 2, its reason, no traceback
    shutil.copy(paths[2], tmp_path / "west.toml")
    assert paths[2].name == "west.toml"
    r = forkcli.run(["nightly", "--fleet", str(tmp_path), "--once"],
                       capture_output=True, text=True)
    clear_error(r, "1 site night(s) did not run: west (west.toml)")
    assert "west.inp" in r.stdout
    r = forkcli.run(["runs", "--fleet", str(tmp_path / "nope")],
                       capture_output=True, text=True)
    clear_error(r, "--fleet: expected a folder of site TOML files")


def test_the_estimate_from_each_sites_last_night(fleet):
    """Each site's pace is its last night's wall time over its evaluations, read from its
    store; its night opens at its schedule's next time in its own time zone."""
    d, paths, _ = fleet
    sites = [load_site(p) for p in paths[:2]]  # north, south
    for s in sites:
        with Store(d / "runs" / s.cfg.name / "store.sqlite") as st:
            row = st.runs(s.cfg.name)[-1]
            k = len(st.evaluations(row.id))
        took = (datetime.fromisoformat(row.finished_at.replace("Z", "+00:00"))
                - datetime.fromisoformat(row.started_at.replace("Z", "+00:00"))).total_seconds()
        assert k == 6 and pace_s(s) == pytest.approx(max(took, 1.0) / k)  # whole seconds kept
    f = fleet_fit(sites, datetime(2026, 12, 22, 0, 0, tzinfo=timezone.utc), scheduled=True)
    by = {x.site: x for x in f.sites}
    # 02:00 in Rome is 01:00 UTC, in New York 07:00 UTC; 1 + 0 + 3 + 2 = 6 evaluations at most
    assert by["north"].begins == datetime(2026, 12, 22, 1, 0, tzinfo=timezone.utc)
    assert by["south"].begins == datetime(2026, 12, 22, 7, 0, tzinfo=timezone.utc)
    assert {x.evaluations for x in f.sites} == {6} and f.fits
    assert fleet_fit([sites[0]], datetime(2026, 12, 22, 0, 0, tzinfo=timezone.utc), False).fits


def _serve_until(folder: Path, done, *args: str, limit: float = 240) -> str:
    """``serve --fleet folder`` until ``done(fleet.log's text)``, then SIGTERM: it exits 0;
    returns the log."""
    import os
    import signal
    import time

    p = forkcli.Popen(["serve", "--fleet", str(folder), *args],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "COLUMNS": "200"})
    log = folder / FLEET_LOG
    t0 = time.time()
    while time.time() - t0 < limit and not done(log.read_text() if log.exists() else ""):
        assert p.poll() is None, p.communicate()
        time.sleep(0.3)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    return log.read_text()


@pytest.mark.slow
def test_serve_says_at_its_start_what_tonight_will_cut(fleet, tmp_path):
    """``serve --fleet`` on the schedule: before any night, fleet.log has the estimate from
    each site's measured pace; a site whose deadline is shorter than its night is named
    cut, with the evaluations it would make."""
    d, _, _ = fleet
    f = tmp_path / "f"
    shutil.copytree(d, f)
    north = f / "north.toml"
    north.write_text(north.read_text().replace("warm_best = 0\n", "warm_best = 0\ndeadline_minutes = 0.01\n"))
    text = _serve_until(f, lambda log: "site south: next night: " in log)
    assert "estimate: site north: cut at its close" in text and "of 6 evaluations" in text
    assert "estimate: site south: fits (6 evaluations" in text
    assert "the fleet's night does not fit: 1 site(s) cut (north)" in text
    # 02:00 in Rome and in New York, as the next nights the service waits for
    assert "site north: next night: " in text and "T02:00+01:00" in text and "T02:00-05:00" in text


@pytest.mark.slow
def test_serve_runs_every_site_on_its_schedule(tmp_path):
    """``serve --fleet`` with a 1-s trigger: both sites' nights run (one at a time) and a
    site whose config does not load is logged, not served; SIGTERM ends the service."""
    _site(tmp_path, "north", "Europe/Rome")
    _site(tmp_path, "south", "Asia/Tokyo")
    (tmp_path / "broken.toml").write_text("[site]\nname = 'x'\n")
    text = _serve_until(tmp_path, lambda log: all(f"site {s}: night done" in log for s in ("north", "south")),
                        "--every", "1")
    assert "site broken.toml not served" in text and "serving site north (north.toml)" in text
    for s in ("north", "south"):
        assert f"site {s}: night done" in text
        assert len(list((tmp_path / "runs" / s / "outbox").glob("20*"))) == 1


@pytest.mark.slow
def test_nights_at_once_share_one_dask_cluster(tmp_path):
    """``fleet.toml``: two nights at a time on one local Dask cluster the fleet starts
    (every site's own ``[execution]`` set aside): every night publishes, each site its own."""
    for name, tz in (("north", "Europe/Rome"), ("south", "Asia/Tokyo"), ("east", "UTC")):
        _site(tmp_path, name, tz)
    (tmp_path / "fleet.toml").write_text('[fleet]\nnights_at_once = 2\n\n[execution]\n'
                                         'executor = "dask"\nworkers = 2\n')
    nights = fleet_night(tmp_path, today="2026-12-22")
    assert [n.config.name for n in nights] == ["east.toml", "north.toml", "south.toml"]
    assert all(n.ran for n in nights), [n.error for n in nights]
    for n in nights:
        run = (n.outcome.folder / "run.json").read_text()
        assert '"executor": "dask"' in run
    log = (tmp_path / FLEET_LOG).read_text()
    assert "2 at once, on dask tcp://" in log and "a local Dask cluster of 2 worker(s)" in log


@pytest.mark.parametrize("text,key,words", [
    ("[fleet]\nnights_at_once = 0\n", "[fleet] nights_at_once", "expected an integer >= 1"),
    ("[fleet]\nnights_at_once = nan\n", "[fleet] nights_at_once", "expected a finite number"),
    ("[fleet]\nnights = 2\n", "[fleet] nights", "unknown key"),
    ('[execution]\nexecutor = "spark"\n', "[execution] executor", "expected one of"),
])
def test_fleet_toml_mistakes(tmp_path, text, key, words):
    from wdn_control.errors import ConfigError
    from wdn_control.model.config.fleet import load_fleet

    p = tmp_path / "fleet.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_fleet(p)
    msg = str(ei.value)
    assert str(p) in msg and key in msg and words in msg, msg


# -- a fleet's shared Dask cluster, killed under it ----------------------------------------------------
def _fleet_on(folder: Path, address: str, budget_b: int) -> None:
    """Three sites a, b, c on the Dask cluster ``address`` (fleet.toml); b's night is long
    enough to be caught in flight."""
    for name in ("a", "b", "c"):
        p = _site(folder, name, "UTC")
        if name == "b":
            p.write_text(p.read_text().replace("budget = 2\n", f"budget = {budget_b}\n"))
    (folder / "fleet.toml").write_text(f'[execution]\nexecutor = "dask"\nscheduler = "{address}"\n'
                                       "workers = 2\nevaluation_timeout_s = 60\n")


def _stored(folder: Path, name: str) -> list[tuple]:
    with Store(folder / "runs" / name / "store.sqlite") as st:
        return [(r.id, r.status, e["i"]) for r in st.runs(name) for e in st.evaluations(r.id)]


def _when_b_has(folder: Path, n: int, p: subprocess.Popen, limit: float = 240) -> None:
    import contextlib
    import time

    t0 = time.time()
    while time.time() - t0 < limit:
        assert p.poll() is None, p.communicate()
        with contextlib.suppress(Exception):  # the store may be being created
            if len(_stored(folder, "b")) >= n:
                return
        time.sleep(0.1)
    raise AssertionError(f"site b has fewer than {n} evaluations after {limit} s")


def _every_site_published(folder: Path, budget_b: int) -> None:
    for name in ("a", "b", "c"):
        rows = _stored(folder, name)
        runs = {(r, s) for r, s, _ in rows}
        assert len(runs) == 1 and next(iter(runs))[1] == "done", (name, runs)  # one run, finished
        # 1 deployed + 0 warm + 3 initial + budget, each index once: none lost or repeated
        n = 1 + 3 + (budget_b if name == "b" else 2)
        assert sorted(i for _, _, i in rows) == list(range(n)), name
        assert (folder / "runs" / name / "outbox" / "latest" / "run.json").is_file(), name


@pytest.mark.slow
def test_a_killed_scheduler_holds_no_sites_night(tmp_path):
    """The fleet's Dask scheduler SIGKILLed during site b's night: b resumes on local
    worker processes from its stored evaluations, c runs there too; every night publishes
    and no evaluation is lost or repeated."""
    from test_faults_exec import DaskCluster, env_of, free_port

    (tmp_path / "workers-tmp").mkdir()
    cluster = DaskCluster(tmp_path / "workers-tmp", free_port()).start()
    try:
        _fleet_on(tmp_path, cluster.address, budget_b=30)
        p = forkcli.Popen(["nightly", "--fleet", str(tmp_path),
                              "--once"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=env_of(tmp_path))
        _when_b_has(tmp_path, 6, p)
        cluster.kill_scheduler()
        out, err = p.communicate(timeout=300)
    finally:
        cluster.stop()
    assert p.returncode == 0, (out, err)
    assert "Traceback" not in err and "fleet: 3 of 3 site night(s) ran" in out
    _every_site_published(tmp_path, 30)
    log = (tmp_path / FLEET_LOG).read_text()
    assert f"the fleet's Dask cluster is lost (lost the Dask scheduler {cluster.address}" in log
    assert "site b: its night resumes on local worker processes" in log
    assert "3 ran, 0 failed" in log


@pytest.mark.slow
def test_a_killed_worker_holds_no_sites_night(tmp_path):
    """A Dask worker process SIGKILLed during site b's night: its nanny restarts it, the
    scheduler runs its evaluation again elsewhere; every night publishes on the cluster,
    no evaluation lost or repeated."""
    import os
    import signal

    from test_faults_exec import DaskCluster, env_of, free_port

    (tmp_path / "workers-tmp").mkdir()
    cluster = DaskCluster(tmp_path / "workers-tmp", free_port()).start()
    try:
        _fleet_on(tmp_path, cluster.address, budget_b=30)
        pids = cluster.worker_pids()
        p = forkcli.Popen(["nightly", "--fleet", str(tmp_path),
                              "--once"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=env_of(tmp_path))
        _when_b_has(tmp_path, 6, p)
        os.kill(pids[0], signal.SIGKILL)
        out, err = p.communicate(timeout=300)
    finally:
        cluster.stop()
    assert p.returncode == 0, (out, err)
    assert "fleet: 3 of 3 site night(s) ran" in out
    _every_site_published(tmp_path, 30)
    log = (tmp_path / FLEET_LOG).read_text()
    assert "is lost" not in log and "3 ran, 0 failed" in log


@pytest.mark.slow
def test_a_night_ends_at_its_window_close_with_its_best(tmp_path):
    """A night started 8 s before its window closes, with a budget far larger: it stops at
    the close and publishes its best so far (the deadline alone would give it an hour)."""
    from zoneinfo import ZoneInfo

    from wdn_control.ops.nightly import run_night

    p = _site(tmp_path, "north", "Europe/Rome")
    p.write_text(p.read_text().replace("budget = 2\n", 'budget = 5000\nwindow_start = "23:00"\n'
                                       'window_end = "05:00"\n'))
    site = load_site(p)
    t_start = datetime.now(ZoneInfo("Europe/Rome"))
    fake_now = datetime(2026, 12, 23, 4, 59, 52, tzinfo=ZoneInfo("Europe/Rome"))
    import time

    t0 = time.monotonic()
    out = run_night(site, today="2026-12-22",
                    clock=lambda: fake_now + (datetime.now(ZoneInfo("Europe/Rome")) - t_start))
    took = time.monotonic() - t0
    assert out.stopped == "deadline" and (out.folder / "run.json").is_file()
    with Store(tmp_path / "runs" / "north" / "store.sqlite") as st:
        n = len(st.evaluations(st.runs("north")[-1].id))
    assert 4 <= n < 5000 and took < 90, (n, took)


@pytest.mark.slow
def test_an_unreachable_cluster_runs_the_fleet_here(tmp_path):
    """fleet.toml names a scheduler nobody listens on: the fleet says so once and every
    site's night runs on local worker processes and publishes."""
    from test_faults_exec import DASK_CONNECT, env_of, free_port

    address = f"tcp://127.0.0.1:{free_port()}"
    _fleet_on(tmp_path, address, budget_b=2)
    r = forkcli.run(["nightly", "--fleet", str(tmp_path), "--once"],
                       capture_output=True, text=True, timeout=600, env=env_of(tmp_path, {DASK_CONNECT: "3s"}))
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert "fleet: 3 of 3 site night(s) ran" in r.stdout and "Traceback" not in r.stderr
    _every_site_published(tmp_path, 2)
    log = (tmp_path / FLEET_LOG).read_text()
    assert f"the fleet's Dask cluster cannot be reached (could not reach the Dask scheduler {address}" in log
    assert "on processes" in log
