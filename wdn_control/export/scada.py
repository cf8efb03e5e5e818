"""SCADA-ready CSV: one row per pump x period, UTF-8, comma, '.' decimals, ISO 8601 dates."""

from __future__ import annotations

import pandas as pd

from wdn_control.fileio import inert_cell
from wdn_control.model.units import from_metres, length_from_metres, level_unit
from wdn_control.records.run import RunRecord

COLUMNS = ["site", "pump_id", "sensor_id", "quantity", "unit", "period", "start", "end",
           "time_zone", "switch_on_below", "switch_off_above", "valid_from", "run_id",
           "expected_cost_per_day", "cost_basis", "currency"]
TEXT_COLUMNS = ["site", "pump_id", "sensor_id", "quantity", "unit", "period", "time_zone",
                "valid_from", "run_id", "cost_basis", "currency"]
# what expected_cost_per_day is: the figure the optimizer and the gate compare
COST_BASIS = "storage-fair, weighted mean of the demand scenarios"


def scada_frame(run: RunRecord, unit: str) -> pd.DataFrame:
    """The thresholds of ``run.best``: pressures in ``unit`` (m, bar or psi), tank levels
    (``quantity = level``) above the tank's bottom in ft beside psi, else m; the clock
    times in the site's time zone; the expected cost with its basis."""
    best = run.best
    assert best is not None, "a run without feasible thresholds has no SCADA export"
    rows = []
    for t in best.thresholds:
        level = t.quantity == "level"
        u = level_unit(unit) if level else unit

        def conv(v: float) -> float:
            return round(length_from_metres(v, u) if level else from_metres(v, u), 4)

        rows.append({
            "site": run.site, "pump_id": t.pump, "sensor_id": t.sensor,
            "quantity": t.quantity, "unit": u, "period": t.period,
            "start": t.start, "end": t.end, "time_zone": run.timezone or "UTC",
            "switch_on_below": conv(t.on_below_m), "switch_off_above": conv(t.off_above_m),
            "valid_from": run.valid_from, "run_id": run_tag(run),
            "expected_cost_per_day": round(best.cost, 2), "cost_basis": COST_BASIS,
            "currency": run.currency})
    df = pd.DataFrame(rows, columns=COLUMNS)
    for c in TEXT_COLUMNS:  # ids from the INP and the config never run in a spreadsheet
        df[c] = df[c].map(lambda v: inert_cell(str(v)))
    return df


def run_tag(run: RunRecord) -> str:
    """A run's tag in SCADA files: site, creation time and config hash (the nightly
    store's integer run id is a different thing)."""
    stamp = run.created_at.replace("-", "").replace(":", "")
    return f"{run.site or 'site'}-{stamp}-{run.config_hash[:8]}"


def scada_csv(run: RunRecord, unit: str) -> str:
    return scada_frame(run, unit).to_csv(index=False, lineterminator="\n")
