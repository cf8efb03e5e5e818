"""Run 24-h hydraulics on an EPANET project opened once, and integrate the energy bill.

Cost is integrated over EPANET's actual hydraulic steps (DESIGN §5): after each
solution at time ``t`` the pump power that EPANET reports (``EN_ENERGY``, kW) is held
for the step ``dt`` that ``EN_nextH`` returns and priced with the price pattern in
force at ``t`` (EPANET cuts steps at pattern boundaries, so no step straddles a price
change). This is exactly what EPANET 2.3 adds up for its energy report. The demand
charge is the charge per kW times the peak of the summed pump power, as EPANET does.
"""

from __future__ import annotations

import re
import shutil
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from wntr.epanet.util import FlowUnits, HydParam, to_si

from wdn_control.inpfile import TARIFF_PATTERN, InpText
from wdn_control.network import NetworkInfo
from wdn_control.simulation import engine
from wdn_control.simulation.results import DayRun, PumpStats, SimMessage, TankStats, Trace


class Simulator:
    """One INP opened in EPANET once per process, re-run for every evaluation.

    Parameters
    ----------
    inp : the INP text (and rule slots) to run.
    info : the network description (ids, units).
    sensors : junction ids whose pressure is traced.
    """

    def __init__(self, inp: InpText, info: NetworkInfo, sensors: Sequence[str] = ()) -> None:
        self.info = info
        self.slots = inp.slots
        self._dir = tempfile.mkdtemp(prefix="wdn-sim-")
        path = Path(self._dir) / "model.inp"
        path.write_text(inp.text)
        self.p = engine.Project(path)
        p = self.p
        fu = FlowUnits[info.flow_units]
        self._pf = float(to_si(fu, 1.0, HydParam.Pressure))  # INP pressure unit -> m
        self._hf = float(to_si(fu, 1.0, HydParam.Length))  # INP length unit -> m
        self.n_nodes, self.n_links = p.count(engine.NODECOUNT), p.count(engine.LINKCOUNT)
        self.pump_ids = tuple(x.id for x in info.pumps)
        self.pump_idx = np.array([p.link_index(x) - 1 for x in self.pump_ids], dtype=int)
        self.tank_ids = tuple(t.id for t in info.tanks)
        self.tank_idx = np.array([p.node_index(t) - 1 for t in self.tank_ids], dtype=int)
        self.tank_elev = np.array([p.node_value(i + 1, engine.ELEVATION) for i in self.tank_idx])
        self.tank_min = np.array([p.node_value(i + 1, engine.MINLEVEL) for i in self.tank_idx]) * self._hf
        self.tank_max = np.array([p.node_value(i + 1, engine.MAXLEVEL) for i in self.tank_idx]) * self._hf
        self.junctions = info.demand_junctions
        self.junc_idx = np.array([p.node_index(j) - 1 for j in self.junctions], dtype=int)
        self.sensor_ids = tuple(sensors)
        self.sensor_idx = np.array([p.node_index(s) - 1 for s in self.sensor_ids], dtype=int)
        self.rule_index = {p.rule_id(k): k for k in range(1, p.count(engine.RULECOUNT) + 1)}
        self._slot_rules = np.array([self.rule_index[s.rule_id] for s in self.slots], dtype=int)
        self.pstep = p.time_param(engine.PATTERNSTEP)
        self.pstart = p.time_param(engine.PATTERNSTART)
        self.prices = p.pattern_values(p.pattern_index(TARIFF_PATTERN))
        self.demand_charge = _demand_charge(inp.text)
        self.patterns = {p.pattern_id(k): k for k in range(1, p.count(engine.PATCOUNT) + 1)}
        self._original = {pid: p.pattern_values(k) for pid, k in self.patterns.items()}
        self._current_patterns: frozenset[str] = frozenset()
        self._buf_nodes = np.empty(self.n_nodes)
        self._buf_head = np.empty(self.n_nodes)
        self._buf_e = np.empty(self.n_links)
        self._buf_s = np.empty(self.n_links)
        p.open_hydraulics()

    def close(self) -> None:
        self.p.close()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> "Simulator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- inputs -----------------------------------------------------------------------
    def set_premises(self, values_inp_units: Sequence[float]) -> None:
        """Threshold values in the INP's pressure unit, one per rule slot."""
        for k, slot, v in zip(self._slot_rules, self.slots, values_inp_units):
            self.p.set_premise_value(int(k), slot.premise, float(v))

    def set_patterns(self, patterns: Mapping[str, Sequence[float]] | None) -> None:
        """Demand multipliers for a scenario; patterns not named return to the INP's."""
        patterns = patterns or {}
        for pid in self._current_patterns - set(patterns):
            self.p.set_pattern(self.patterns[pid], self._original[pid])
        for pid, mult in patterns.items():
            self.p.set_pattern(self.patterns[pid], np.asarray(mult, dtype=float))
        self._current_patterns = frozenset(patterns)

    # -- the run ----------------------------------------------------------------------
    def run(self, trace: bool = False) -> DayRun:
        """Run the day. EPANET errors become a failed :class:`DayRun`, never an exception."""
        t0 = time.perf_counter()
        p = self.p
        n_p, n_j = len(self.pump_idx), len(self.junc_idx)
        jmin = np.full(n_j, np.inf)
        jmin_t = np.zeros(n_j, dtype=np.int64)
        kwh = np.zeros(n_p)
        cost = np.zeros(n_p)
        on_s = np.zeros(n_p)
        peak_pump = np.zeros(n_p)
        starts = np.zeros(n_p, dtype=int)
        prev_on: np.ndarray | None = None
        peak_total = 0.0
        warnings: list[SimMessage] = []
        rows_t, rows_on, rows_kw, rows_sens, rows_tank, rows_min = [], [], [], [], [], []
        tank_first = tank_last = None
        tmin = np.full(len(self.tank_idx), np.inf)
        tmax = np.full(len(self.tank_idx), -np.inf)
        t = 0
        steps = 0
        try:
            p.init_hydraulics()
            while True:
                t, code = p.run_hydraulics()
                if code:
                    warnings.append(SimMessage(t, code, engine.WARNINGS.get(code, engine.error_text(code))))
                p.node_values(engine.PRESSURE, self._buf_nodes)
                p.node_values(engine.HEAD, self._buf_head)
                p.link_values(engine.ENERGY, self._buf_e)
                p.link_values(engine.STATUS, self._buf_s)
                pj = self._buf_nodes[self.junc_idx] * self._pf
                lower = pj < jmin
                jmin = np.where(lower, pj, jmin)
                jmin_t = np.where(lower, t, jmin_t)
                levels = (self._buf_head[self.tank_idx] - self.tank_elev) * self._hf
                if tank_first is None:
                    tank_first = levels
                tank_last = levels
                tmin = np.minimum(tmin, levels)
                tmax = np.maximum(tmax, levels)
                kw = self._buf_e[self.pump_idx]
                on = self._buf_s[self.pump_idx] > 0.5
                if prev_on is not None:
                    starts += on & ~prev_on
                prev_on = on
                dt, code = p.next_hydraulics()
                if code:
                    warnings.append(SimMessage(t, code, engine.WARNINGS.get(code, engine.error_text(code))))
                steps += 1
                if trace:
                    rows_t.append(t)
                    rows_on.append(on)
                    rows_kw.append(kw.copy())
                    rows_sens.append(self._buf_nodes[self.sensor_idx] * self._pf)
                    rows_tank.append(levels)
                    rows_min.append(pj.min() if n_j else np.nan)
                if dt <= 0:
                    break
                price = self.prices[((t + self.pstart) // self.pstep) % len(self.prices)]
                e = kw * (dt / 3600.0)
                kwh += e
                cost += e * price
                on_s += on * dt
                peak_pump = np.maximum(peak_pump, kw)
                peak_total = max(peak_total, float(kw.sum()))
        except engine.EpanetError as exc:
            err = SimMessage(int(t), exc.code, str(exc))
            self._reset_hydraulics()
            return self._failed(err, tuple(warnings), time.perf_counter() - t0)
        k = int(np.argmin(jmin)) if n_j else 0
        tr = None
        if trace:
            tr = Trace(np.array(rows_t), self.pump_ids, np.array(rows_on), np.array(rows_kw),
                       self.sensor_ids, np.array(rows_sens).reshape(len(rows_t), -1),
                       self.tank_ids, np.array(rows_tank).reshape(len(rows_t), -1),
                       np.array(rows_min))
        pumps = tuple(PumpStats(pid, float(kwh[i]), float(cost[i]), int(starts[i]),
                                float(on_s[i] / 3600.0), float(peak_pump[i]))
                      for i, pid in enumerate(self.pump_ids))
        tanks = tuple(TankStats(tid, float(tank_first[i]), float(tank_last[i]), float(tmin[i]),
                                float(tmax[i]), float(self.tank_min[i]), float(self.tank_max[i]))
                      for i, tid in enumerate(self.tank_ids)) if tank_first is not None else ()
        return DayRun(
            completed=True, error=None, warnings=tuple(warnings),
            energy_cost=float(cost.sum()), demand_cost=float(self.demand_charge * peak_total),
            pumps=pumps, tanks=tanks,
            min_pressure_m=float(jmin[k]) if n_j else float("nan"),
            min_pressure_node=self.junctions[k] if n_j else "",
            min_pressure_time_s=int(jmin_t[k]) if n_j else 0,
            junction_min_m=jmin, junction_min_time_s=jmin_t, n_steps=steps,
            wall_s=time.perf_counter() - t0, trace=tr)

    def _reset_hydraulics(self) -> None:
        try:
            engine._LIB.EN_closeH(self.p._h)
            self.p._hyd_open = False
            self.p.open_hydraulics()
        except engine.EpanetError:  # pragma: no cover - the next run reports it
            pass

    def _failed(self, err: SimMessage, warnings: tuple[SimMessage, ...], wall: float) -> DayRun:
        nan = float("nan")
        return DayRun(False, err, warnings, nan, nan, (), (), nan, "", 0,
                      np.array([]), np.array([]), 0, wall, None)


def _demand_charge(text: str) -> float:
    """DEMAND CHARGE from an INP's [ENERGY] section (currency per kW)."""
    m = re.search(r"^\s*DEMAND\s+CHARGE\s+([-+0-9.eE]+)", text, flags=re.I | re.M)
    return float(m.group(1)) if m else 0.0


def raw_hydraulics(sim: Simulator) -> int:
    """The floor: run the day's hydraulics with no reads at all. Returns the step count."""
    p = sim.p
    p.init_hydraulics()
    n = 0
    while True:
        p.run_hydraulics()
        dt, _ = p.next_hydraulics()
        n += 1
        if dt <= 0:
            return n

