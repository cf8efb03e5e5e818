"""The configuration reference cannot drift from the code that checks the keys.

``docs/configuration.md`` is written from the key records (``model/config/*``); the
reader takes every default and bound from them and refuses to read a key that has none.
Here: the document equals what the records write; every record's default equals the
dataclass's; every documented bound is enforced on a real site file; and a key read
without a record fails.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path
from typing import Any

import pytest

from wdn_control.errors import ConfigError
from wdn_control.model.config import load_config
from wdn_control.model.config.demand import DEMAND_KEYS
from wdn_control.model.config.feasibility import FEASIBILITY_KEYS
from wdn_control.model.config.keys import REQUIRED
from wdn_control.model.config.operations import EXECUTION_KEYS, NIGHTLY_KEYS
from wdn_control.model.config.optimizer import OPTIMIZER_KEYS
from wdn_control.model.config.reader import TableReader
from wdn_control.model.config.records import (
    DemandSettings,
    ExecutionSettings,
    Feasibility,
    NightlySettings,
    OptimizerSettings,
    SimulationSettings,
    StorageSettings,
)
from wdn_control.model.config.reference import TABLES, reference_markdown
from wdn_control.model.config.site import SIMULATION_KEYS
from wdn_control.model.config.storage import STORAGE_KEYS

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "deployments" / "demo" / "site.toml"


def test_reference_document_is_current():
    doc = (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8")
    assert doc == reference_markdown(), (
        "docs/configuration.md differs from the key records: run "
        "`python -m wdn_control.model.config.reference > docs/configuration.md`")


def test_every_key_has_a_meaning_and_every_none_says_what_it_means():
    for heading, keys in TABLES:
        for k in keys.values():
            assert k.doc.strip(), f"{heading} {k.name}: no meaning"
            assert k.default is not None or k.none, f"{heading} {k.name}: None means what?"
            if k.kind == "one of":
                assert k.choices, f"{heading} {k.name}: one of what?"


@pytest.mark.parametrize("keys, record", [
    (OPTIMIZER_KEYS, OptimizerSettings()),
    (FEASIBILITY_KEYS, Feasibility()),
    (EXECUTION_KEYS, ExecutionSettings()),
    (SIMULATION_KEYS, SimulationSettings()),
    (STORAGE_KEYS, StorageSettings()),
    (DEMAND_KEYS, DemandSettings(Path("."), ())),
    (NIGHTLY_KEYS, NightlySettings(Path("."), Path("."), Path("."), Path("."))),
], ids=lambda x: type(x).__name__ if dataclasses.is_dataclass(x) else "")
def test_documented_defaults_are_the_records(keys, record):
    fields = {f.name for f in dataclasses.fields(record)}
    if isinstance(record, OptimizerSettings):
        assert set(keys) == fields  # every setting of the search is a key, and no more
    for k in keys.values():
        if k.name not in fields or k.default is REQUIRED or k.kind in ("table", "path"):
            continue
        want = getattr(record, k.name)
        got = tuple(k.default) if isinstance(k.default, list) else k.default
        assert got == want, f"{k.name}: documented {k.default!r}, the record's {want!r}"


def test_loading_the_demo_gives_the_documented_defaults():
    cfg = load_config(DEMO)  # the demo leaves these out
    assert cfg.simulation.pressure_step_s == SIMULATION_KEYS["pressure_step_s"].default
    assert cfg.nightly.warm_best == NIGHTLY_KEYS["warm_best"].default
    assert cfg.optimizer.method == OPTIMIZER_KEYS["method"].default == "auto"
    assert cfg.feasibility.warning_window_minutes == 60.0


def test_a_key_read_without_a_record_is_the_codes_mistake(tmp_path):
    r = TableReader(tmp_path / "site.toml", {"budget": 3}, "optimizer", {})
    with pytest.raises(KeyError, match="no Key record"):
        r.integer("budget")
    with pytest.raises(ConfigError, match="unknown key `budget`"):
        r.check_keys()


# --- every documented bound, on a real file -------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def _toml(data: dict[str, Any]) -> str:
    out = []
    for name, table in data.items():
        rows = table if isinstance(table, list) else [table]
        for row in rows:
            out.append(f"[[{name}]]" if isinstance(table, list) else f"[{name}]")
            out += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in row.items()]
    return "\n".join(out) + "\n"


def _demo_data() -> dict[str, Any]:
    data = tomllib.loads(DEMO.read_text(encoding="utf-8"))
    base = DEMO.parent
    data["site"]["network"] = str((base / data["site"]["network"]).resolve())
    data["demand"]["history"] = str((base / data["demand"]["history"]).resolve())
    return data


def _placed(heading: str, data: dict[str, Any]) -> dict[str, Any]:
    """The table of the demo's data that a key under ``heading`` is written in."""
    if heading == "[tariff] blocks = [{…}]":
        return data["tariff"]["blocks"][0]
    if heading == "[[pumps]]":
        return data["pumps"][0]
    if heading.startswith("[[pumps]] lower"):
        return data["pumps"][0]["lower"]
    if heading.endswith(".tanks.ID]"):
        table = heading[1:].split(".")[0]
        return data.setdefault(table, {}).setdefault("tanks", {}).setdefault("1", {})
    return data.setdefault(heading.strip("[]"), {})


def _bounded():
    for heading, keys in TABLES:
        if heading in ("The file's tables", "[[pumps]] periods = [{…}]"):
            continue
        for k in keys.values():
            if k.kind not in ("number", "integer"):
                continue
            if k.lo is not None:
                yield pytest.param(heading, k.name, k.lo if k.above else k.lo - 1,
                                   id=f"{heading} {k.name} low")
            if k.hi is not None:
                yield pytest.param(heading, k.name, k.hi + 1, id=f"{heading} {k.name} high")


@pytest.mark.parametrize("heading, name, value", list(_bounded()))
def test_every_documented_bound_is_enforced(tmp_path, heading, name, value):
    kind = next(k for h, keys in TABLES if h == heading for k in keys.values() if k.name == name).kind
    data = _demo_data()
    _placed(heading, data)[name] = int(value) if kind == "integer" else float(value)
    site = tmp_path / "site.toml"
    site.write_text(_toml(data), encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        load_config(site)
    assert exc.value.key.endswith(name) or exc.value.key.endswith(f".{name}"), exc.value
    assert "expected" in exc.value.message


def test_the_demo_written_back_loads(tmp_path):
    """The writer above is faithful: without a change, the file loads as the demo."""
    site = tmp_path / "site.toml"
    site.write_text(_toml(_demo_data()), encoding="utf-8")
    a, b = load_config(site), load_config(DEMO)
    assert (a.pumps, a.tariff, a.optimizer, a.feasibility) == (b.pumps, b.tariff, b.optimizer,
                                                               b.feasibility)
