"""Model diagnosis: what makes threshold control meaningless or always infeasible.

Each finding says how bad it is (``info``: how the tool reads the model, nothing to fix;
``warning``: the problem can be posed, mind this; ``fatal``: no meaningful problem can be
posed until it is fixed), what is wrong, where
(ids), when (clock times of today's run) and what to do. The checks read the model
(speed patterns, tank levels, diameters, connectivity, time steps) and one 24-h run of
today's control (:func:`wdn_control.onboard.today.run_today`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import wntr

from wdn_control.epanet import NEGATIVE_PRESSURES
from wdn_control.model.config import MAX_HORIZON_DAYS
from wdn_control.model.network import NetworkInfo, PumpInfo
from wdn_control.model.tariff import DAY_S, Tariff
from wdn_control.model.units import US_FLOW_UNITS, length_from_metres
from wdn_control.onboard.today import TodayRun
from wdn_control.simulation.results import Violation

INFO, WARNING, FATAL = "info", "warning", "fatal"
LOW_PRESSURE_M = 7.0  # about 10 psi: below it a customer's tap barely runs
MIN_DIAMETER_M = 0.01  # 10 mm: no distribution pipe is narrower
MAX_DIAMETER_M = 10.0
SHOWN = 5  # ids listed per finding


@dataclass(frozen=True)
class Finding:
    """One diagnosis: severity, what, where (ids), when, and what to do."""

    severity: str
    code: str
    what: str
    where: tuple[str, ...] = ()
    when: str = ""
    todo: str = ""

    def as_dict(self) -> dict[str, object]:
        return {"severity": self.severity, "code": self.code, "what": self.what,
                "where": list(self.where), "when": self.when, "todo": self.todo}


@dataclass(frozen=True)
class Diagnosis:
    """All findings on one network (and site)."""

    findings: tuple[Finding, ...]

    @property
    def fatal(self) -> tuple[Finding, ...]:
        return tuple(f for f in self.findings if f.severity == FATAL)

    @property
    def ok(self) -> bool:
        """True when a meaningful problem can be posed (no fatal finding)."""
        return not self.fatal

    def codes(self) -> set[str]:
        return {f.code for f in self.findings}

    def as_dict(self) -> dict[str, object]:
        return {"ok": self.ok, "findings": [f.as_dict() for f in self.findings]}


def hhmm(t: float) -> str:
    """Seconds after the start of the day as ``HH:MM``."""
    h, r = divmod(int(round(t)), 3600)
    return f"{h:02d}:{r // 60:02d}"


def metres(v: float) -> str:
    """A head in metres, readable even when a broken model gives absurd values."""
    return f"{v:.2f} m" if abs(v) < 1e5 else f"{v:.3g} m"


def _ids(ids: Sequence[str]) -> tuple[str, ...]:
    ids = list(ids)
    return tuple(ids[:SHOWN]) + ((f"... {len(ids) - SHOWN} more",) if len(ids) > SHOWN else ())


# --- checks on the model ----------------------------------------------------------------------

def _speeds(wn: wntr.network.WaterNetworkModel, pid: str) -> np.ndarray:
    """A pump's speed at each step of its speed pattern (base speed times multipliers)."""
    pump = wn.get_link(pid)
    pat = wn.get_pattern(pump.speed_pattern_name) if pump.speed_pattern_name else None
    return np.asarray(pat.multipliers if pat is not None else [1.0], float) * pump.base_speed


def zero_speed_pumps(wn: wntr.network.WaterNetworkModel) -> set[str]:
    """Pumps whose speed is zero at every step: no rule can ever start them."""
    return {p for p in wn.pump_name_list if (_speeds(wn, p) <= 0.0).all()}


def zero_speed(wn: wntr.network.WaterNetworkModel) -> list[Finding]:
    """Pumps whose speed (base speed times speed pattern) is zero: no rule can start them."""
    out = []
    step = wn.options.time.pattern_timestep
    for pid in wn.pump_name_list:
        pump = wn.get_link(pid)
        pat = wn.get_pattern(pump.speed_pattern_name) if pump.speed_pattern_name else None
        zero = _speeds(wn, pid) <= 0.0
        if zero.all():
            where = f"speed pattern {pump.speed_pattern_name}" if pat is not None else "base speed"
            out.append(Finding(
                WARNING, "zero_speed", f"pump {pid}: its {where} is zero at every step, so no "
                "rule can ever start it; it is left out of the site", (pid,), "00:00-24:00",
                "give the pump a non-zero speed (its [PUMPS] SPEED or PATTERN) if it should run"))
        elif zero.any():
            hours = [hhmm(k * step) for k in np.flatnonzero(zero)[:SHOWN]]
            out.append(Finding(
                WARNING, "zero_speed", f"pump {pid}: speed pattern {pump.speed_pattern_name} is "
                f"zero at {int(zero.sum())} of {zero.size} steps, when today it cannot run; "
                "threshold control does not keep that schedule (see speed_pattern)",
                (pid,), ", ".join(hours) + (" ..." if zero.sum() > SHOWN else ""),
                "if the pump must stay off then, leave it out of the site's [[pumps]]"))
    return out


def speed_patterns(info: NetworkInfo) -> list[Finding]:
    """Pumps with a speed pattern: threshold control runs them at one speed instead (one
    note per constant speed, one warning per pump whose pattern varies)."""
    out = []
    why = ("EPANET sets a pump from its speed pattern at every hydraulic step, which would "
           "re-open it after every rule that stops it")
    constant: dict[float, list[PumpInfo]] = {}
    for p in info.pumps:
        if not p.speed_pattern or p.run_speed <= 0.0:  # zero: zero_speed says it
            continue
        v = f"{p.run_speed:g}"
        if p.run_speed_constant:
            constant.setdefault(p.run_speed, []).append(p)
            continue
        out.append(Finding(
            WARNING, "speed_pattern", f"pump {p.id} follows speed pattern {p.speed_pattern}, "
            f"speeds {p.speed_min:g} to {v}: {why}; where the pump gets thresholds, they "
            f"replace that schedule, and it runs at speed {v} (the pattern's highest) "
            "whenever they say ON", (p.id,), "00:00-24:00",
            "if the pump's speed must follow the schedule, leave it out of the site's "
            "[[pumps]] (its pattern is then kept)"))
    for speed, pumps in constant.items():
        ids = [p.id for p in pumps]
        one = len(ids) == 1
        names = ", ".join(dict.fromkeys(p.speed_pattern for p in pumps))
        out.insert(0, Finding(
            INFO, "speed_pattern", f"pump{'' if one else 's'} {', '.join(_ids(ids))} "
            f"follow{'s' if one else ''} speed pattern{'' if one else 's'} {names} at speed "
            f"{speed:g} all day: {why}; where a pump gets thresholds, its INPs (the evaluator's "
            f"and every export) run it at speed {speed:g} with no pattern", _ids(ids), "00:00-24:00"))
    return out


def tanks_at_minimum(info: NetworkInfo) -> list[Finding]:
    """Tanks that start at or below their minimum level."""
    bad = [t for t in info.tanks if t.init_level_m <= t.min_level_m + 1e-6]
    if not bad:
        return []
    return [Finding(
        WARNING, "tank_at_minimum",
        f"{len(bad)} tank(s) start at or below their minimum level ("
        + "; ".join(f"{t.id}: {t.init_level_m:.2f} m, minimum {t.min_level_m:.2f} m" for t in bad[:SHOWN])
        + "): any draw at 00:00 touches the minimum", _ids([t.id for t in bad]), "00:00",
        "set the tank's initial level (in [TANKS]) to what it holds at midnight, or lower its "
        "minimum level")]


def levels_out_of_range(wn: wntr.network.WaterNetworkModel) -> list[Finding]:
    """Controls on a tank's level beyond its range: a level the tank never reaches."""
    us = str(wn.options.hydraulic.inpfile_units).upper() in US_FLOW_UNITS

    def lvl(m: float) -> str:  # metres, and the INP's feet where it has them
        return f"{m:.2f} m" + (f" ({length_from_metres(m, 'ft'):.4g} ft)" if us else "")

    out = []
    for name, ctl in wn.controls():
        cond = getattr(ctl, "condition", None)
        src, attr = getattr(cond, "_source_obj", None), getattr(cond, "_source_attr", None)
        value = getattr(cond, "_threshold", None)
        if attr != "level" or value is None or src is None or src.name not in wn.tank_name_list:
            continue
        lo, hi = float(src.min_level), float(src.max_level)
        if lo - 1e-6 <= float(value) <= hi + 1e-6:
            continue
        side = f"above its maximum level {lvl(hi)}" if value > hi else f"below its minimum level {lvl(lo)}"
        out.append(Finding(
            WARNING, "control_level_out_of_range",
            f"{name} acts at tank {src.name}'s level {lvl(float(value))}, {side}: the tank "
            "never reaches it (EPANET closes the tank's links at its limits), so the pump is "
            "switched by the full or empty tank instead; a pump's thresholds on this tank are "
            "learned within its range, today's level taken as the one just beyond it",
            (src.name,), "", "check the control's level and the tank's [TANKS] MinLevel and MaxLevel "
            "(in the INP's length unit)"))
    return out


def snapshot(info: NetworkInfo) -> list[Finding]:
    """A steady-state INP (duration 0)."""
    if info.duration_s > 0:
        return []
    return [Finding(
        WARNING, "snapshot", "the INP is a snapshot (duration 0): the tool extends it to 24 h, "
        "repeating its demand patterns; a model built for one instant may not be a day",
        (), "", "set [TIMES] DURATION 24:00 and check that patterns and tank levels describe a day")]


def short_duration(info: NetworkInfo) -> list[Finding]:
    """A run shorter than a day (not a snapshot) is extended, too."""
    if 0 < info.duration_s < DAY_S:
        return [Finding(WARNING, "short_duration",
                        f"the INP's duration is {info.duration_s / 3600:g} h: the tool runs 24 h",
                        (), "", "check that the model describes a whole day")]
    return []


def diameters(wn: wntr.network.WaterNetworkModel) -> list[Finding]:
    """Pipes narrower than 10 mm or wider than 10 m: unit mistakes or placeholders."""
    small = [p for p in wn.pipe_name_list if wn.get_link(p).diameter < MIN_DIAMETER_M]
    big = [p for p in wn.pipe_name_list if wn.get_link(p).diameter > MAX_DIAMETER_M]
    out = []
    if small:
        d = min(wn.get_link(p).diameter for p in small)
        out.append(Finding(
            WARNING, "pipe_diameter", f"{len(small)} pipe(s) narrower than "
            f"{MIN_DIAMETER_M * 1000:g} mm (smallest {d * 1000:.3g} mm): they carry no flow and "
            "cut the network", _ids(small), "",
            "check the diameters (in the INP's unit: inches or mm) or close those pipes"))
    if big:
        out.append(Finding(
            WARNING, "pipe_diameter", f"{len(big)} pipe(s) wider than {MAX_DIAMETER_M:g} m",
            _ids(big), "", "check the diameters (in the INP's unit: inches or mm)"))
    return out


def unconnected(wn: wntr.network.WaterNetworkModel) -> list[Finding]:
    """Nodes with no path (through any link, open or closed) to a reservoir or tank."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    names = list(wn.node_name_list)
    at = {n: i for i, n in enumerate(names)}
    ends = [(at[wn.get_link(k).start_node_name], at[wn.get_link(k).end_node_name])
            for k in wn.link_name_list]
    a, b = (np.array(x, dtype=int) for x in zip(*ends)) if ends else (np.array([], int),) * 2
    graph = coo_matrix((np.ones(a.size), (a, b)), shape=(len(names), len(names)))
    _, label = connected_components(graph, directed=False)
    fed = {label[at[s]] for s in (*wn.reservoir_name_list, *wn.tank_name_list)}
    lost = [n for n, c in zip(names, label) if c not in fed]
    if not lost:
        return []
    demand = [n for n in lost if n in wn.junction_name_list
              and any(d.base_value > 0 for d in wn.get_node(n).demand_timeseries_list)]
    return [Finding(
        FATAL if demand else WARNING, "unconnected",
        f"{len(lost)} node(s) have no path to any reservoir or tank"
        + (f", {len(demand)} of them with demand that can never be served" if demand else ""),
        _ids(lost), "", "connect them (a missing pipe?) or remove them")]


def time_steps(info: NetworkInfo, tariff: Tariff | None = None) -> list[Finding]:
    """Pattern steps that a tariff cannot follow, and demand patterns that are not a day."""
    out = []
    step = info.pattern_step_s
    start = (info.start_clock_s - info.pattern_start_s) % DAY_S
    if tariff is not None:
        if not tariff.representable(step, start):
            out.append(Finding(
                FATAL, "tariff_step", f"the tariff's price changes do not fall on the network's "
                f"pattern step ({step} s, starting at {hhmm(start)}): EPANET cannot price it",
                (), "", "move the tariff's block edges onto the pattern step, or change "
                "[TIMES] PATTERN TIMESTEP"))
    elif DAY_S % step or (3600 % step and step % 3600):
        out.append(Finding(
            WARNING, "pattern_step", f"the pattern step ({step} s) does not divide an hour or a "
            "day into whole steps: an hourly tariff cannot be written as an EPANET price pattern",
            (), "", "use a pattern step of 15, 30 or 60 min"))
    if start % 3600 and tariff is None:
        out.append(Finding(
            WARNING, "pattern_step", f"pattern period 0 starts at {hhmm(start)}, not on the hour: "
            "tariff blocks must start on the pattern step", (), hhmm(start),
            "align [TIMES] PATTERN START and START CLOCKTIME"))
    return out


def demand_patterns(wn: wntr.network.WaterNetworkModel, info: NetworkInfo) -> list[Finding]:
    """Demand patterns shorter or longer than a day at the pattern step."""
    used: set[str] = set()
    for j in info.demand_junctions:
        for d in wn.get_node(j).demand_timeseries_list:
            if d.pattern_name:
                used.add(d.pattern_name)
    step = info.pattern_step_s

    def length(p: str) -> int:
        return len(wn.get_pattern(p).multipliers) * step

    # a pattern of whole days, up to the multi-day check's, is a week (or a few days) the
    # objective covers: each candidate runs that many days, the tanks carried over
    days = [p for p in sorted(used) if length(p) > DAY_S and length(p) % DAY_S == 0
            and length(p) <= MAX_HORIZON_DAYS * DAY_S]
    bad = [p for p in sorted(used) if length(p) != DAY_S and p not in days]
    out = []
    if days:
        n = max(length(p) for p in days) // DAY_S
        lens = ", ".join(f"{p}: {length(p) / 3600:g} h" for p in days[:SHOWN])
        out.append(Finding(
            INFO, "pattern_days", f"{len(days)} demand pattern(s) cover several days ({lens}): "
            f"each candidate is evaluated over {n} consecutive days, the tanks carried from one "
            "to the next, as the multi-day check runs them", _ids(days), "",
            "nothing to do; [objective] days sets another horizon, and a demand history "
            "([demand]) replaces mapped patterns by observed days"))
    if bad:
        lens = ", ".join(f"{p}: {length(p) / 3600:g} h" for p in bad[:SHOWN])
        out.append(Finding(
            WARNING, "pattern_length", f"{len(bad)} demand pattern(s) do not cover a whole number "
            f"of days at the {step} s step ({lens}): a shorter one repeats within the day, a "
            f"longer one is cut where the objective's days end (at most {MAX_HORIZON_DAYS})",
            _ids(bad), "", "check the patterns; a demand history ([demand]) replaces mapped "
            "patterns by observed days"))
    return out


def no_pumps(info: NetworkInfo, wn: wntr.network.WaterNetworkModel) -> list[Finding]:
    """No pump at all, or none that can run: nothing to control."""
    if not info.pumps:
        return [Finding(FATAL, "no_pumps", "the network has no pump: there is nothing to control",
                        (), "", "threshold control needs pumps")]
    if len(zero_speed_pumps(wn)) == len(info.pumps):
        return [Finding(FATAL, "no_pumps", "no pump can run (every speed is zero): there is "
                        "nothing to control", tuple(p.id for p in info.pumps), "",
                        "give the pumps a non-zero speed")]
    if not info.tanks:
        return [Finding(WARNING, "no_tanks", "the network has no tank: every pump switch is felt "
                        "at once and thresholds will chatter", (), "",
                        "threshold control works best with storage")]
    return []


def unbalanced_stop(wn: wntr.network.WaterNetworkModel) -> list[Finding]:
    """``UNBALANCED STOP``: any candidate whose hydraulics do not converge ends its day."""
    h = wn.options.hydraulic
    if str(h.unbalanced).upper() != "STOP":
        return []
    return [Finding(
        WARNING, "unbalanced_stop", f"[OPTIONS] UNBALANCED STOP: a day whose hydraulics do not "
        f"converge within {h.trials} trials stops there, so such candidates are failed days",
        (), "", "if the model converges normally, UNBALANCED CONTINUE 10 lets EPANET carry on "
        "(its warning still marks the step)")]


# --- checks on today's run ---------------------------------------------------------------------

def run_failed(today: TodayRun) -> list[Finding]:
    """Today's control does not run for 24 h."""
    r = today.run
    if r.completed:
        return []
    e = r.error
    return [Finding(
        FATAL, "run_failed", f"today's control does not run 24 h: {e.text if e else 'EPANET failed'}",
        (), hhmm(e.time_s) if e else "",
        "open the model in EPANET and make it run 24 h (unbalanced: check valves, pump curves "
        "and closed links; [OPTIONS] UNBALANCED CONTINUE hides it but does not fix it)")]


def pressures(today: TodayRun, info: NetworkInfo) -> list[Finding]:
    """Negative and very low pressures at demand junctions under today's control."""
    if not today.ok or not info.demand_junctions:
        return []
    tr = today.run.trace
    cols = [tr.sensor_ids.index(j) for j in info.demand_junctions]
    P = tr.sensor_pressure_m[:, cols]
    out = []
    for code, test, label, todo in (
            ("negative_pressure", P < 0.0, "negative pressure",
             "check elevations, demands and pump heads there: with negative pressure EPANET's "
             "demand is not delivered (and grids there are meaningless)"),
            ("low_pressure", (P >= 0.0) & (P < LOW_PRESSURE_M) & ~(P < 0.0).any(axis=0),
             f"pressure below {LOW_PRESSURE_M:g} m (but never negative)",
             "check that this is real; the calibrated floors keep those junctions at today's "
             "minimum")):
        hit = test.any(axis=0)
        if not hit.any():
            continue
        idx = np.flatnonzero(hit)
        worst = idx[np.argsort(P[:, idx].min(axis=0))]
        k = int(np.argmin(P[:, worst[0]]))
        steps = np.flatnonzero(test.any(axis=1))
        when = (f"{hhmm(tr.times_s[steps[0]])}-{hhmm(tr.times_s[steps[-1]])}; worst "
                f"{metres(P[k, worst[0]])} at {info.demand_junctions[worst[0]]}, {hhmm(tr.times_s[k])}")
        out.append(Finding(
            WARNING, code, f"{idx.size} of {len(cols)} demand junctions see {label} under "
            "today's control", _ids([info.demand_junctions[i] for i in worst]), when, todo))
    return out


def warnings_today(today: TodayRun) -> list[Finding]:
    """EPANET warnings that today's control raises, by code."""
    ws = today.run.warnings
    if not ws:
        return []
    out = []
    for code in sorted({w.code for w in ws}):
        these = [w for w in ws if w.code == code]
        out.append(Finding(
            WARNING, "epanet_warning", f"today's control raises EPANET warning {code} "
            f"({these[0].text}) {len(these)} time(s)", (),
            f"{hhmm(these[0].time_s)}" + (f"-{hhmm(these[-1].time_s)}" if len(these) > 1 else ""),
            ("a candidate is held to each junction's pressure floor instead (a junction "
             "negative today to today's minimum); fix the model where it is not physical"
             if code == NEGATIVE_PRESSURES else
             "a candidate that raises it too is judged infeasible unless the site's limits "
             "allow today's warnings; fix the model where it is not physical")))
    return out


def never_run(today: TodayRun, info: NetworkInfo) -> list[Finding]:
    """Pumps that draw no power at any step of today's run."""
    if not today.ok:
        return []
    idle = [p.pump for p in today.run.pumps if p.hours_on <= 0.0]
    if not idle:
        return []
    return [Finding(
        WARNING, "never_runs", f"{len(idle)} pump(s) never run under today's control: their "
        "cost today is 0 and their thresholds have nothing to start from", _ids(idle),
        "00:00-24:00", "check their status, curve and controls; if they are standby pumps, "
        "leave them out of the site")]


def today_infeasible(violations: Sequence[Violation], scenario: str = "") -> list[Finding]:
    """Today's control fails the site's own (calibrated) limits: nothing can be compared."""
    if not violations:
        return []
    on = f" on {scenario}" if scenario else ""
    return [Finding(
        FATAL, "today_infeasible", f"today's control is infeasible{on} under the site's limits: "
        + "; ".join(v.message for v in violations[:3])
        + (f" (and {len(violations) - 3} more)" if len(violations) > 3 else ""),
        tuple(dict.fromkeys(v.subject for v in violations))[:SHOWN],
        ", ".join(dict.fromkeys(hhmm(v.time_s) for v in violations if v.time_s is not None)),
        "no candidate can be compared with today's control: " + "; ".join(_remedies(violations)))]


def _remedies(violations: Sequence[Violation]) -> list[str]:
    """What to do, per kind of check that today's control fails."""
    kinds = {v.check for v in violations}
    out = []
    if "epanet_warning" in kinds or "simulation" in kinds:
        out.append("today's control itself raises the EPANET warning (or error): fix the model "
                   "where it is not physical (pump curves, demand) or judge candidates by the "
                   "warnings today's control does not raise")
    if "tank_min_level" in kinds:
        out.append("a tank touches its minimum today: raise its initial level in [TANKS] (or lower "
                   "its minimum level), or set [feasibility] tank_min_margin_m = 0")
    if kinds & {"min_pressure", "tank_end_level", "pump_starts"}:
        out.append("relax the [feasibility] key named above, or keep calibrate = true")
    return out or ["relax [feasibility]"]


def diagnose(wn: wntr.network.WaterNetworkModel, info: NetworkInfo, today: TodayRun,
             tariff: Tariff | None = None) -> list[Finding]:
    """Every check on the model and on today's 24-h run, fatal findings first."""
    found = (no_pumps(info, wn) + run_failed(today) + unconnected(wn) + time_steps(info, tariff)
             + zero_speed(wn) + speed_patterns(info) + never_run(today, info) + tanks_at_minimum(info)
             + levels_out_of_range(wn) + snapshot(info)
             + short_duration(info) + pressures(today, info) + warnings_today(today)
             + diameters(wn) + demand_patterns(wn, info) + unbalanced_stop(wn))
    return sorted(found, key=lambda f: f.severity != FATAL)
