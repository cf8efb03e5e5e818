"""Results as plain JSON-ready data, in the shapes of ``run.json`` (docs/design.md §6)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from wdn_control.simulation.results import (
    EvaluationResult,
    Limits,
    ScenarioResult,
    Violation,
)


def hhmm(s: int) -> str:
    """Seconds after midnight -> ``HH:MM`` (24:00 allowed)."""
    h, r = divmod(int(s), 3600)
    return f"{h:02d}:{r // 60:02d}"


def run_clock(s: int) -> str:
    """A time into a run: ``HH:MM`` on its first day, ``day N HH:MM`` after it."""
    d, r = divmod(int(s), 86400)
    return hhmm(r) if not d else f"day {d + 1} {hhmm(r)}"


def _num(v: float) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else round(float(v), 6)


def violation_dict(v: Violation) -> dict[str, Any]:
    return {"check": v.check, "subject": v.subject, "value": _num(v.value),
            "limit": _num(v.limit), "margin": _num(v.margin), "unit": v.unit,
            "time": hhmm(v.time_s) if v.time_s is not None else None, "count": v.count,
            "message": v.message}


def limits_dict(lim: Limits) -> dict[str, Any]:
    """The limits a scenario was checked against: floors summarised, tanks in full (m)."""
    f = lim.pressure_floor_m
    k = int(np.argmin(f)) if f.size else None
    svc = lim.settings.service_pressure_m
    return {
        "calibrated": lim.calibrated, "service_pressure_m": _num(svc),
        "junctions_below_service": int(np.sum(f < svc - 1e-9)),
        "lowest_floor": ({"value_m": _num(f[k]), "node": lim.junctions[k]} if k is not None else None),
        "tanks": [{"tank": t, "min_floor_m": _num(v), "held_to_today": t in lim.tank_min_held,
                   "end_floor_m": _num(lim.tank_end_floor_m.get(t))}
                  for t, v in lim.tank_min_floor_m.items()],
        "tolerated_warnings": [{"time": hhmm(w.time_s), "code": w.code} for w in lim.tolerated],
        "warning_window_minutes": _num(lim.window_s / 60.0),
    }


def storage_dict(s: ScenarioResult) -> list[dict[str, Any]] | None:
    """Per tank: the volume it ended above its start (m³), the price of a m³ and how it
    was found, and the signed value (currency; > 0 adds to the cost)."""
    if s.storage is None or not s.run.completed:
        return None
    price = {t.tank: t for t in s.storage.tanks}
    out = []
    for tank, dv, value in s.storage.changes(s.run):
        tp = price.get(tank)
        out.append({"tank": tank, "volume_change_m3": _num(dv), "value": _num(value),
                    "value_per_m3": _num(tp.value_per_m3) if tp else 0.0,
                    "kwh_per_m3": _num(tp.kwh_per_m3) if tp else None,
                    "price_per_kwh": _num(tp.price_per_kwh) if tp else None,
                    "pumps": list(tp.pumps) if tp else [], "how": tp.how if tp else "not priced"})
    return out


def scenario_dict(s: ScenarioResult) -> dict[str, Any]:
    r = s.run
    return {
        "name": s.scenario, "weight": _num(s.weight), "cost": _num(s.cost),
        "feasible": s.feasible, "violations": [violation_dict(v) for v in s.violations],
        # what EPANET's energy report says (energy + demand charge), and the signed value
        # of the stored water: cost = energy_cost + storage_value
        "energy_cost": _num(s.energy_cost), "storage_value": _num(s.storage_value),
        "demand_charge": _num(r.demand_cost),
        "energy_kwh": _num(r.energy_kwh),
        "min_pressure": ({"value_m": _num(r.min_pressure_m), "node": r.min_pressure_node,
                          "time": hhmm(r.min_pressure_time_s)} if r.completed else None),
        "pumps": [{"pump": p.pump, "energy_kwh": _num(p.energy_kwh), "cost": _num(p.cost),
                   "starts": p.starts, "hours_on": _num(p.hours_on), "peak_kw": _num(p.peak_kw),
                   "volume_m3": _num(p.volume_m3)}
                  for p in r.pumps],
        "tanks": [{"tank": t.tank, "start_m": _num(t.start_m), "end_m": _num(t.end_m),
                   "min_m": _num(t.min_m), "max_m": _num(t.max_m),
                   "min_limit_m": _num(t.min_limit_m), "max_limit_m": _num(t.max_limit_m),
                   "start_volume_m3": _num(t.start_volume_m3), "end_volume_m3": _num(t.end_volume_m3)}
                  for t in r.tanks],
        "storage": storage_dict(s),
        "warnings": [{"time": hhmm(w.time_s), "code": w.code, "text": w.text} for w in r.warnings],
        "error": ({"time": hhmm(r.error.time_s), "code": r.error.code, "text": r.error.text}
                  if r.error else None),
        "limits": limits_dict(s.limits) if s.limits is not None else None,
    }



def result_dict(res: EvaluationResult) -> dict[str, Any]:
    """``baseline`` / ``best`` entry of run.json, without thresholds and trace."""
    e = res.energy_cost
    d: dict[str, Any] = {
        "label": res.label, "cost": _num(res.cost), "energy_cost": _num(e),
        "storage_value": _num(res.cost - e) if res.completed else None, "feasible": res.feasible,
        "energy_kwh": _num(res.energy_kwh) if res.completed else None,
        "objective": res.objective,
        "per_scenario": [scenario_dict(s) for s in res.per_scenario],
    }
    return d
