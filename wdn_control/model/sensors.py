"""Candidate sensors and threshold grids, from what each node sees under today's control."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import wntr

from wdn_control.model.network import NetworkInfo


@dataclass(frozen=True)
class SensorSuggestion:
    """A candidate sensor of a pump with the pressure range it sees and a grid proposal (m)."""

    pump: str
    sensor: str
    why: str
    p_min_m: float
    p_max_m: float
    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    note: str


def _grid(lo: float, hi: float, step: float) -> tuple[float, float, float]:
    lo = np.floor(max(lo, 0.0) / step) * step
    hi = np.ceil(hi / step) * step
    return (round(float(lo), 3), round(float(max(hi, lo + step)), 3), step)


def suggest(wn: wntr.network.WaterNetworkModel, info: NetworkInfo) -> list[SensorSuggestion]:
    """One day under the current control (WNTR's EPANET simulator) -> suggestions per pump.

    Candidates are each pump's discharge node and the junctions next to tanks (their
    pressure follows the tank level, so a threshold there means "tank low"/"tank high").
    """
    wn.options.time.duration = 86400
    with tempfile.TemporaryDirectory(prefix="wdn-info-") as tmp:
        res = wntr.sim.EpanetSimulator(wn).run_sim(file_prefix=str(Path(tmp) / "info"))
    pres = res.node["pressure"]
    beside_tank: dict[str, str] = {}
    for t in info.tanks:
        for link in wn.get_links_for_node(t.id):
            lk = wn.get_link(link)
            other = lk.end_node_name if lk.start_node_name == t.id else lk.start_node_name
            if other in info.junctions:
                beside_tank.setdefault(other, t.id)
    out = []
    for p in info.pumps:
        cands = [(p.discharge, "discharge node")] if p.discharge in info.junctions else []
        cands += [(j, f"beside tank {t}") for j, t in beside_tank.items()]
        for node, why in cands:
            s = pres[node]
            lo, hi = float(s.min()), float(s.max())
            span = max(hi - lo, 0.5)
            step = 0.5 if span > 10 else 0.1
            note = ("swings as the pump switches: thresholds here chatter"
                    if why == "discharge node" and span > 10 else "")
            out.append(SensorSuggestion(
                p.id, node, why, lo, hi, _grid(lo - 0.5 * span, lo + 0.5 * span, step),
                _grid(lo + 0.3 * span, hi + 0.3 * span, step), note))
    return out
