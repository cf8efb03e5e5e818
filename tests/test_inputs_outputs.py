"""Where the tool writes: an --out that cannot be written is refused before the work, with
its path and exit 2 (no traceback, no temporary file left); no command writes over the
site's own config, network or history; a site whose current control does not run still
gets its summary; and `init` with a short history writes a config that runs as it is."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from pathlib import Path

import pytest
from conftest import NET3_INP, ROOT
from typer.testing import CliRunner

from wdn_control.cli.commands import app


def _run(*args: str):
    r = CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "200"})
    return r


def _refused(r, *words: str) -> None:
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    assert isinstance(r.exception, SystemExit), r.exception  # not an escaped exception
    assert "Traceback" not in r.output
    for w in words:
        assert w in r.stderr, (w, r.stderr)


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _no_temp_files(folder: Path) -> None:
    left = [p.name for p in folder.rglob(".*.tmp")]
    assert not left, left


@pytest.fixture()
def site(tmp_path: Path) -> Path:
    """Net3 through `init` (its site TOML beside a copy of the INP)."""
    shutil.copy(NET3_INP, tmp_path / "Net3.inp")
    r = _run("init", tmp_path / "Net3.inp", "--out", tmp_path / "site.toml")
    assert r.exit_code == 0, r.output
    (tmp_path / "afile").write_text("not a folder\n")
    (tmp_path / "empty").mkdir()
    return tmp_path / "site.toml"


def test_an_out_that_cannot_be_written_is_refused_with_its_path(site):
    d = site.parent
    cases = [
        (("init", d / "Net3.inp", "--out", d / "empty", "--force"), "is a folder"),
        (("init", d / "Net3.inp", "--out", d / "afile" / "site.toml"), "afile is a file, not a folder"),
        (("optimize", "--config", site, "--budget", "1", "--out", d / "afile" / "run"),
         "afile is a file, not a folder"),
        (("optimize", "--config", site, "--budget", "1", "--out", d / "afile"), "is a file; expected a folder"),
        (("evaluate", "--config", site, "--export-inp", d / "empty"), "--export-inp is a folder"),
        (("evaluate", "--config", site, "--export-inp", d / "afile" / "x.inp"), "afile is a file"),
    ]
    for args, words in cases:
        r = _run(*args)
        _refused(r, words, str(args[args.index("--out" if "--out" in args else "--export-inp") + 1]))
    assert not (d / "afile" / "run").exists() and not any((d / "empty").iterdir())
    _no_temp_files(d)


def test_no_command_writes_over_the_sites_own_files(site):
    d = site.parent
    (d / "h_today.csv").write_text("timestamp,flow\n")
    before = {p: _digest(p) for p in (site, d / "Net3.inp", d / "h_today.csv")}
    for args, what in [
        (("evaluate", "--config", site, "--export-inp", d / "Net3.inp"), "the site's network"),
        (("evaluate", "--config", site, "--export-inp", site), "the site's config"),
        (("init", d / "Net3.inp", "--out", d / "Net3.inp", "--force"), "names the network"),
        (("init", d / "Net3.inp", "--history", d / "h_today.csv", "--out", d / "h.toml"),
         "today's thresholds CSV names the --history file"),
    ]:
        _refused(_run(*args), what, "choose another")
    assert {p: _digest(p) for p in before} == before


def test_export_and_report_refuse_the_sites_files_and_a_folder(site):
    d = site.parent
    r = _run("optimize", "--config", site, "--budget", "0", "--out", d / "run")
    assert r.exit_code == 0, r.output
    before = {p: _digest(p) for p in (site, d / "Net3.inp")}
    for args, what in [
        (("export", "--run", d / "run", "--format", "scada", "--out", site, "--force-unapproved"),
         "the site's config"),
        (("export", "--run", d / "run", "--format", "inp", "--out", d / "Net3.inp", "--force-unapproved"),
         "the site's network"),
        (("report", "--run", d / "run", "--out", site), "the site's config"),
        (("report", "--run", d / "run", "--out", d / "empty"), "is a folder"),
    ]:
        _refused(_run(*args), what)
    assert {p: _digest(p) for p in before} == before
    _no_temp_files(d)
    r = _run("report", "--run", d / "run", "--out", d / "again.html")  # the site's unit, found
    assert r.exit_code == 0 and (d / "again.html").stat().st_size > 100_000, r.output


def test_a_path_that_fails_when_written_is_one_line_and_exit_2(tmp_path):
    """A folder with no write permission: the check before the work says so; where a
    write fails all the same (root passes every permission check), the message names
    the file and no temporary file is left."""
    from wdn_control.errors import OutputError
    from wdn_control.fileio import write_atomic

    locked = tmp_path / "locked"
    locked.mkdir()
    os.chmod(locked, 0o500)
    try:
        if os.geteuid() != 0:
            r = _run("init", NET3_INP, "--out", locked / "site.toml")
            _refused(r, str(locked / "site.toml"), "no permission")
        with pytest.raises(OutputError, match="x.txt"):
            write_atomic(Path("/proc/no-such-folder/x.txt"), "text")
    finally:
        os.chmod(locked, 0o700)
    _no_temp_files(tmp_path)


def test_a_site_whose_current_control_does_not_run_gets_its_summary(tmp_path):
    """Net3 with EPANET told to stop when it cannot balance (3 trials): today's control
    itself fails, as EPANET's own run of the file does; optimize ends with the reason, not
    a crash, and exports nothing."""
    from wdn_control import epanet

    text = re.sub(r"(?m)^\s*Trials\s+\d+", " Trials 3", NET3_INP.read_text())
    text = re.sub(r"(?m)^\s*Unbalanced\s+.*$", " Unbalanced STOP", text)
    inp = tmp_path / "stop.inp"
    inp.write_text(text)
    proj = epanet.Project(str(inp), str(tmp_path / "r.rpt"))  # EPANET's own verdict
    try:
        proj.open_hydraulics()
        proj.init_hydraulics()
        t, code = proj.run_hydraulics()
        step, _ = proj.next_hydraulics()
        assert (t, code, step) == (0, 1, 0)  # warning 1, unbalanced, and the run ends at once
    finally:
        proj.close()
    cfg = tmp_path / "site.toml"
    base = (ROOT / "tests" / "corpus" / "base.toml").read_text()
    cfg.write_text(base.replace("../../sample_networks/net3/Net3.inp", inp.as_posix()))
    r = _run("optimize", "--config", cfg, "--budget", "1", "--out", tmp_path / "run")
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    assert r.exit_code == 0, r.output
    said = " ".join(r.stdout.split())  # as the terminal wraps it
    assert "current control: not simulated" in said and "unbalanced" in said
    assert "nothing exported" in said
    assert not (tmp_path / "run" / "rules.inp").exists()


def _history(path: Path, days: int) -> Path:
    """The sample history's first ``days`` days (hourly, all clean)."""
    lines = (ROOT / "sample_networks" / "net3" / "history.csv").read_text().splitlines()
    path.write_text("\n".join(lines[:1 + 24 * days]) + "\n")
    return path


@pytest.mark.parametrize(("days", "scenarios", "horizon"), [(10, 4, 7), (5, 1, 5), (40, 7, 7)])
def test_init_with_a_short_history_writes_a_config_that_runs(tmp_path, days, scenarios, horizon):
    """10 clean days hold 4 runs of 7 consecutive days (starting on days 1-4), so
    scenarios = 4; 5 days hold no run of 7, so the objective is those 5 days, one
    scenario; 40 days keep init's 7 and 7. `scenarios` then runs the written config."""
    import tomllib

    shutil.copy(NET3_INP, tmp_path / "Net3.inp")
    hist = _history(tmp_path / "history.csv", days)
    r = _run("init", tmp_path / "Net3.inp", "--history", hist, "--out", tmp_path / "site.toml")
    assert r.exit_code == 0, r.output
    cfg = tomllib.loads((tmp_path / "site.toml").read_text())
    assert (cfg["demand"]["scenarios"], cfg["objective"]["days"]) == (scenarios, horizon)
    r = _run("scenarios", "--config", tmp_path / "site.toml")
    assert r.exit_code == 0, r.output
    assert r.stdout.count("..") >= scenarios


def test_a_separator_at_the_end_of_every_data_row_is_read_as_no_field(demo_site, tmp_path):
    """A spreadsheet's or historian's export that ends each data row, not the header,
    with a comma: the same thresholds as the file without (pandas alone would take the
    first column for an index and shift every name by one)."""
    from wdn_control.formats.thresholds_csv import read_thresholds_csv
    from wdn_control.model.problem import ThresholdSpace

    space = ThresholdSpace(demo_site.cfg.pumps)
    rows = [f"{p.pump},{per.name},{p.lower.values()[1]:.6f},{p.upper.values()[-2]:.6f}"
            for p in demo_site.cfg.pumps for per in p.periods]
    clean, trailing = tmp_path / "clean.csv", tmp_path / "trailing.csv"
    header = "pump,period,on_below_m,off_above_m"
    clean.write_text("\n".join([header, *rows]) + "\n")
    trailing.write_text("\n".join([header, *[r + "," for r in rows]]) + "\n")
    a, b = read_thresholds_csv(clean, space), read_thresholds_csv(trailing, space)
    assert len(rows) >= 4 and list(a) == list(b)


@pytest.mark.parametrize(("sql", "words"), [
    ("UPDATE deployments SET thresholds = 'garbage' WHERE id = 1",
     ("table deployments, row 1, column thresholds", "'garbage'", "restore it from a backup")),
    ("UPDATE runs SET baseline_cost = 'abc' WHERE id = 2",
     ("table runs, row 2, column baseline_cost", "'abc'", "expected a number or NULL")),
])
def test_a_store_edited_outside_the_tool_is_said_not_crashed_on(tmp_path, sql, words):
    """A value SQLite kept where the tool writes another kind (SQLite types no column):
    reading the store's runs and deployments says where, and changes nothing."""
    import sqlite3

    from conftest import fake_runs

    from wdn_control.ops.store import Store, StoreError

    fake_runs(tmp_path, 2)
    db = tmp_path / "store.sqlite"
    with sqlite3.connect(db) as con:
        con.execute(sql)
    con.close()
    before = _digest(db)
    with Store(db) as st, pytest.raises(StoreError) as err:
        st.runs("demo")
        st.chain("demo")
    for w in (str(db), *words):
        assert w in str(err.value), (w, str(err.value))
    assert _digest(db) == before


def test_init_with_a_history_of_no_clean_day_writes_its_files_and_says_so(tmp_path):
    """Every day with a 7-h gap (longer than max_gap_hours = 2): no clean day. init still
    writes the site and today's thresholds, as without the sizing, and says why no
    scenario can be drawn; nothing of its check is left beside them."""
    shutil.copy(NET3_INP, tmp_path / "Net3.inp")
    lines = (ROOT / "sample_networks" / "net3" / "history.csv").read_text().splitlines()
    kept = [lines[0], *[ln for k, ln in enumerate(lines[1:24 * 10 + 1]) if not 2 <= k % 24 < 9]]
    (tmp_path / "gappy.csv").write_text("\n".join(kept) + "\n")
    r = _run("init", tmp_path / "Net3.inp", "--history", tmp_path / "gappy.csv", "--out", tmp_path / "site.toml")
    assert r.exit_code == 0, r.output
    assert "no scenario can be drawn" in " ".join(r.stdout.split())  # as the terminal wraps it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["Net3.inp", "gappy.csv", "site.toml", "site_today.csv"]
