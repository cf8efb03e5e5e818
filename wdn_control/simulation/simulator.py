"""Run 24-h hydraulics (or several days: the INP's duration) on an EPANET project opened
once, and integrate the energy bill.

Threshold control runs as EPANET simple controls (formats/rules.py): their levels are set
in memory for every candidate, and where a control belongs to a period, the run gives it
its threshold while the clock is in that period and a level it can never reach outside
it, cutting the hydraulic step at every period edge (``EN_setcontrol``, and
``EN_HYDSTEP`` for that one step). EPANET 2.3.5's ``EN_setcontrolenabled`` does not
reach controls on junctions (its pressure switch ignores the flag: measured), so levels
are used. The switching is EPANET's own: exact to the second on a tank level, at every
hydraulic solution on a pressure.

Cost is integrated over EPANET's actual hydraulic steps (docs/design.md §5): after each
solution at time ``t`` the pump power that EPANET reports (``EN_ENERGY``, kW) is held
for the step ``dt`` that ``EN_nextH`` returns and priced with the price pattern in
force at ``t`` (EPANET cuts steps at pattern boundaries, so no step straddles a price
change). This is exactly what EPANET 2.3 adds up for its energy report. The demand
charge is the charge per kW times the peak of the summed pump power, as EPANET does.
"""

from __future__ import annotations

import bisect
import ctypes
import os
import re
import shutil
import tempfile
import time
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from wdn_control import epanet
from wdn_control.formats.inpfile import TARIFF_PATTERN, InpText
from wdn_control.model.network import NetworkInfo
from wdn_control.model.tariff import DAY_S
from wdn_control.model.units import inp_units
from wdn_control.simulation.results import (
    DayRun,
    PumpStats,
    SimMessage,
    TankStats,
    Trace,
)

# A candidate's day may take this many times the hydraulic steps of the control it is
# compared with (today's) on the same day before it is stopped as too slow; measured in
# docs/benchmarks.md ("Evaluator speed").
STEP_LIMIT = 20

TEMP_ROOT: str | None = None
"""Where simulators put their INP copies; None: the system's temp folder. A process pool
sets it in its workers to a folder the parent removes (a killed worker leaves nothing)."""
TEMP_PREFIX = "wdn-sim-"


def temp_dir() -> str:
    """A new ``wdn-sim-<pid>-*`` folder (the pid lets :func:`sweep_stale_temp` tell a
    killed process's folder from a live one's)."""
    return tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-", dir=TEMP_ROOT)


def _remove_own(folder: str, pid: int) -> None:
    """Remove ``folder`` if this is the process that made it (a forked child exiting
    normally runs its parent's exit hooks too)."""
    if os.getpid() == pid:
        shutil.rmtree(folder, ignore_errors=True)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (one of another user counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale_temp(root: str | None = None) -> int:
    """Remove this user's ``wdn-sim-<pid>-*`` folders whose process is gone (killed
    before it could clean up). Returns how many were removed."""
    base = Path(root or tempfile.gettempdir())
    n = 0
    try:
        entries = list(base.glob(f"{TEMP_PREFIX}*"))
    except OSError:
        return 0
    for d in entries:
        pid = d.name[len(TEMP_PREFIX):].split("-", 1)[0]
        try:
            if not pid.isdigit() or not d.is_dir() or d.stat().st_uid != os.getuid() or pid_alive(int(pid)):
                continue
        except OSError:
            continue
        shutil.rmtree(d, ignore_errors=True)
        n += 1
    return n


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
        self.last_steps = 0  # hydraulic steps of the last run, also of one stopped early
        self._dir = temp_dir()
        # removed by close(), else when this object goes or at the interpreter's exit
        self._remove = weakref.finalize(self, _remove_own, self._dir, os.getpid())
        path = Path(self._dir) / "model.inp"
        path.write_text(inp.text)
        self.p = epanet.Project(path)
        p = self.p
        u = inp_units(info.flow_units)
        self._pf, self._hf = u.pressure_m, u.length_m  # INP pressure, length unit -> m
        self._qf, self._vf = u.flow_m3s, u.volume_m3  # INP flow -> m³/s, volume -> m³
        self.n_nodes, self.n_links = p.count(epanet.NODECOUNT), p.count(epanet.LINKCOUNT)
        self.pump_ids = tuple(x.id for x in info.pumps)
        self.pump_idx = np.array([p.link_index(x) - 1 for x in self.pump_ids], dtype=int)
        self.tank_ids = tuple(t.id for t in info.tanks)
        self.tank_idx = np.array([p.node_index(t) - 1 for t in self.tank_ids], dtype=int)
        self.tank_elev = np.array([p.node_value(i + 1, epanet.ELEVATION) for i in self.tank_idx])
        self.tank_min = np.array([p.node_value(i + 1, epanet.MINLEVEL) for i in self.tank_idx]) * self._hf
        self.tank_max = np.array([p.node_value(i + 1, epanet.MAXLEVEL) for i in self.tank_idx]) * self._hf
        self.junctions = info.demand_junctions
        self.junc_idx = np.array([p.node_index(j) - 1 for j in self.junctions], dtype=int)
        self._jcols = np.arange(len(self.junc_idx))
        self.sensor_ids = tuple(sensors)
        self.sensor_idx = np.array([p.node_index(s) - 1 for s in self.sensor_ids], dtype=int)
        # a tank sensor reads its level: column of the tank in the level matrix, or -1
        self._sensor_tank = np.array([self.tank_ids.index(s) if s in self.tank_ids else -1
                                      for s in self.sensor_ids], dtype=int)
        self._link_index: dict[str, tuple[int, bool, float]] = {}  # id -> index, pump?, speed
        self._run_speed = {x.id: x.run_speed for x in info.pumps}  # 1 but for a speed pattern's
        # per slot: the control's (type, link, setting, node), which EN_setcontrol repeats
        read = [p.control(s.control) for s in self.slots]
        self._controls = [c[:4] for c in read]
        self.duration = p.time_param(epanet.DURATION)
        self.days = max(1, -(-self.duration // DAY_S))  # a run of several days reports its mean day
        self.hstep = p.time_param(epanet.HYDSTEP)
        self.start_clock = p.time_param(epanet.STARTTIME)
        self._gates = _Gates(self.slots, self._controls)
        self._gates.levels = [c[4] for c in read]  # the file's own, until set_thresholds
        self.pstep = p.time_param(epanet.PATTERNSTEP)
        self.pstart = p.time_param(epanet.PATTERNSTART)
        self.prices = p.pattern_values(p.pattern_index(TARIFF_PATTERN))
        self.demand_charge = _demand_charge(inp.text)
        self.patterns = {p.pattern_id(k): k for k in range(1, p.count(epanet.PATCOUNT) + 1)}
        self._original = {pid: p.pattern_values(k) for pid, k in self.patterns.items()}
        self._current_patterns: frozenset[str] = frozenset()
        p.open_hydraulics()
        # tank levels are head - elevation, which EPANET's pressure is times one constant
        # (in US-unit files psi per foot: WNTR's psi -> m factor is off by 0.03 %); the
        # constant is read from a solution, so levels come from the pressures already read
        self._lvl_per_p = self._level_per_pressure()
        self._rows(256)

    def close(self) -> None:
        self.p.close()
        self._remove()

    def __enter__(self) -> "Simulator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- inputs -----------------------------------------------------------------------
    def set_thresholds(self, values_inp_units: Sequence[float]) -> None:
        """Threshold values in the INP's units (pressure, or a tank's level), one per
        coordinate of the decision vector; every control of a coordinate gets its value
        (a control of a period when the run enters that period)."""
        levels = [float(values_inp_units[s.coordinate]) for s in self.slots]
        for slot, ctl, v in zip(self.slots, self._controls, levels):
            if slot.period is None:
                self.p.set_control(slot.control, *ctl, v)
        self._gates.levels = levels

    def set_initial_status(self, status: Mapping[str, bool]) -> None:
        """Links' status at 00:00 (True: open), in memory; EPANET resets to it every run.

        A pump closed in the INP has speed setting 0, and ``EN_INITSTATUS`` alone would
        open it at speed 0 (it runs, drawing no power): an opened pump gets its INP speed,
        or its run speed (1 but for a speed pattern's, as
        :func:`~wdn_control.formats.inpfile.write_inp` writes it), and a closed one
        setting 0 (a run never depends on the one before).
        """
        for lid, on in status.items():
            if lid not in self._link_index:
                k = self.p.link_index(lid)
                pump = self.p.link_type(k) == epanet.PUMP
                speed = self.p.link_value(k, epanet.INITSETTING) if pump else 0.0
                run = self._run_speed.get(lid, 1.0)
                self._link_index[lid] = (k, pump, speed if speed > 0 else run)
            k, pump, speed = self._link_index[lid]
            self.p.set_link_value(k, epanet.INITSTATUS, 1.0 if on else 0.0)
            if pump:  # a closed pump's setting is 0, as EPANET reads one from an INP: a
                # control that opens it compares settings, and would see 1 as open already
                self.p.set_link_value(k, epanet.INITSETTING, speed if on else 0.0)

    def set_patterns(self, patterns: Mapping[str, Sequence[float]] | None) -> None:
        """Demand multipliers for a scenario; patterns not named return to the INP's."""
        patterns = patterns or {}
        for pid in self._current_patterns - set(patterns):
            self.p.set_pattern(self.patterns[pid], self._original[pid])
        for pid, mult in patterns.items():
            self.p.set_pattern(self.patterns[pid], np.asarray(mult, dtype=float))
        self._current_patterns = frozenset(patterns)

    # -- the run ----------------------------------------------------------------------
    def _level_per_pressure(self) -> float | None:
        """Head above elevation per unit of EPANET's pressure (INP units), read from the
        first solution; None where no node has a pressure to read it from (heads are
        then read at every step)."""
        p = self.p
        try:
            p.init_hydraulics()
            p.run_hydraulics()
        except epanet.EpanetError:
            return None
        P = np.empty(self.n_nodes)
        H = np.empty(self.n_nodes)
        epanet._LIB.EN_getnodevalues(p._h, epanet.PRESSURE, P.ctypes.data)
        epanet._LIB.EN_getnodevalues(p._h, epanet.HEAD, H.ctypes.data)
        el = np.array([p.node_value(i + 1, epanet.ELEVATION) for i in range(self.n_nodes)])
        ok = np.abs(P) > 1e-3
        return float(np.median((H[ok] - el[ok]) / P[ok])) if ok.any() else None

    def _rows(self, n: int) -> None:
        """(Re)allocate the per-step buffers EPANET writes into, ``n`` steps long."""
        self._P = np.empty((n, self.n_nodes))  # EN_PRESSURE of every node
        self._E = np.empty((n, self.n_links))  # EN_ENERGY of every link (kW; 0 when off)
        self._Q = np.empty((n, self.n_links))  # EN_FLOW of every link (INP flow unit)
        self._V = np.empty((n, self.n_nodes))  # EN_TANKVOLUME (INP volume unit; 0 off tanks)
        self._H = np.empty((n, self.n_nodes)) if self._lvl_per_p is None else None
        self._cap = n

    def run(self, trace: bool = False, max_steps: int | None = None,
            slow_reason: str = "") -> DayRun:
        """Run the day. EPANET errors become a failed :class:`DayRun`, never an exception.

        The loop only calls EPANET: each step's pressures and pump powers are written by
        ``EN_getnodevalues`` / ``EN_getlinkvalues`` straight into a row of a preallocated
        array; every statistic is computed afterwards, vectorised.

        Parameters
        ----------
        trace : keep every step's values.
        max_steps : stop a run that needs more hydraulic steps (a control that chatters):
            a failed day, ``simulation too slow: N steps`` followed by ``slow_reason``
            (its failure time says how far it got).
        """
        t0 = time.perf_counter()
        p = self.p
        lib, h = epanet._LIB, p._h
        t_c, dt_c = ctypes.c_long(), ctypes.c_long()
        times: list[int] = []
        steps_s: list[int] = []
        warnings: list[SimMessage] = []
        t = 0
        by_t, by_dt = ctypes.byref(t_c), ctypes.byref(dt_c)
        get_n, get_l, run_h, next_h = (lib.EN_getnodevalues, lib.EN_getlinkvalues,
                                       lib.EN_runH, lib.EN_nextH)
        PRESSURE, ENERGY, HEAD = epanet.PRESSURE, epanet.ENERGY, epanet.HEAD
        FLOW, VOLUME = epanet.FLOW, epanet.TANKVOLUME
        gates = self._gates
        gated = gates.active
        edge = -1  # the next period edge (s from the start), where the enabled set changes
        now = 0  # the time of the solution about to be computed
        hstep = self.hstep
        limit = max_steps if max_steps else -1
        try:
            p.init_hydraulics()
            k = 0
            rp, re_, rh = self._P.ctypes.data, self._E.ctypes.data, 0
            rq, rv = self._Q.ctypes.data, self._V.ctypes.data
            sp, se = self._P.strides[0], self._E.strides[0]
            if self._H is not None:
                rh = self._H.ctypes.data
            cap = self._cap
            while True:
                if gated and now >= edge:  # the step about to be solved starts a period
                    edge = gates.apply(p, now + self.start_clock, start=not k) - self.start_clock
                code = run_h(h, by_t)
                t = t_c.value
                if code:
                    p._check(code)
                    warnings.append(SimMessage(t, code, epanet.WARNINGS.get(code, epanet.error_text(code))))
                if k == cap:
                    self._grow()
                    cap = self._cap
                    rp, re_ = self._P.ctypes.data, self._E.ctypes.data
                    rq, rv = self._Q.ctypes.data, self._V.ctypes.data
                    if self._H is not None:
                        rh = self._H.ctypes.data
                get_n(h, PRESSURE, rp + k * sp)
                get_l(h, ENERGY, re_ + k * se)
                if trace:  # flows and volumes price stored water: today's traced runs
                    get_l(h, FLOW, rq + k * se)
                    get_n(h, VOLUME, rv + k * sp)
                elif not k:  # untraced, the volumes at the start and the end do
                    get_n(h, VOLUME, rv + k * sp)
                if rh:
                    get_n(h, HEAD, rh + k * sp)
                cut = gated and 0 < edge - t < hstep
                if cut:  # end this step at the period edge
                    p.set_time_param(epanet.HYDSTEP, edge - t)
                code = next_h(h, by_dt)
                if cut:
                    p.set_time_param(epanet.HYDSTEP, hstep)
                if code:
                    p._check(code)
                    warnings.append(SimMessage(t, code, epanet.WARNINGS.get(code, epanet.error_text(code))))
                times.append(t)
                steps_s.append(dt_c.value)
                k += 1
                if dt_c.value <= 0:
                    break
                now = t + dt_c.value
                if k == limit:
                    self.last_steps = k
                    err = SimMessage(int(t), 0, f"simulation too slow: {k} steps{slow_reason}")
                    return self._failed(err, tuple(warnings), time.perf_counter() - t0)
        except epanet.EpanetError as exc:
            self.last_steps = k
            err = SimMessage(int(t), exc.code, str(exc))
            self._reset_hydraulics()
            return self._failed(err, tuple(warnings), time.perf_counter() - t0)
        self.last_steps = k
        if not trace and k > 1:  # the state at the end is still EPANET's
            get_n(h, VOLUME, rv + (k - 1) * sp)
        if t < self.duration:
            # EPANET halts a run it cannot balance ("UNBALANCED STOP"): a failed day.
            why = warnings[-1].text if warnings else "stopped early"
            err = SimMessage(int(t), warnings[-1].code if warnings else 0,
                             f"EPANET stopped the run: {why}")
            return self._failed(err, tuple(warnings), time.perf_counter() - t0)
        return self._summarise(k, np.array(times), np.array(steps_s, dtype=float), warnings,
                               trace, t0)

    def _grow(self) -> None:
        old = (self._P, self._E, self._H, self._Q, self._V)
        n = self._cap
        self._rows(2 * n)
        self._P[:n], self._E[:n], self._Q[:n], self._V[:n] = old[0], old[1], old[3], old[4]
        if self._H is not None:
            self._H[:n] = old[2]

    def _summarise(self, n: int, times: np.ndarray, dts: np.ndarray, warnings: list[SimMessage],
                   trace: bool, t0: float) -> DayRun:
        P = self._P[:n]
        kw = self._E[:n][:, self.pump_idx]
        on = kw > 0.0  # an open pump draws power; a closed one (or one at shut-off head) none
        pj = P[:, self.junc_idx] * self._pf
        if self._H is None:
            levels = P[:, self.tank_idx] * (self._lvl_per_p * self._hf)
        else:
            levels = (self._H[:n][:, self.tank_idx] - self.tank_elev) * self._hf
        volumes = self._V[:n][:, self.tank_idx] * self._vf  # untraced: rows 0 and -1 only
        # a pump's flow is positive while it runs; a closed one reports ~0 (read when traced)
        flow = np.maximum(self._Q[:n][:, self.pump_idx], 0.0) * self._qf if trace else None
        rows = slice(None) if trace else slice(0, 1)  # untraced, the start is what is used
        sens = P[rows, self.sensor_idx] * self._pf
        is_tank = self._sensor_tank >= 0
        if is_tank.any():
            sens[:, is_tank] = levels[rows, self._sensor_tank[is_tank]]
        # the loop ends on the state at 24:00, which lasts no time: rows [:-1] carry energy
        hours = dts[:-1] / 3600.0
        price = self.prices[((times[:-1] + self.pstart) // self.pstep) % len(self.prices)]
        kw_l = kw[:-1]
        days = self.days
        # a run of several days reports the mean day: energy, cost, hours ON and volume
        # per day, the demand charge on each day's peak averaged, and the starts of the
        # day with the most (the limit is per day)
        kwh = hours @ kw_l / days
        cost = (hours * price) @ kw_l / days
        day = np.minimum(times // DAY_S, days - 1).astype(int)
        if n > 1:
            peak_pump = kw_l.max(axis=0)
            total = kw_l.sum(axis=1)
            peak_total = float(np.mean([total[day[:-1] == d].max(initial=0.0) for d in range(days)]))
        else:
            peak_pump, peak_total = np.zeros(kw.shape[1]), 0.0
        # a start at the run's last row (the state at its end, which lasts no time) is the
        # next day's, outside the run
        rise = on[1:-1] > on[:-2]
        starts = (rise.sum(axis=0) if days == 1 else
                  np.max([rise[day[1:-1] == d].sum(axis=0) for d in range(days)], axis=0))
        on_h = hours @ on[:-1] / days
        pumped = (3600.0 * hours) @ flow[:-1] / days if trace else np.full(kw.shape[1], np.nan)
        n_j = pj.shape[1]
        if n_j:
            kmin = pj.argmin(axis=0)
            jmin = pj[kmin, self._jcols]
            jmin_t = times[kmin]
            j = int(np.argmin(jmin))
        tr = None
        if trace:
            tr = Trace(times.copy(), self.pump_ids, on.copy(), kw.copy(), self.sensor_ids,
                       sens.copy(), self.tank_ids, levels.copy(),
                       pj.min(axis=1) if n_j else np.full(n, np.nan), flow.copy(),
                       volumes.copy())
        pumps = tuple(PumpStats(pid, float(kwh[i]), float(cost[i]), int(starts[i]),
                                float(on_h[i]), float(peak_pump[i]), float(pumped[i]))
                      for i, pid in enumerate(self.pump_ids))
        tmin, tmax = levels.min(axis=0), levels.max(axis=0)
        tanks = tuple(TankStats(tid, float(levels[0, i]), float(levels[-1, i]), float(tmin[i]),
                                float(tmax[i]), float(self.tank_min[i]), float(self.tank_max[i]),
                                float(volumes[0, i]), float(volumes[-1, i]))
                      for i, tid in enumerate(self.tank_ids))
        return DayRun(
            completed=True, error=None, warnings=tuple(warnings),
            energy_cost=float(cost.sum()), demand_cost=float(self.demand_charge * peak_total),
            pumps=pumps, tanks=tanks,
            min_pressure_m=float(jmin[j]) if n_j else float("nan"),
            min_pressure_node=self.junctions[j] if n_j else "",
            min_pressure_time_s=int(jmin_t[j]) if n_j else 0,
            junction_min_m=jmin if n_j else np.array([]),
            junction_min_time_s=jmin_t if n_j else np.array([]), n_steps=n,
            wall_s=time.perf_counter() - t0, trace=tr,
            pumps_on_start=tuple(bool(v) for v in on[0]),
            sensors_start_m=tuple(float(v) for v in sens[0]), days=days)

    def _reset_hydraulics(self) -> None:
        try:
            epanet._LIB.EN_closeH(self.p._h)
            self.p._hyd_open = False
            self.p.open_hydraulics()
        except epanet.EpanetError:  # pragma: no cover - the next run reports it
            pass

    def _failed(self, err: SimMessage, warnings: tuple[SimMessage, ...], wall: float) -> DayRun:
        nan = float("nan")
        return DayRun(False, err, warnings, nan, nan, (), (), nan, "", 0,
                      np.array([]), np.array([]), 0, wall, None)


# A control level no head reaches (INP length or pressure units): the control of a
# period out of force, ON never below it and OFF never above it.
_NEVER = 1e9


class _Gates:
    """When the threshold controls of periods hold their thresholds: a control of a
    period holds it while the clock is in the period, and an unreachable level outside."""

    def __init__(self, slots: Sequence[object], controls: Sequence[tuple]) -> None:
        gated = [(i, s, ctl) for i, (s, ctl) in enumerate(zip(slots, controls)) if s.period is not None]
        self.active = bool(gated)
        self._slot = [i for i, _, _ in gated]
        self._args = [(s.control, *ctl) for _, s, ctl in gated]
        self._never = [-_NEVER if ctl[0] == epanet.LOWLEVEL else _NEVER for _, _, ctl in gated]
        self._edges = sorted({e % DAY_S for _, s, _ in gated for e in (s.period.start_s, s.period.end_s)})
        # per segment between edges (from edge k), which gated controls are in force
        self._masks = [tuple(s.period.contains(e) for _, s, _ in gated) for e in self._edges]
        self._mask: tuple[bool, ...] | None = None
        self.levels: list[float] = []  # per slot, the candidate's threshold

    def apply(self, p: epanet.Project, clock_s: int, start: bool = False) -> int:
        """Give the controls of the periods in force at ``clock_s`` (s after the first
        midnight) their thresholds, the others a level never reached (every control at
        the ``start`` of a run, else those whose period began or ended); return the
        clock of the next edge (same origin)."""
        c = clock_s % DAY_S
        k = bisect.bisect_right(self._edges, c) - 1  # -1: before the first edge, the last segment
        mask = self._masks[k]
        old = None if start else self._mask
        for j, on in enumerate(mask):
            if old is None or old[j] != on:
                p.set_control(*self._args[j], self.levels[self._slot[j]] if on else self._never[j])
        self._mask = mask
        nxt = self._edges[k + 1] if k + 1 < len(self._edges) else self._edges[0] + DAY_S
        return clock_s - c + nxt


def _demand_charge(text: str) -> float:
    """DEMAND CHARGE from an INP's [ENERGY] section (currency per kW)."""
    m = re.search(r"^\s*DEMAND\s+CHARGE\s+([-+0-9.eE]+)", text, flags=re.I | re.M)
    return float(m.group(1)) if m else 0.0


