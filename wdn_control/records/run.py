"""``run.json``: the machine-readable record of a run (docs/design.md §6), and reading it back."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from wdn_control import __version__
from wdn_control.errors import InputError
from wdn_control.model.problem import ThresholdSpace
from wdn_control.records.serialize import result_dict
from wdn_control.simulation.results import EvaluationResult, Trace

RUN_JSON = "run.json"
LOG = "evaluations.jsonl"
REQUIRED = ("network", "config_hash", "created_at", "mode", "acquisition", "seed", "currency",
            "scenarios", "evaluations", "best_seen", "baseline", "best", "savings")


def trace_dict(tr: Trace | None) -> dict[str, Any] | None:
    """A day's time series for the report (s, 0/1, m)."""
    if tr is None:
        return None
    return {
        "times_s": tr.times_s.astype(int).tolist(),
        "pumps": {p: tr.pump_on[:, i].astype(int).tolist() for i, p in enumerate(tr.pump_ids)},
        "pump_kw": {p: np.round(tr.pump_kw[:, i], 4).tolist() for i, p in enumerate(tr.pump_ids)},
        "sensors_m": {s: np.round(tr.sensor_pressure_m[:, i], 4).tolist()
                      for i, s in enumerate(tr.sensor_ids)},
        "tanks_m": {t: np.round(tr.tank_level_m[:, i], 4).tolist() for i, t in enumerate(tr.tank_ids)},
        "min_pressure_m": np.round(tr.min_pressure_m, 4).tolist(),
    }


def savings(baseline: float, best: float | None) -> dict[str, float] | None:
    """Saving of ``best`` against ``baseline`` (currency per day, per year of 365 days, %)."""
    if best is None or not np.isfinite(baseline):
        return None
    d = baseline - best
    return {"per_day": round(d, 4), "per_year": round(d * 365.0, 2),
            "percent": round(100.0 * d / baseline, 3) if baseline else None}


def build_run(*, network: str, config_hash: str, mode: str, acquisition: str, seed: int,
              currency: str, scenarios: list[dict[str, Any]], objective: str,
              best_seen: list[float | None],
              baseline: EvaluationResult, best: EvaluationResult | None,
              exported_inp_cost: float | None, space: ThresholdSpace,
              extra: dict[str, Any]) -> dict[str, Any]:
    """Assemble run.json's content."""
    base = result_dict(baseline, space)
    base["trace"] = trace_dict(baseline.per_scenario[0].run.trace)
    b = None
    if best is not None:
        b = result_dict(best, space)
        b["exported_inp_cost"] = exported_inp_cost
        b["trace"] = trace_dict(best.per_scenario[0].run.trace)
    return {
        "network": network, "config_hash": config_hash,
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "software": f"wdn-control {__version__}", "mode": mode, "acquisition": acquisition,
        "seed": seed, "currency": currency, "scenarios": scenarios, "objective": objective,
        "evaluations": len(best_seen), "best_seen": best_seen,
        "baseline": base, "best": b,
        "savings": savings(baseline.cost, best.cost if best is not None else None),
        **extra,
    }


def read_run(folder: str | Path) -> dict[str, Any]:
    """run.json of a run folder, checked.

    Raises
    ------
    InputError
        when the folder or its run.json is missing, not JSON, or lacks a key.
    """
    folder = Path(folder)
    p = folder / RUN_JSON
    if not folder.is_dir():
        raise InputError(f"{folder}: no such run folder")
    if not p.is_file():
        raise InputError(f"{p}: missing; is {folder} a run folder written by 'optimize'?")
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not valid JSON ({exc})") from None
    if not isinstance(d, dict):
        raise InputError(f"{p}: expected a JSON object")
    missing = [k for k in REQUIRED if k not in d]
    if missing:
        raise InputError(f"{p}: missing key(s) {', '.join(missing)}")
    return d
