"""Refuse instead of guessing: resuming a run with another config or seed."""

from __future__ import annotations

import json

import pytest
from conftest import site_text
from typer.testing import CliRunner

from wdn_control.cli.commands import app


def _serial(folder, *edits):
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "site.toml"
    p.write_text(site_text(('executor = "processes"', 'executor = "serial"'), *edits))
    return p


@pytest.mark.slow
def test_resume_with_another_seed_or_config_is_refused(tmp_path):
    cfg = _serial(tmp_path)
    out = tmp_path / "run"
    cli = CliRunner()
    r = cli.invoke(app, ["optimize", "--config", str(cfg), "--budget", "0", "--seed", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    log = (out / "evaluations.jsonl").read_text()
    run = json.loads((out / "run.json").read_text())

    r = cli.invoke(app, ["optimize", "--config", str(cfg), "--budget", "2", "--seed", "2", "--out",
                         str(out), "--resume"])
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert str(out) in r.stderr and "seed 1 in run.json, 2 now" in r.stderr, r.stderr

    changed = _serial(tmp_path / "changed", ("tank_min_margin_m = 0.5", "tank_min_margin_m = 0.6"))
    r = cli.invoke(app, ["optimize", "--config", str(changed), "--budget", "2", "--seed", "1",
                         "--out", str(out), "--resume"])
    assert r.exit_code == 2
    assert f"config_hash {run['config_hash']!r} in run.json" in r.stderr, r.stderr
    assert "site config or its network changed" in r.stderr
    # nothing stored was touched by the refusals
    assert (out / "evaluations.jsonl").read_text() == log
    assert json.loads((out / "run.json").read_text())["seed"] == 1

    r = cli.invoke(app, ["optimize", "--config", str(cfg), "--budget", "2", "--seed", "1", "--out",
                         str(out), "--resume"])
    assert r.exit_code == 0, r.output
    assert len((out / "evaluations.jsonl").read_text().splitlines()) == run["evaluations"] + 2


@pytest.mark.parametrize("args, words", [
    (["--resume", "--fresh"], "--resume and --fresh contradict each other"),
    (["--fleet-instead", "--fresh"], "are for one site"),
    (["--fleet-instead", "--fresh-store"], "are for one site"),
])
def test_nightly_flags_that_contradict_are_refused_before_anything_runs(tmp_path, args, words):
    """Contradicting flags are refused with exit 2 before a store, a log or a run exists."""
    cfg = _serial(tmp_path)
    where = (["--fleet", str(tmp_path)] if "--fleet-instead" in args else ["--config", str(cfg)])
    flags = [a for a in args if a != "--fleet-instead"]
    r = CliRunner().invoke(app, ["nightly", *where, "--once", *flags])
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    assert words in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["site.toml"]  # nothing written
