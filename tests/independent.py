"""Independent checks for tests: WNTR's EpanetSimulator on an exported INP file."""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import numpy as np
import wntr

from wdn_control.model.config import Feasibility


def wntr_day(inp: Path) -> dict:
    """Run an INP with WNTR's EPANET simulator; return pressures, tank levels, pump status."""
    wn = wntr.network.WaterNetworkModel(str(inp))
    with tempfile.TemporaryDirectory() as tmp:
        res = wntr.sim.EpanetSimulator(wn).run_sim(file_prefix=str(Path(tmp) / "x"))
        report = (Path(tmp) / "x.rpt").read_text(errors="replace")
    dj = [j for j in wn.junction_name_list
          if any(d.base_value > 0 for d in wn.get_node(j).demand_timeseries_list)]
    levels = {t: res.node["head"][t] - wn.get_node(t).elevation for t in wn.tank_name_list}
    limits = {t: (wn.get_node(t).min_level, wn.get_node(t).max_level) for t in wn.tank_name_list}
    return {"p": res.node["pressure"][dj], "levels": levels, "limits": limits,
            "status": res.link["status"][wn.pump_name_list], "warnings": report_warnings(report)}


# EPANET's report words for its warning codes (code 4 names the pump)
_WARNING_WORDS = (("unbalanced", 1), ("unstable", 2), ("disconnected", 3), ("Pump", 4),
                  ("Valve", 5), ("Negative pressures", 6))


def report_warnings(report: str) -> list[tuple[int, int]]:
    """``(time_s, code)`` of every ``WARNING: ... at H:MM:SS hrs.`` line of a report."""
    out = []
    for m in re.finditer(r"WARNING: (.*?) at (\d+):(\d\d):(\d\d) hrs", report):
        code = next((c for w, c in _WARNING_WORDS if w in m.group(1)), 0)
        h, mi, sec = (int(g) for g in m.group(2, 3, 4))
        out.append((h * 3600 + mi * 60 + sec, code))
    return out


def wntr_feasible(cand: dict, base: dict, s: Feasibility) -> bool:
    """The verdict of docs/design.md §2 computed from WNTR results at report steps."""
    window = 60.0 * s.warning_window_minutes if s.calibrate else -1.0
    for t, code in cand["warnings"]:  # today's own warnings (same code, near) are tolerated
        if not any(c == code and abs(t - b) <= window for b, c in base["warnings"]):
            return False
    base_min = base["p"].min()
    floor = np.where(base_min >= s.service_pressure_m, s.service_pressure_m,
                     base_min - s.pressure_allowance_m)
    if (cand["p"].min().values < floor - 1e-3).any():
        return False
    for t, lv in cand["levels"].items():
        lo, _ = cand["limits"][t]
        b = base["levels"][t]
        floor = lo + s.tank_margin_m(t)
        if b.min() < floor + 1e-3:  # today's control reaches it: held to today's lowest
            if lv.min() < b.min() - 1e-3:
                return False
        elif lv.min() < floor + 1e-3:
            return False
        need = min(b.iloc[0], b.iloc[-1]) - s.tank_tolerance_m(t)
        if lv.iloc[-1] < need - 1e-3:
            return False
    if s.max_starts_per_day is not None:
        st = cand["status"].astype(float).values > 0.5
        starts = (st[1:] & ~st[:-1]).sum(axis=0)
        if (starts > s.max_starts_per_day).any():
            return False
    return True
