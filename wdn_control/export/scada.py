"""SCADA-ready CSV: one row per pump x period, UTF-8, comma, '.' decimals, ISO 8601 dates."""

from __future__ import annotations

import pandas as pd

from wdn_control.model.units import from_metres
from wdn_control.records.run import RunRecord

COLUMNS = ["site", "pump_id", "sensor_id", "quantity", "unit", "period", "start", "end",
           "switch_on_below", "switch_off_above", "valid_from", "run_id",
           "expected_cost_per_day", "currency"]


def scada_frame(run: RunRecord, unit: str) -> pd.DataFrame:
    """The thresholds of ``run.best``: pressures in ``unit`` (m, bar or psi), tank levels
    (``quantity = level``) in metres above the tank's bottom."""
    best = run.best
    assert best is not None, "a run without feasible thresholds has no SCADA export"
    rows = []
    for t in best.thresholds:
        u = "m" if t.quantity == "level" else unit  # a tank level is metres above its bottom
        rows.append({
            "site": run.site, "pump_id": t.pump, "sensor_id": t.sensor,
            "quantity": t.quantity, "unit": u, "period": t.period,
            "start": t.start, "end": t.end,
            "switch_on_below": round(from_metres(t.on_below_m, u), 4),
            "switch_off_above": round(from_metres(t.off_above_m, u), 4),
            "valid_from": run.valid_from, "run_id": run_tag(run),
            "expected_cost_per_day": round(best.cost, 2), "currency": run.currency})
    return pd.DataFrame(rows, columns=COLUMNS)


def run_tag(run: RunRecord) -> str:
    """A run's tag in SCADA files: site, creation time and config hash (the nightly
    store's integer run id is a different thing)."""
    stamp = run.created_at.replace("-", "").replace(":", "")
    return f"{run.site or 'site'}-{stamp}-{run.config_hash[:8]}"


def scada_csv(run: RunRecord, unit: str) -> str:
    return scada_frame(run, unit).to_csv(index=False, lineterminator="\n")
