"""``init``: a first site configuration for a network, and why each choice was made.

For every pump that today's controls switch the site gets a ``[[pumps]]`` table (pumps
without a control are written commented out): its sensor is the node today's control
reads, where there is one (a tank is allowed); otherwise the tank the pump fills, found
hydraulically (the tank whose level moves most when the pump is kept off all day), or
the junction beside that tank (``sensors = "junction"``). Grids come from the range the
sensor covers (a tank: its minimum to maximum level; a junction: what it sees today),
at the resolution of :mod:`wdn_control.model.sensors`. Feasibility is calibrated on
today's control, and checked: today's control must pass the limits written.

The TOML is built as text: every string from the model is written with ``json.dumps``
(a JSON string of an ordinary id is a valid TOML basic string), never interpolated raw.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import wntr

from wdn_control.errors import InputError
from wdn_control.model.config import DEFAULT_PERIODS, Feasibility, Grid
from wdn_control.model.network import NetworkInfo, control_actions, describe, load_model
from wdn_control.model.sensors import GridProposal, beside_tank_grids, junction_grids, tank_grids
from wdn_control.model.tariff import DAY_S, PriceBlock, Tariff
from wdn_control.onboard.diagnosis import Diagnosis, Finding, diagnose, metres, today_infeasible
from wdn_control.onboard.today import TodayRun, probe_config, run_today, run_without
from wdn_control.simulation import feasibility

SENSOR_MODES = ("auto", "junction")
RESPONSE_M = 0.05  # a tank whose level moves less than this does not depend on the pump
SERVICE_PRESSURE_M = 20.0


@dataclass(frozen=True)
class Choice:
    """One thing ``init`` decided, and why."""

    subject: str
    choice: str
    why: str

    def as_dict(self) -> dict[str, str]:
        return {"subject": self.subject, "choice": self.choice, "why": self.why}


@dataclass(frozen=True)
class PumpPlan:
    """A pump of the new site: controlled or not, its sensor and grids."""

    pump: str
    controlled: bool
    sensor: str | None
    sensor_kind: str  # "tank" | "junction" | ""
    why: str
    grids: GridProposal | None
    bypass: tuple[str, ...] = ()
    fills: str | None = None  # the tank the pump fills, when found
    range_m: tuple[float, float] | None = None  # what the sensor covers today


@dataclass(frozen=True)
class Proposal:
    """What ``init`` proposes for a network (before writing)."""

    info: NetworkInfo
    pumps: tuple[PumpPlan, ...]
    tariff: Tariff
    feasibility: Feasibility
    choices: tuple[Choice, ...]
    diagnosis: Diagnosis
    today_kwh: float

    def as_dict(self) -> dict[str, object]:
        """Plain data (ids as strings, metres) for ``--json``."""
        i = self.info
        return {
            "network": str(i.path), "flow_units": i.flow_units, "duration_h": i.duration_s / 3600,
            "hydraulic_step_s": i.hydraulic_step_s, "pattern_step_s": i.pattern_step_s,
            "junctions": len(i.junctions), "today_kwh": self.today_kwh,
            "pumps": [{"id": p.id, "suction": p.suction, "discharge": p.discharge,
                       "initial_status": p.initial_status,
                       "controlled_by": [c.name for c in i.controls if p.id in c.targets]}
                      for p in i.pumps],
            "tanks": [{"id": t.id, "elevation_m": t.elevation_m, "init_level_m": t.init_level_m,
                       "min_level_m": t.min_level_m, "max_level_m": t.max_level_m} for t in i.tanks],
            "controls": [{"name": c.name, "kind": c.kind, "text": c.text, "targets": list(c.targets)}
                         for c in i.controls],
            "plan": [{"pump": p.pump, "controlled": p.controlled, "sensor": p.sensor,
                      "sensor_kind": p.sensor_kind, "fills": p.fills, "why": p.why,
                      "range_m": list(p.range_m) if p.range_m else None, "bypass": list(p.bypass),
                      "lower": _grid_dict(p.grids.lower) if p.grids else None,
                      "upper": _grid_dict(p.grids.upper) if p.grids else None,
                      "grids_why": p.grids.why if p.grids else ""} for p in self.pumps],
            "choices": [c.as_dict() for c in self.choices],
            "diagnosis": self.diagnosis.as_dict(),
        }


@dataclass(frozen=True)
class InitResult:
    """``init``'s outcome: where the TOML went, its text, and the proposal behind it."""

    path: Path | None
    toml: str
    proposal: Proposal


# --- what today's control reads -------------------------------------------------------------

@dataclass(frozen=True)
class _Read:
    node: str
    kind: str  # "tank" | "junction"
    values: tuple[float, ...]  # thresholds today's control compares it with (m)
    text: str


def control_reads(wn: wntr.network.WaterNetworkModel) -> dict[str, list[_Read]]:
    """For every link that today's controls act on, the nodes they read and the thresholds
    they compare them with (one pass over the controls)."""
    by_link: dict[str, dict[str, _Read]] = {}
    tanks, junctions = set(wn.tank_name_list), set(wn.junction_name_list)
    for _, ctl in wn.controls():
        cond = getattr(ctl, "_condition", None)  # never truth-tested: WNTR evaluates it
        if cond is None:
            continue
        nodes = [o.name for o in cond.requires() if getattr(o, "name", None) in tanks | junctions]
        if not nodes:
            continue
        text = str(ctl)
        for link in {a.target()[0].name for a in control_actions(ctl)}:
            seen = by_link.setdefault(link, {})
            for name in nodes:
                prev = seen.get(name)
                seen[name] = _Read(name, "tank" if name in tanks else "junction",
                                   (prev.values if prev else ()) + _thresholds(cond, name),
                                   prev.text if prev else text)
    return {k: list(v.values()) for k, v in by_link.items()}


def _thresholds(cond: object, node: str) -> tuple[float, ...]:
    """Threshold values of the level/pressure comparisons with ``node`` in a condition."""
    found = []
    stack = [cond]
    while stack:
        c = stack.pop()
        src = getattr(c, "_source_obj", None)
        if src is not None and getattr(src, "name", None) == node and getattr(c, "_source_attr", "") in ("level", "pressure"):
            found.append(float(getattr(c, "_threshold")))
        stack += [getattr(c, k) for k in ("_condition_1", "_condition_2") if getattr(c, k, None) is not None]
    return tuple(found)


def _bypass(reads: dict[str, list[_Read]], pumps: set[str], pump: str, node: str) -> tuple[str, ...]:
    """Links (not pumps) switched only by controls on the pump's node: they follow it."""
    return tuple(lk for lk, rs in reads.items()
                 if lk != pump and lk not in pumps and rs and all(r.node == node for r in rs))


def _beside_all(wn: wntr.network.WaterNetworkModel, tank: str) -> list[str]:
    """The junctions one link away from ``tank``."""
    cands = []
    for lk in wn.get_links_for_node(tank):
        link = wn.get_link(lk)
        other = link.end_node_name if link.start_node_name == tank else link.start_node_name
        if other in wn.junction_name_list:
            cands.append(other)
    return cands


def _beside(wn: wntr.network.WaterNetworkModel, tank: str, today: TodayRun) -> str | None:
    """The junction next to ``tank`` whose pressure tracks its level best today."""
    cands = _beside_all(wn, tank)
    if not cands:
        return None
    if not today.ok:
        return sorted(cands)[0]
    lvl = today.series(tank)
    return min(sorted(set(cands)), key=lambda j: float(np.std(today.series(j) - lvl)))


def _fills(info: NetworkInfo, pump: str, today: TodayRun) -> tuple[str | None, str]:
    """The tank whose level responds most when ``pump`` is kept off all day."""
    if not info.tanks or not today.ok:
        return None, ""
    off = run_without(info, pump)
    if not off.ok:
        return None, f"the day without it does not run ({off.run.error.text if off.run.error else '?'})"
    resp = {t.id: float(np.max(np.abs(today.hourly(t.id) - off.hourly(t.id)))) for t in info.tanks}
    best = max(resp, key=lambda k: resp[k])
    if resp[best] < RESPONSE_M:
        return None, f"no tank level moves more than {RESPONSE_M:g} m when it is kept off"
    return best, (f"kept off all day, tank {best}'s level differs by up to {resp[best]:.2f} m "
                  "from today's (the most of any tank)")


# --- the proposal ---------------------------------------------------------------------------------

def _range(today: TodayRun, node: str) -> tuple[float, float]:
    s = today.series(node)
    return float(s.min()), float(s.max())


def _plan_pump(wn, info: NetworkInfo, pump: str, today: TodayRun, controlled: bool,
               sensors: str, zero: bool, index: dict[str, list[_Read]]) -> PumpPlan:
    if zero:
        return PumpPlan(pump, False, None, "", "its speed is zero at every step: no rule can "
                        "start it (see the diagnosis)", None)
    tanks = {t.id: t for t in info.tanks}
    reads = index.get(pump, [])
    tank_reads = [r for r in reads if r.kind == "tank"]
    junction_reads = [r for r in reads if r.kind == "junction"]
    read = (tank_reads or junction_reads or [None])[0]
    fills = None
    if read is not None:
        why = f"today's control reads {read.kind} {read.node} ({read.text})"
        node, kind, values = read.node, read.kind, read.values
        bypass = _bypass(index, set(wn.pump_name_list), pump, node)
        if kind == "tank":
            fills = node
    else:
        fills, how = _fills(info, pump, today)
        bypass = ()
        values = ()
        if fills is None:
            node = info.pump(pump).discharge
            kind = "junction"
            why = (f"no control reads a node and no tank was found ({how}): its discharge node "
                   "(a threshold there may chatter)")
        else:
            node, kind = fills, "tank"
            why = f"no control reads a node; it fills tank {fills}: {how}"
    if kind == "tank" and sensors == "junction":
        j = _beside(wn, node, today)
        if j is not None:
            why += f"; the junction beside tank {node} whose pressure tracks its level best"
            fills, node, kind = node, j, "junction"
    if kind == "tank":
        t = tanks[node]
        grids = tank_grids(t.min_level_m, t.max_level_m, values)
        rng = (t.min_level_m, t.max_level_m)
        if today.ok:
            rng = _range(today, node)
    else:
        if not today.ok:
            return PumpPlan(pump, False, node, kind, why + "; today's run failed, so no range is "
                            "known for its grids", None, bypass, fills)
        rng = _range(today, node)
        if rng[0] < 0.0:
            return PumpPlan(pump, False, node, kind, why + f"; but it sees negative pressure today "
                            f"(down to {metres(rng[0])}): no threshold there means anything until "
                            "the model is fixed", None, bypass, fills, rng)
        if fills is not None and node != fills and node in _beside_all(wn, fills):
            t = tanks[fills]
            off = float(np.median(today.series(node) - today.series(fills)))
            grids = beside_tank_grids(t.min_level_m, t.max_level_m, off, rng,
                                      values if read is not None and read.node == fills else ())
        else:
            grids = junction_grids(*rng, today=values if read is not None else ())
    return PumpPlan(pump, controlled, node, kind, why, grids, bypass, fills, rng)


def _lead_pumps(plans: list[PumpPlan], index: dict[str, list[_Read]], today: TodayRun) -> list[PumpPlan]:
    """One pump per station learns thresholds: among pumps whose controls today read the same
    node, the one that runs most today (the lead); the others keep today's control.

    Pumps of a station switched by one threshold pair start and stop together, which
    neither matches how a station runs nor keeps EPANET balanced on large networks.
    """
    hours = {p.pump: p.hours_on for p in today.run.pumps} if today.ok else {}
    groups: dict[str, list[int]] = {}
    for k, pl in enumerate(plans):
        reads = index.get(pl.pump, [])
        if pl.controlled and reads:  # the node its sensor stands for: the tank, or itself
            groups.setdefault(pl.fills or str(pl.sensor), []).append(k)
    out = list(plans)
    for node, ks in groups.items():
        if len(ks) < 2:
            continue
        lead = max(ks, key=lambda k: (hours.get(plans[k].pump, 0.0), -k))
        for k in ks:
            if k != lead:
                out[k] = replace(plans[k], controlled=False, why=(
                    f"{plans[k].why}; pump {plans[lead].pump} reads the same node and runs "
                    f"more today ({hours.get(plans[lead].pump, 0.0):.1f} h against "
                    f"{hours.get(plans[k].pump, 0.0):.1f} h): it leads the station and this "
                    "one keeps today's control"))
    return out


def _tariff(info: NetworkInfo) -> Tariff:
    """An example two-level tariff on block edges the pattern step can represent."""
    start = (info.start_clock_s - info.pattern_start_s) % DAY_S
    for a, b in ((7, 23), (6, 22), (8, 20), (6, 18), (0, 12)):
        t = Tariff((PriceBlock(0, a * 3600, 0.10), PriceBlock(a * 3600, b * 3600, 0.20),
                    PriceBlock(b * 3600, DAY_S, 0.10))) if a else Tariff(
            (PriceBlock(0, b * 3600, 0.10), PriceBlock(b * 3600, DAY_S, 0.20)))
        if t.representable(info.pattern_step_s, start):
            return t
    return Tariff((PriceBlock(0, DAY_S, 0.15),))


def _feasibility(info: NetworkInfo, today: TodayRun, plans: list[PumpPlan]) -> tuple[Feasibility, list[Choice]]:
    """Limits set against today's run, with the reasons."""
    ch = []
    if not today.ok:
        return Feasibility(), [Choice("feasibility", "defaults", "today's control does not run 24 h")]
    tanks = today.run.tanks
    room = [t.min_m - t.min_limit_m for t in tanks]
    margin = 0.0
    if room and min(room) > 1.0:
        margin = min(0.5, round(0.5 * min(room), 1))
        ch.append(Choice("tank_min_margin_m", f"{margin:g}", f"every tank stays at least "
                         f"{min(room):.2f} m above its minimum today; half of it, at most 0.5 m"))
    else:
        ch.append(Choice("tank_min_margin_m", "0", "a tank comes within 1 m of its minimum today"
                         + (f" ({tanks[int(np.argmin(room))].tank})" if room else "")))
    spans = [t.max_limit_m - t.min_limit_m for t in tanks if t.max_limit_m > t.min_limit_m]
    tol = round(min(0.3, 0.05 * min(spans)), 2) if spans else 0.1
    tol = max(tol, 0.05)
    ch.append(Choice("tank_end_tolerance_m", f"{tol:g}", "5 % of the smallest tank's range, at "
                     "most 0.3 m; a tank that ends lower today is held to today's end level"))
    on = [p for p in today.run.pumps if any(q.controlled and q.pump == p.pump for q in plans)]
    most = max((p.starts for p in on), default=0)
    starts = max(6, 2 * most)
    ch.append(Choice("max_starts_per_day", str(starts), f"twice the most starts of a controlled "
                     f"pump today ({most}), at least 6: keeps rules from chattering"))
    ch.append(Choice("service_pressure_m", f"{SERVICE_PRESSURE_M:g}", "a common service standard "
                     "(EDIT to yours); calibrated, a junction below it today keeps today's minimum"))
    return Feasibility(service_pressure_m=SERVICE_PRESSURE_M, calibrate=True,
                       tank_end_tolerance_m=tol, tank_min_margin_m=margin,
                       max_starts_per_day=starts), ch


def propose(network: str | Path, sensors: str = "auto") -> Proposal:
    """Look at a network and today's control; decide what its site config should be.

    Parameters
    ----------
    network : the INP file.
    sensors : ``auto`` (the node today's control reads, a tank allowed; otherwise the tank
        the pump fills) or ``junction`` (a tank is replaced by the junction beside it).
    """
    if sensors not in SENSOR_MODES:
        raise InputError(f"--sensors: expected one of {', '.join(SENSOR_MODES)}, got {sensors!r}")
    wn = load_model(network)
    info = describe(wn, network)
    today = run_today(info)
    findings = diagnose(wn, info, today)
    zero = {f.where[0] for f in findings if f.code == "zero_speed" and "every step" in f.what}
    switched = {p.id for p in info.pumps if any(p.id in c.targets for c in info.controls)}
    runs = {p.pump for p in today.run.pumps if p.hours_on > 0} if today.ok else set()
    choices: list[Choice] = []
    if not switched - zero:
        switched = runs - zero
        if switched:
            choices.append(Choice("pumps", ", ".join(sorted(switched)), "no control switches any "
                                  "pump today: the pumps that run today are offered for control"))
    index = control_reads(wn)
    plans = [_plan_pump(wn, info, p.id, today, p.id in switched, sensors, p.id in zero, index)
             for p in info.pumps]
    plans = _lead_pumps(plans, index, today)
    for pl in plans:
        state = "controlled" if pl.controlled else "left as today (commented out)"
        reason = pl.why
        if not pl.controlled and pl.grids is not None and pl.pump not in switched:
            reason = "today's controls do not switch it; " + pl.why
        choices.append(Choice(f"pump {pl.pump}", f"{state}; sensor {pl.sensor or '-'}"
                              + (f" ({pl.sensor_kind})" if pl.sensor else ""), reason))
        if pl.grids is not None:
            choices.append(Choice(f"pump {pl.pump} grids",
                                  f"lower {_g(pl.grids.lower)}, upper {_g(pl.grids.upper)}",
                                  pl.grids.why))
    tariff = _tariff(info)
    choices.append(Choice("tariff", "an example two-level tariff", "EDIT: put your own prices; "
                          "block edges lie on the network's pattern step"))
    choices.append(Choice("periods", "day 06:00-23:00, night 23:00-06:00",
                          "the usual day and night tariff windows"))
    feas, fch = _feasibility(info, today, plans)
    choices += fch
    if today.ok:
        limits = feasibility.calibrate(today.run, info.demand_junctions, feas)
        found = today_infeasible(feasibility.check(today.run, limits))
        findings = sorted(findings + found, key=lambda f: f.severity != "fatal")
    if not any(p.controlled for p in plans) and not any(f.code == "no_pumps" for f in findings):
        findings.insert(0, Finding("fatal", "no_controllable_pump",
                                   "no pump can be put under threshold control (none that "
                                   "runs or is switched today has a usable sensor)", (), "",
                                   "see the findings below"))
    return Proposal(info, tuple(plans), tariff, feas, tuple(choices), Diagnosis(tuple(findings)),
                    today.run.energy_cost if today.ok else float("nan"))


def _grid_dict(g: Grid) -> dict[str, float]:
    return {"min": g.min_m, "max": g.max_m, "step": g.step_m}


def _g(g: Grid) -> str:
    return f"{g.min_m:g}-{g.max_m:g} step {g.step_m:g} m"


# --- the TOML text ------------------------------------------------------------------------------

def _s(text: str) -> str:
    """A TOML basic string (JSON string syntax, which TOML accepts for ordinary text)."""
    return json.dumps(str(text), ensure_ascii=False)


def _c(text: str) -> str:
    """A TOML comment line: no line breaks or control characters from ids can end it."""
    return "# " + re.sub(r"[\x00-\x1f\x7f]", " ", str(text))


def _clock(s: int) -> str:
    return f"{s // 3600:02d}:{s % 3600 // 60:02d}"


def _grid_toml(g: Grid) -> str:
    return f"{{ min = {g.min_m:g}, max = {g.max_m:g}, step = {g.step_m:g} }}"


def _demand(history: Path, out_dir: Path, wn, info: NetworkInfo) -> tuple[list[str], list[Choice]]:
    """The ``[demand]`` table: the timestamp and flow columns found in the CSV's header."""
    import pandas as pd

    try:
        head = pd.read_csv(history, nrows=200)
    except Exception as exc:
        raise InputError(f"{history}: cannot read it as a CSV: {exc}") from None
    cols = list(head.columns)
    ts = next((c for c in cols if re.search(r"time|date", str(c), re.I)), None)
    if ts is None:
        for c in cols:
            if not pd.api.types.is_numeric_dtype(head[c]):
                parsed = pd.to_datetime(head[c], errors="coerce")
                if parsed.notna().all():
                    ts = c
                    break
    if ts is None:
        raise InputError(f"{history}: no timestamp column found (a column named like 'timestamp' "
                         f"or 'date', or holding dates); columns: {', '.join(map(str, cols))}")
    flowish = re.compile(r"flow|gpm|lps|l/s|m3|cmh|mgd|demand|consum|^q", re.I)
    numeric = [c for c in cols if c != ts and pd.api.types.is_numeric_dtype(head[c])]
    other = re.compile(r"press|psi|bar|level|head|temp|chlor|speed|status", re.I)
    flows = [c for c in numeric if flowish.search(str(c))] or [
        c for c in numeric if len(numeric) == 1 and not other.search(str(c))]
    skipped = [c for c in numeric if c not in flows]
    used: list[str] = []
    for j in info.demand_junctions:
        for d in wn.get_node(j).demand_timeseries_list:
            p = d.pattern_name or wn.options.hydraulic.pattern
            if p and p in info.patterns and p not in used:
                used.append(p)
    if not flows:
        raise InputError(f"{history}: no flow column found (numeric, named like flow, gpm, lps, "
                         f"m3 or demand); columns: {', '.join(map(str, cols))}")
    if not used:
        raise InputError(f"{info.path}: no junction demand follows a pattern, so a history has "
                         "nothing to drive")
    mapping: dict[str, list[str]] = {}
    for c in flows:
        hit = [p for p in used if re.search(rf"(^|[^A-Za-z0-9]){re.escape(p)}([^A-Za-z0-9]|$)", str(c))
               and len(p) > 1]
        if hit:
            mapping[str(c)] = hit
    ch = []
    if not mapping:
        mapping[str(flows[0])] = used
        why = (f"one flow column, taken as the total demand: it drives every demand pattern "
               f"({', '.join(used)})" if len(flows) == 1 else
               f"no column name names a pattern: the first flow column drives every demand "
               f"pattern; the others are listed commented out")
    else:
        why = "columns matched to the patterns they name"
    ch.append(Choice("[demand]", ", ".join(f"{c} -> {'/'.join(p)}" for c, p in mapping.items()), why))
    if skipped:
        ch.append(Choice("[demand] skipped", ", ".join(map(str, skipped)), "numeric but not named "
                         "like a flow"))
    rel = Path(os.path.relpath(history.resolve(), out_dir.resolve())).as_posix()
    lines = ["[demand]", _c("EDIT: check the columns and the historian's time zone"),
             f"history = {_s(rel)}", f"timestamp = {_s(ts)}",
             'timezone = "UTC"  # EDIT: the time zone of the timestamps (IANA name)',
             "columns = ["]
    for c, pats in mapping.items():
        lines.append(f"  {{ column = {_s(c)}, patterns = [{', '.join(_s(p) for p in pats)}] }},")
    for c in flows:
        if str(c) not in mapping:
            lines.append("  " + _c(f"{{ column = {_s(c)}, patterns = [...] }},"))
    lines += ["]", 'select = "representative"', "window_days = 28", "scenarios = 7",
              'objective = "mean"', ""]
    return lines, ch


def render_toml(prop: Proposal, out: Path, history: Path | None = None) -> tuple[str, list[Choice]]:
    """The commented site TOML of a proposal, to be written at ``out``."""
    info = prop.info
    out_dir = out.parent
    rel = Path(os.path.relpath(info.path.resolve(), out_dir.resolve())).as_posix()
    name = re.sub(r"[^A-Za-z0-9_-]+", "-", info.path.stem).strip("-").lower() or "site"
    L = [_c(f"Site configuration written by 'wdn-control init' for {info.path.name}."),
         _c("Values are SI: thresholds, pressures and levels are metres of head "
            f"(the INP is in {info.flow_units}; exports convert)."),
         _c("Lines marked EDIT need your values; the rest runs as it is."), ""]
    L += ["[site]", f"name = {_s(name)}", f"network = {_s(rel)}", 'currency = "EUR"  # EDIT', ""]
    L += ["[tariff]", _c("EDIT: an EXAMPLE time-of-use tariff, currency per kWh; put your own."),
          "blocks = ["]
    for b in prop.tariff.blocks:
        L.append(f'  {{ start = "{_clock(b.start_s)}", end = "{_clock(b.end_s)}", price = {b.price:g} }},')
    L += ["]", "demand_charge = 0.0  # EDIT: currency per kW of the day's peak pump power", ""]
    f = prop.feasibility
    why = {c.subject: c.why for c in prop.choices}
    L += ["[feasibility]", _c("Calibrated on today's control: today's control is feasible "
                              "under these limits (checked by init)."),
          f"service_pressure_m = {f.service_pressure_m:g}  " + _c(why.get("service_pressure_m", "")),
          "calibrate = true",
          f"tank_end_tolerance_m = {f.tank_end_tolerance_m:g}  " + _c(why.get("tank_end_tolerance_m", "")),
          f"tank_min_margin_m = {f.tank_min_margin_m:g}  " + _c(why.get("tank_min_margin_m", ""))]
    if f.max_starts_per_day is not None:
        L.append(f"max_starts_per_day = {f.max_starts_per_day}  " + _c(why.get("max_starts_per_day", "")))
    L.append("")
    for pl in prop.pumps:
        block = [f"[[pumps]]", f"id = {_s(pl.pump)}"]
        if pl.sensor is not None and pl.grids is not None:
            block.append(f"sensor = {_s(pl.sensor)}  " + _c(f"{pl.sensor_kind}"))
            if pl.bypass:
                block.append(f"bypass = [{', '.join(_s(b) for b in pl.bypass)}]  "
                             + _c("switched by today's controls on the same node"))
            block.append("periods = [")
            for per in DEFAULT_PERIODS:
                block.append(f'  {{ name = "{per.name}", start = "{_clock(per.start_s)}", '
                             f'end = "{_clock(per.end_s)}" }},')
            block.append("]")
            block.append(f"lower = {_grid_toml(pl.grids.lower)}")
            block.append(f"upper = {_grid_toml(pl.grids.upper)}")
        head = [_c(f"Pump {pl.pump}: {pl.why}.")]
        if pl.range_m is not None:
            head.append(_c(f"Its sensor covers {metres(pl.range_m[0])} to {metres(pl.range_m[1])} today; "
                           f"grids: {pl.grids.why if pl.grids else '-'}."))
        if pl.controlled:
            L += head + block + [""]
        else:
            L += head + [_c("It keeps today's control. Uncomment to put it under threshold "
                            "control.")]
            if pl.grids is not None:
                L += ["# " + x for x in block]
            L.append("")
    L += ["[optimizer]", "initial_design = 10", "budget = 200", 'acquisition = "ei"', "seed = 1",
          'mode = "discrete"', ""]
    ch: list[Choice] = []
    if history is not None:
        lines, ch = _demand(history, out_dir, load_model(info.path), info)
        L += lines
    L += ["[execution]", 'executor = "processes"  # local worker processes; "serial" for one',
          "workers = 0  # 0: one per CPU core", ""]
    return "\n".join(L), ch


def init_site(network: str | Path, out: str | Path | None = None, history: str | Path | None = None,
              sensors: str = "auto") -> InitResult:
    """Propose a site for ``network`` and write its TOML (``out`` None: text only).

    Raises
    ------
    NetworkError, InputError
        the INP or the history cannot be read.
    """
    from wdn_control.fileio import write_atomic

    prop = propose(network, sensors)
    target = Path(out) if out is not None else Path(network).with_name("site.toml")
    hist = Path(history) if history is not None else None
    if hist is not None and not hist.is_file():
        raise InputError(f"{hist}: history file not found")
    text, ch = render_toml(prop, target, hist)
    prop = replace(prop, choices=prop.choices + tuple(ch))
    path = write_atomic(target, text) if out is not None else None
    return InitResult(path, text, prop)
