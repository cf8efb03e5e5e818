"""A fleet of sites (``--fleet DIR``): every site's night runs, one site's broken input is
that site's failure with its reason and no other's, ``runs --fleet`` tables the last night
of each, and the window estimate by hand."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import clear_error

from wdn_control.model.site import load_site
from wdn_control.onboard.init import init_site
from wdn_control.ops.fleet import FLEET_LOG, fit, fleet_night, fleet_runs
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
    r = subprocess.run([sys.executable, "-m", "wdn_control", "runs", "--fleet", str(d)],
                       capture_output=True, text=True, env={"COLUMNS": "200", "PATH": ""})
    assert r.returncode == 0, r.stderr
    for word in ("north", "south", "west", "aaa", "2026-12-22"):
        assert word in r.stdout


def test_the_cli_says_which_site_did_not_run(fleet, tmp_path):
    d, paths, _ = fleet
    # a second fleet folder holding only the broken site: exit 2, its reason, no traceback
    shutil.copy(paths[2], tmp_path / "west.toml")
    assert paths[2].name == "west.toml"
    r = subprocess.run([sys.executable, "-m", "wdn_control", "nightly", "--fleet", str(tmp_path), "--once"],
                       capture_output=True, text=True)
    clear_error(r, "1 site night(s) did not run: west (west.toml)")
    assert "west.inp" in r.stdout
    r = subprocess.run([sys.executable, "-m", "wdn_control", "runs", "--fleet", str(tmp_path / "nope")],
                       capture_output=True, text=True)
    clear_error(r, "--fleet: expected a folder of site TOML files")


def test_the_window_estimate_by_hand(fleet):
    d, paths, _ = fleet
    sites = [load_site(p) for p in paths[:2]]  # north, south
    # each night: 1 deployed + 0 warm + 3 initial + 2 budget = 6 evaluations at most
    f = fit(sites, seconds_per_evaluation=10.0, workers=2, window_s=40.0)
    assert f.evaluations == {"north": 6, "south": 6}
    assert f.seconds == pytest.approx(60.0) and f.cut == ("south",) and not f.fits
    assert fit(sites, 10.0, 3, 40.0).fits  # 40 s on three workers


@pytest.mark.slow
def test_serve_runs_every_site_on_its_schedule(tmp_path):
    """``serve --fleet`` with a 1-s trigger: both sites' nights run (one at a time) and a
    site whose config does not load is logged, not served; SIGTERM ends the service."""
    import os
    import signal
    import time

    _site(tmp_path, "north", "Europe/Rome")
    _site(tmp_path, "south", "Asia/Tokyo")
    (tmp_path / "broken.toml").write_text("[site]\nname = 'x'\n")
    p = subprocess.Popen([sys.executable, "-m", "wdn_control", "serve", "--fleet", str(tmp_path), "--every", "1"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "COLUMNS": "200"})
    log = tmp_path / FLEET_LOG
    t0 = time.time()
    while time.time() - t0 < 240 and not all(
            f"site {s}: night done" in (log.read_text() if log.exists() else "") for s in ("north", "south")):
        time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    _, errtext = p.communicate(timeout=300)
    assert p.returncode == 0, errtext
    text = log.read_text()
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
