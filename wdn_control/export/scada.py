"""SCADA-ready CSV: one row per pump x period, UTF-8, comma, '.' decimals, ISO 8601 dates."""

from __future__ import annotations

from typing import Any

import pandas as pd

from wdn_control.model.units import from_metres

COLUMNS = ["site", "pump_id", "sensor_id", "quantity", "unit", "period", "start", "end",
           "switch_on_below", "switch_off_above", "valid_from", "run_id",
           "expected_cost_per_day", "currency"]


def scada_frame(run: dict[str, Any], unit: str) -> pd.DataFrame:
    """The thresholds of ``run["best"]``: pressures in ``unit`` (m, bar or psi), tank
    levels (``quantity = level``) in metres above the tank's bottom."""
    best = run["best"]
    rows = []
    for t in best["thresholds"]:
        quantity = t.get("quantity", "pressure")
        u = "m" if quantity == "level" else unit  # a tank level is metres above its bottom
        rows.append({
            "site": run.get("site", ""), "pump_id": t["pump"], "sensor_id": t["sensor"],
            "quantity": quantity, "unit": u, "period": t["period"],
            "start": t["start"], "end": t["end"],
            "switch_on_below": round(from_metres(t["on_below_m"], u), 4),
            "switch_off_above": round(from_metres(t["off_above_m"], u), 4),
            "valid_from": run["created_at"][:10], "run_id": run_id(run),
            "expected_cost_per_day": round(best["cost"], 2), "currency": run["currency"]})
    return pd.DataFrame(rows, columns=COLUMNS)


def run_id(run: dict[str, Any]) -> str:
    """A run's id: site, creation time and config hash."""
    stamp = run["created_at"].replace("-", "").replace(":", "")
    return f"{run.get('site', 'site')}-{stamp}-{run['config_hash'][:8]}"


def scada_csv(run: dict[str, Any], unit: str) -> str:
    return scada_frame(run, unit).to_csv(index=False, lineterminator="\n")
