"""The configuration reference, written from the key records of every table.

``python -m wdn_control.model.config.reference > docs/configuration.md`` regenerates the
document; a test compares the two, so a key added or changed without its record, or a
record changed without the document, fails.
"""

from __future__ import annotations

import math
from typing import Any

from wdn_control.model.config.demand import COLUMN_KEYS, DEMAND_KEYS
from wdn_control.model.config.feasibility import FEASIBILITY_KEYS, TANK_LIMIT_KEYS
from wdn_control.model.config.keys import REQUIRED, Key
from wdn_control.model.config.operations import EXECUTION_KEYS, NIGHTLY_KEYS
from wdn_control.model.config.optimizer import OPTIMIZER_KEYS
from wdn_control.model.config.pumps import GRID_KEYS, PERIOD_KEYS, PUMP_KEYS
from wdn_control.model.config.site import (
    EXPORT_KEYS,
    OBJECTIVE_KEYS,
    SECTION_KEYS,
    SIMULATION_KEYS,
    SITE_KEYS,
)
from wdn_control.model.config.storage import STORAGE_KEYS, STORAGE_TANK_KEYS
from wdn_control.model.config.tariff import BLOCK_KEYS, TARIFF_KEYS

# (heading, keys): every table and inline table a site file may hold, in file order
TABLES: tuple[tuple[str, dict[str, Key]], ...] = (
    ("The file's tables", SECTION_KEYS),
    ("[site]", SITE_KEYS),
    ("[tariff]", TARIFF_KEYS),
    ("[tariff] blocks = [{…}]", BLOCK_KEYS),
    ("[[pumps]]", PUMP_KEYS),
    ("[[pumps]] lower, upper = {…}", GRID_KEYS),
    ("[[pumps]] periods = [{…}]", PERIOD_KEYS),
    ("[feasibility]", FEASIBILITY_KEYS),
    ("[feasibility.tanks.ID]", TANK_LIMIT_KEYS),
    ("[storage]", STORAGE_KEYS),
    ("[storage.tanks.ID]", STORAGE_TANK_KEYS),
    ("[optimizer]", OPTIMIZER_KEYS),
    ("[simulation]", SIMULATION_KEYS),
    ("[objective]", OBJECTIVE_KEYS),
    ("[export]", EXPORT_KEYS),
    ("[demand]", DEMAND_KEYS),
    ("[demand] columns = [{…}]", COLUMN_KEYS),
    ("[execution]", EXECUTION_KEYS),
    ("[nightly]", NIGHTLY_KEYS),
)


def _literal(v: Any) -> str:
    """A default as it would be written in TOML."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, int):
        return f"{v:,}".replace(",", " ") if abs(v) >= 10_000 else str(v)
    if isinstance(v, dict):
        return "—"
    if isinstance(v, list):
        return "[]"
    return str(v)


def _bound(x: float) -> str:
    if float(x).is_integer():
        return f"{int(x):,}".replace(",", " ")
    return f"{x:g}" if math.isfinite(x) else str(x)


def bounds(k: Key) -> str:
    """The key's bounds or choices, as the reference shows them."""
    if k.choices:
        return ", ".join(f'"{c}"' for c in k.choices)
    lo = None if k.lo is None else _bound(k.lo)
    hi = None if k.hi is None else _bound(k.hi)
    if lo is not None and hi is not None:
        return f"{lo} … {hi}" + (f" (> {lo})" if k.above else "")
    if lo is not None:
        return f"{'>' if k.above else '≥'} {lo}"
    if hi is not None:
        return f"≤ {hi}"
    return ""


def default(k: Key) -> str:
    """The key's default as the reference shows it."""
    if k.default is REQUIRED:
        return "required"
    if k.default is None:
        return f"none: {k.none}" if k.none else "none"
    return _literal(k.default)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def reference_markdown() -> str:
    """``docs/configuration.md``: every key of every table, its unit, default and bounds."""
    out = [
        "# Configuration reference",
        "",
        ("Every key a site file (`site.toml`) may hold, table by table. Thresholds, pressures "
         "and levels are metres of head in the file, whatever the INP's units; exports convert "
         "them. A key not listed here is refused, with the nearest valid name; a value outside "
         "its bounds is refused naming the file, the table and the key (exit code 2)."),
        "",
        ("This document is written from the code that checks the keys "
         "(`python -m wdn_control.model.config.reference > docs/configuration.md`); "
         "`tests/test_config_reference.py` fails when the two differ."),
        "",
    ]
    for heading, keys in TABLES:
        out += [f"## {heading}", "", "| key | holds | unit | default | bounds | meaning |",
                "|---|---|---|---|---|---|"]
        for k in keys.values():
            out.append("| " + " | ".join(_cell(x) for x in (
                f"`{k.name}`", k.kind, k.unit, default(k), bounds(k), k.doc)) + " |")
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(reference_markdown(), end="")
