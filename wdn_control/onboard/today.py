"""Today's control for 24 h, every node traced: what onboarding and diagnosis look at.

The run is the project's own :class:`~wdn_control.simulation.simulator.Simulator` on the
INP text that ``evaluate`` runs (24 h, whatever the file's duration), so what
onboarding sees is what the optimizer will be compared with.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import wntr

from wdn_control.formats.inpfile import write_inp
from wdn_control.model.config import Feasibility, SiteConfig
from wdn_control.model.inpcompat import read_network
from wdn_control.model.network import NetworkInfo, control_actions
from wdn_control.model.tariff import DAY_S, PriceBlock, Tariff
from wdn_control.simulation.results import DayRun
from wdn_control.simulation.simulator import Simulator

FLAT = Tariff((PriceBlock(0, DAY_S, 1.0),))  # 1 per kWh: the cost is the energy


def probe_config(info: NetworkInfo) -> SiteConfig:
    """A site with no controlled pumps and a flat tariff: runs today's control as it is."""
    return SiteConfig(path=info.path, name="onboarding", network=info.path, currency="kWh",
                      tariff=FLAT, feasibility=Feasibility(), pumps=())


@dataclass(frozen=True)
class TodayRun:
    """One 24-h day under today's control, with the pressure of every node traced.

    ``run.trace.sensor_ids`` are the junctions then the tanks; a tank's value is its
    level (m above its bottom).
    """

    run: DayRun

    @property
    def ok(self) -> bool:
        return self.run.completed

    def series(self, node: str) -> np.ndarray:
        """Pressure (junction, m) or level (tank, m) at every hydraulic step."""
        tr = self.run.trace
        return tr.sensor_pressure_m[:, tr.sensor_ids.index(node)]

    def hourly(self, node: str) -> np.ndarray:
        """The series resampled at 0, 1, ..., 24 h (step-wise: the state in force)."""
        tr = self.run.trace
        k = np.searchsorted(tr.times_s, np.arange(25) * 3600.0, side="right") - 1
        return self.series(node)[np.clip(k, 0, len(tr.times_s) - 1)]


def run_today(info: NetworkInfo, inp_path: Path | None = None) -> TodayRun:
    """Run today's control for 24 h on ``inp_path`` (default: the network's own file)."""
    net = replace(info, path=inp_path) if inp_path is not None else info
    nodes = tuple(info.junctions) + tuple(t.id for t in info.tanks)
    with Simulator(write_inp(probe_config(net), net), net, nodes) as sim:
        return TodayRun(sim.run(trace=True))


def run_without(info: NetworkInfo, pump: str) -> TodayRun:
    """Today's control with ``pump`` closed all day (its controls and rules removed)."""
    wn = read_network(info.path)
    for name, ctl in list(wn.controls()):
        if any(a.target()[0].name == pump for a in control_actions(ctl)):
            wn.remove_control(name)
    wn.get_link(pump).initial_status = wntr.network.LinkStatus.Closed
    with tempfile.TemporaryDirectory(prefix="wdn-onboard-") as tmp:
        path = Path(tmp) / "without.inp"
        wntr.network.write_inpfile(wn, str(path), units=info.flow_units)
        return run_today(info, path)
