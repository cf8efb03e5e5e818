"""The command line: every command has --help; evaluate prints the documented JSON."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import forkcli
import pytest
from conftest import DEMO, NET3_INP
from epanet_reference import epanet_energy_report

COMMANDS = ["info", "init", "check", "evaluate", "scenarios", "optimize", "export", "report", "nightly", "serve", "runs",
            "deploy", "rollback"]


def _cli(*args, timeout=300, fork=True):
    env = {**os.environ, "COLUMNS": "200"}
    return forkcli.run([*args], capture_output=True, text=True, timeout=timeout, env=env, fork=fork)


@pytest.mark.parametrize("cmd", COMMANDS)
def test_help(cmd):
    """In this process, through the app itself (typer's runner): a process of its own
    for each command would import WNTR again for each; ``python -m wdn_control --help``
    in a process of its own is the next test."""
    from typer.testing import CliRunner

    from wdn_control.cli.commands import app

    r = CliRunner().invoke(app, [cmd, "--help"], env={"COLUMNS": "200"})
    assert r.exit_code == 0 and "Usage" in r.output and len(r.output) > 100, r.output


@pytest.mark.slow
def test_root_help_lists_commands():
    r = _cli("--help")
    assert r.returncode == 0
    for c in COMMANDS:
        assert c in r.stdout


@pytest.mark.slow
def test_evaluate_json_and_export(tmp_path):
    out = tmp_path / "base.inp"
    r = _cli("evaluate", "--config", str(DEMO), "--json", "--export-inp", str(out))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for k in ("cost", "feasible", "per_scenario", "exported_inp_cost", "label"):
        assert k in d
    s = d["per_scenario"][0]
    for k in ("name", "weight", "cost", "feasible", "violations"):
        assert k in s
    assert d["feasible"] is True
    rep = epanet_energy_report(out)
    assert rep.total_cost == pytest.approx(d["exported_inp_cost"], rel=1e-3)
    assert "ENERGY     YES" in out.read_text() and "GLOBAL PATTERN" in out.read_text()


@pytest.mark.slow
def test_evaluate_thresholds_csv(tmp_path):
    csv = tmp_path / "t.csv"
    csv.write_text("pump,period,on_below_m,off_above_m\n"
                   "10,day,8.4,9.9\n10,night,9.6,9.7\n335,day,4.1,7.2\n335,night,3.9,4.0\n")
    out = tmp_path / "cand.inp"
    r = _cli("evaluate", "--config", str(DEMO), "--thresholds", str(csv), "--json",
             "--export-inp", str(out))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert {t["pump"] for t in d["thresholds"]} == {"10", "335"}
    assert epanet_energy_report(out).total_cost == pytest.approx(d["exported_inp_cost"], rel=1e-3)
    # the INP holds the reference (first) scenario's demand (its rules switch within a
    # second of the evaluator's controls); the cost is the robust mean
    assert d["per_scenario"][0]["energy_cost"] == pytest.approx(d["exported_inp_cost"], rel=1e-4)
    w = [s["weight"] for s in d["per_scenario"]]
    c = [s["cost"] for s in d["per_scenario"]]
    assert len(w) == 7 and d["cost"] == pytest.approx(sum(a * b for a, b in zip(w, c)) / sum(w), rel=1e-6)
    r = _cli("evaluate", "--config", str(DEMO), "--thresholds", str(csv))
    assert r.returncode == 0 and "given thresholds" in r.stdout


@pytest.mark.slow
@pytest.mark.parametrize("body,expect", [
    ("pump,period,on_below_m,off_above_m\n10,day,x,9\n", "row 1, column on_below_m"),
    ("pump,period,on_below_m,off_above_m\n10,dusk,1,9\n", "10/dusk is not a controlled"),
    ("pump,period,on_below_m\n10,day,1\n", "missing column(s) off_above_m"),
    ("pump,period,on_below_m,off_above_m\n10,day,9.5,9\n", "must be below"),
])
def test_evaluate_bad_thresholds(tmp_path, body, expect):
    csv = tmp_path / "t.csv"
    csv.write_text(body)
    r = _cli("evaluate", "--config", str(DEMO), "--thresholds", str(csv))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert str(csv) in r.stderr and expect in r.stderr, r.stderr


@pytest.mark.slow
def test_info_shows_tables():
    r = _cli("info", str(NET3_INP))
    assert r.returncode == 0, r.stderr
    for text in ("Pumps", "Tanks", "Today's control", "Sensors and grids", "335",
                 "today's control reads tank 1"):
        assert text in r.stdout


@pytest.mark.slow
def test_python_m_and_script_agree():
    from pathlib import Path
    exe = Path(sys.executable).parent / "wdn-control"
    assert exe.exists(), "the console script is installed beside the interpreter"
    r = subprocess.run([str(exe), "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == _cli("--version", fork=False).stdout.strip()


def test_progress_eta_is_this_runs_time_per_evaluation(demo_eval):
    """The ETA is the evaluations left times the measured interval between evaluations
    finished here; evaluations resumed from a log (no result) take no time and are not
    counted."""
    import io
    import time

    import numpy as np
    from rich.console import Console

    from wdn_control.cli.render import OptimizeProgress
    from wdn_control.optimize.journal import Record
    from wdn_control.optimize.loop import trial_of

    res = demo_eval.evaluate(demo_eval.space.midpoint())
    rec = Record(0, trial_of(res, "initial", None))
    con = Console(file=io.StringIO(), width=120)
    with OptimizeProgress(con, 10, "EUR") as prog:
        prog.update(rec, None)  # resumed: no time measured
        assert prog.seconds_per_evaluation() == 0.0
        t0 = time.monotonic()
        prog.update(rec, res)  # the first evaluated here: its own time
        assert prog.seconds_per_evaluation() == pytest.approx(res.wall_s)
        time.sleep(0.05)
        prog.update(rec, res)
        dt = prog.seconds_per_evaluation()
        assert 0.05 <= dt <= time.monotonic() - t0
        eta = prog.progress.tasks[0].fields["eta"]
        left = 10 - 3
        h, m, s = (int(v) for v in eta.split(":"))
        assert h * 3600 + m * 60 + s == int(np.round(left * dt))


def test_help_of_every_command_is_plain_and_whole():
    """Every command's --help: no placeholder such as `<bool>` on a flag, and bracketed
    words ([nightly]) kept, not eaten as markup."""
    import typer.main
    from typer.testing import CliRunner

    from wdn_control.cli.commands import app

    names = sorted(typer.main.get_command(app).commands)
    assert {"nightly", "serve", "runs", "deploy", "rollback", "export", "optimize"} <= set(names)
    runner = CliRunner()
    for name in names:
        r = runner.invoke(app, [name, "--help"], env={"COLUMNS": "100"})
        assert r.exit_code == 0, (name, r.output)
        assert "<bool>" not in r.output and "(with )" not in r.output, (name, r.output)
    r = runner.invoke(app, ["nightly", "--help"], env={"COLUMNS": "100"})
    assert "[nightly]" in r.output


@pytest.mark.slow
def test_no_wntr_warning_reaches_the_operator(tmp_path):
    """init, check and evaluate on a network with an unused curve (WNTR warns about it
    when it reads the INP, and about the temporary INPs written from it): stderr is clean."""
    text = NET3_INP.read_text()
    inp = tmp_path / "unused.inp"
    inp.write_text(text.replace("[CURVES]", "[CURVES]\n UNUSED_CURVE  0  100\n UNUSED_CURVE  50  80\n", 1))
    site = tmp_path / "site.toml"
    r = _cli("init", str(inp), "--out", str(site), fork=False)  # WNTR's import warns here too
    assert r.returncode == 0, r.stderr
    for args in (("check", "--config", str(site)), ("evaluate", "--config", str(site)),
                 ("optimize", "--config", str(site), "--budget", "2", "--out", str(tmp_path / "run"))):
        r2 = _cli(*args)  # forked: what they warn of comes from reading the INPs, after the import
        assert r2.returncode in (0, 1), r2.stderr
        for res in (r, r2):
            assert "Warning" not in res.stderr and "warnings.warn" not in res.stderr, res.stderr


def test_json_output_has_no_bare_nan():
    """What `--json` prints goes through json_text: a NaN or inf (a failed day's number)
    is null, and the text is strict JSON."""
    from wdn_control.fileio import json_text

    def refuse(name):
        raise ValueError(name)

    text = json_text({"cost": float("nan"), "per": [1.0, float("inf"), {"m": -float("inf")}]})
    assert json.loads(text, parse_constant=refuse) == {"cost": None, "per": [1.0, None, {"m": None}]}


@pytest.mark.slow
def test_no_control_character_of_an_id_reaches_the_terminal(tmp_path):
    """A pump id with ESC and BEL in it (an INP token may hold them): `info` prints the
    id with the control characters replaced, and no ESC byte at all."""
    import re

    bad = "P\x1b[31mX"
    text = NET3_INP.read_text()
    inp = tmp_path / "esc.inp"
    lines, section = [], ""
    for ln in text.splitlines():  # pump 10 renamed where it is a link (junction 10 stays)
        if ln.startswith("["):
            section = ln.strip().upper()
        if section in ("[PUMPS]", "[STATUS]") and ln.split()[:1] == ["10"]:
            ln = re.sub(r"^(\s*)10", lambda m: m.group(1) + bad, ln)
        lines.append(re.sub(r"^Link 10 ", f"Link {bad} ", ln))
    inp.write_text("\n".join(lines) + "\n")
    env = {**os.environ, "COLUMNS": "200", "FORCE_COLOR": "1", "TERM": "xterm-256color"}
    r = forkcli.run(["info", str(inp)], capture_output=True,
                       timeout=300, env=env)
    assert r.returncode == 0, r.stderr.decode()
    out = r.stdout.decode()
    assert "P?[31mX" in out
    assert "\x1b[31mX" not in out  # (rich's own styles, forced on here, stay)


@pytest.mark.slow
def test_info_prints_control_levels_without_float_noise():
    """WNTR prints Net3's tank control as 5.821680000000001 m (19.1 ft converted): `info`
    shows 5.82168."""
    r = _cli("info", str(NET3_INP))
    assert r.returncode == 0, r.stderr
    assert "LEVEL ABOVE 5.82168 " in r.stdout and "5.8216800000" not in r.stdout


@pytest.mark.slow
def test_optimize_out_naming_a_file_is_a_clear_error(tmp_path):
    f = tmp_path / "afile"
    f.write_text("keep me\n")
    r = _cli("optimize", "--config", str(DEMO), "--out", str(f), "--budget", "1")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--out is a file; expected a folder" in r.stderr and f.read_text() == "keep me\n"


@pytest.mark.slow
def test_path_keys_name_a_loop_and_a_folder(tmp_path):
    """A symbolic-link loop as the network and a folder as the thresholds file: each
    refused with its own reason, never "file not found"."""
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    site = DEMO.read_text().replace("../../sample_networks/net3/Net3.inp", str(tmp_path / "a"))
    (tmp_path / "site.toml").write_text(site)
    r = _cli("check", "--config", str(tmp_path / "site.toml"))
    assert r.returncode == 2 and "[site] network" in r.stderr and "symbolic link loop" in r.stderr
    (tmp_path / "folder.csv").mkdir()
    r = _cli("evaluate", "--config", str(DEMO), "--thresholds", str(tmp_path / "folder.csv"))
    assert r.returncode == 2 and "is a folder, expected a file" in r.stderr, r.stderr


def test_progress_bar_ends_full_and_is_not_drawn_without_an_evaluation(demo_eval):
    """A run that ends before its planned total shows n/n at the end (not "70/74"); a
    night that already ran (no evaluation) draws no bar at all."""
    import io

    from rich.console import Console

    from wdn_control.cli.render import OptimizeProgress
    from wdn_control.optimize.journal import Record
    from wdn_control.optimize.loop import trial_of

    res = demo_eval.evaluate(demo_eval.space.midpoint())
    rec = Record(0, trial_of(res, "initial", None))
    buf = io.StringIO()
    with OptimizeProgress(Console(file=buf, width=120), 74, "EUR") as prog:
        for _ in range(3):
            prog.update(rec, res)
    task = prog.progress.tasks[0]
    assert task.total == task.completed == 3
    empty = io.StringIO()
    with OptimizeProgress(Console(file=empty, width=120), 74, "EUR"):
        pass
    assert "optimising" not in empty.getvalue()
