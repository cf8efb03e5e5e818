"""The bad-input corpus (tests/corpus/cases.toml): every file through the real command
line gives exit code 2, no traceback, and a message naming the file and the key, row,
column or line, with what was found and what was expected."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import forkcli
import pytest
from conftest import ROOT
from typer.testing import CliRunner

from wdn_control.cli.commands import app

CORPUS = ROOT / "tests" / "corpus"
CASES = tomllib.loads((CORPUS / "cases.toml").read_text(encoding="utf-8"))["case"]


def _toml_value(v: object) -> str:
    return json.dumps(v)  # strings, numbers, booleans and lists are spelled alike


def command(case: dict, tmp_path: Path) -> list[str]:
    """The command line that feeds the case's file to the tool, failing early."""
    f = CORPUS / case["file"]
    kind = Path(case["file"]).parts[0]
    if kind == "inps":
        return ["info", str(f)]
    if kind == "configs":
        return [case.get("command", "scenarios"), "--config", str(f)]
    if kind == "thresholds":
        return ["evaluate", "--config", str(CORPUS / "base.toml"), "--thresholds", str(f)]
    if kind == "histories":  # the base site with a [demand] table reading this file
        net = (ROOT / "sample_networks" / "net3" / "Net3.inp").as_posix()
        text = (CORPUS / "base.toml").read_text().replace("../../sample_networks/net3/Net3.inp", net)
        demand = {"history": f.as_posix(), "timezone": "Europe/Rome",
                  **case.get("demand", {})}
        lines = [f"{k} = {_toml_value(v)}" for k, v in demand.items()]
        lines.append('columns = [{ column = "residential_gpm", patterns = ["1"] }]')
        cfg = tmp_path / "site.toml"
        cfg.write_text(text + "\n[demand]\n" + "\n".join(lines) + "\n")
        return ["scenarios", "--config", str(cfg)]
    raise ValueError(f"unknown corpus folder {kind!r}")


def test_corpus_is_large_and_complete():
    files = {p.relative_to(CORPUS).as_posix() for p in CORPUS.rglob("*")
             if p.is_file() and p.name not in ("cases.toml", "base.toml", "README.md")}
    listed = [c["file"] for c in CASES]
    assert len(listed) == len(set(listed)) >= 60
    assert files == set(listed), files ^ set(listed)
    assert all(c["expect"] for c in CASES)


@pytest.mark.parametrize("case", CASES, ids=[c["file"] for c in CASES])
def test_corpus_case(case, tmp_path):
    r = CliRunner().invoke(app, command(case, tmp_path))
    msg = r.stderr
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    assert isinstance(r.exception, SystemExit)  # a clean exit, not an escaped exception
    assert "Traceback" not in r.output
    assert msg.startswith("error: ")
    assert Path(case["file"]).name in msg, msg
    for fragment in case["expect"]:
        assert fragment in msg, f"{fragment!r} not in {msg!r}"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["configs/pump_id_closing_tag.toml", "configs/[/site]/bracket_folder.toml",
                                  "configs/sensor_markup.toml", "thresholds/pump_closing_tag.csv"])
def test_markup_like_text_through_the_real_entry_point(name, tmp_path):
    """``python -m wdn_control`` prints ids and paths that look like rich markup as they are."""
    case = next(c for c in CASES if c["file"] == name)
    r = forkcli.run([*command(case, tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert all(f in r.stderr for f in case["expect"]), r.stderr
