"""The multi-day check: a rule set and today's control run for several consecutive days,
tanks carried over from one day to the next.

A day-by-day evaluation starts every day from the INP's initial tank levels, so rules
that end each day a little lower look as good as rules that do not. Here one EPANET run
covers ``days`` days (the project's :class:`Simulator` on the INP text made ``days`` × 24 h
long): the demand patterns of the scenarios, cycled in order (heaviest first), are
concatenated into one ``days``-day pattern per mapped demand pattern, written into the
text; the tariff pattern and the patterns no scenario maps repeat as EPANET repeats them.

Controls written ``AT TIME t`` (elapsed time: they fire once) would act on the first day
only, so they are converted to ``AT CLOCKTIME`` (start clock + t, modulo 24 h), which
fires every day; identical converted lines are kept once (Net3's week-long pump 10
schedule becomes its daily schedule). The learned thresholds follow the clock already
(their periods are enabled by clock time, every day).

The drift of a tank is the least-squares slope (m/day) of its level at the start and at
the end of every day (``days + 1`` points); the mean daily cost is the energy cost over
the run divided by ``days``, plus the demand charge on each day's peak, averaged, plus
the value of the water the tanks end the run short of their start (simulation/storage.py,
priced as on the first scenario), divided by ``days``.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wdn_control.formats.inpfile import InpText, write_inp
from wdn_control.model.config import SiteConfig
from wdn_control.model.demand import DemandScenario
from wdn_control.model.network import NetworkInfo
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.tariff import DAY_S
from wdn_control.simulation.simulator import STEP_LIMIT, Simulator
from wdn_control.simulation.storage import NO_STORAGE, StoragePrices

DAYS = 7
MAX_DRIFT_M_PER_DAY = 0.1  # the default of [nightly] max_drift_m_per_day


def drift_refusal(md: Mapping[str, Any], max_drift: float = MAX_DRIFT_M_PER_DAY,
                  currency: str = "", check_cost: bool = True) -> str | None:
    """Why the multi-day check refuses the rules, or None.

    A tank drifts down when the least-squares slope of its day-start levels over the
    check is below ``-max_drift`` (m/day) -- or, where the baseline drifts down too, below
    the baseline's slope less ``max_drift``: the rules may not empty a tank faster than
    the control they replace. A check that did not run to its end refuses too, and so
    do rules that cost more than the baseline over the check (with ``check_cost``: not
    when the baseline is unsafe, where any safe rules are better than it).

    Parameters
    ----------
    md : ``run.json``'s ``multiday`` entry (:meth:`MultiDayCheck.to_json`); empty: no check.
    max_drift : m/day.
    """
    if not md:
        return None
    if not md.get("completed", True):
        return f"the {md.get('days')}-day check did not run to its end ({md.get('error') or 'failed'})"
    base = md.get("baseline_drift_m_per_day") or {}
    bad = []
    for tank, v in sorted((md.get("drift_m_per_day") or {}).items()):
        floor = min(0.0, float(base.get(tank, 0.0))) - max_drift
        if v is not None and v < floor:
            bad.append(f"tank {tank} {v:+.3f} m/day (limit {floor:+.3f})")
    if bad:
        return (f"over the {md.get('days')}-day check the tanks drift down: " + ", ".join(bad))
    b, o = md.get("baseline_mean_cost"), md.get("best_mean_cost")
    if check_cost and b is not None and o is not None and o > b:
        return (f"over the {md.get('days')}-day check the rules cost more ({o:.2f} against {b:.2f} "
                f"{currency}/day)")
    return None


_AT_TIME = re.compile(r"^(?P<head>\s*(?:LINK|PUMP|PIPE|VALVE)?\s*\S+\s+\S+(?:\s+\S+)?\s+AT\s+)TIME\s+"
                      r"(?P<t>[0-9.:]+)(?P<unit>\s+(?:SEC|MIN|HOURS?|DAYS?|AM|PM))?\s*(?P<rest>;.*)?$",
                      re.I)


def _seconds(token: str, unit: str | None) -> float:
    """An EPANET time token (decimal hours or h:mm[:ss], optional unit) in seconds."""
    if ":" in token:
        parts = [float(x) for x in token.split(":")] + [0.0, 0.0]
        return parts[0] * 3600 + parts[1] * 60 + parts[2]
    v = float(token)
    u = (unit or "").strip().upper()
    return v * {"SEC": 1, "MIN": 60, "DAY": 86400, "DAYS": 86400}.get(u, 3600)


def clock_controls(text: str, start_clock_s: int = 0) -> tuple[str, int]:
    """The INP text with its ``AT TIME`` controls converted to ``AT CLOCKTIME``.

    Returns
    -------
    text, converted : the new text and how many controls were converted.
    """
    head, sep, rest = text.partition("[CONTROLS]\n")
    if not sep:
        return text, 0
    body, nxt, tail = rest.partition("\n[")
    out, seen, n = [], set(), 0
    for line in body.splitlines():
        m = _AT_TIME.match(line)
        if m is None:
            out.append(line)
            continue
        n += 1
        c = int(round(start_clock_s + _seconds(m.group("t"), m.group("unit")))) % DAY_S
        new = f"{m.group('head')}CLOCKTIME {c // 3600:02d}:{c % 3600 // 60:02d}:{c % 60:02d}"
        key = " ".join(new.upper().split())
        if key not in seen:
            seen.add(key)
            out.append(new)
    return head + sep + "\n".join(out) + "\n" + nxt + tail, n


def with_duration(text: str, seconds: int) -> str:
    """The INP text with ``[TIMES] DURATION`` set (h:mm)."""
    line = f"DURATION             {seconds // 3600}:{seconds % 3600 // 60:02d}"
    new, k = re.subn(r"^\s*DURATION\s+.*$", line, text, count=1, flags=re.I | re.M)
    if k:
        return new
    return text.replace("[TIMES]\n", f"[TIMES]\n{line}\n", 1)


@dataclass(frozen=True)
class MultiDayRun:
    """One control over consecutive days: cost, tank trajectories, drift."""

    label: str
    completed: bool
    error: str
    mean_daily_cost: float
    daily_cost: tuple[float, ...]
    times_h: tuple[float, ...] = ()  # hourly samples, h from the start
    tanks_m: Mapping[str, tuple[float, ...]] = field(default_factory=dict)  # at times_h
    day_levels_m: Mapping[str, tuple[float, ...]] = field(default_factory=dict)  # 00:00 of days 0..n
    drift_m_per_day: Mapping[str, float] = field(default_factory=dict)
    converted_controls: int = 0
    storage_value: float = 0.0  # the run's end-minus-start stored water, valued (currency)
    n_steps: int = 0  # hydraulic steps of the run


def drift(levels: Sequence[float]) -> float:
    """Least-squares slope of levels sampled once a day, m/day."""
    y = np.asarray(levels, float)
    return float(np.polyfit(np.arange(y.size, dtype=float), y, 1)[0])


def _patterns(text: str) -> dict[str, list[float]]:
    """The ``[PATTERNS]`` section of an INP text: id -> multipliers."""
    _, sep, rest = text.partition("[PATTERNS]\n")
    out: dict[str, list[float]] = {}
    for line in rest.partition("\n[")[0].splitlines():
        body = line.split(";", 1)[0].split()
        if len(body) >= 2:
            out.setdefault(body[0], []).extend(float(v) for v in body[1:])
    return out


def scenario_days(sc: DemandScenario, pattern_step_s: int) -> int:
    """How many days a scenario's patterns cover (a run of consecutive days: several)."""
    n_day = DAY_S // pattern_step_s
    return max([1] + [-(-len(v) // n_day) for v in sc.patterns.values()])


def week_patterns(text: str, scenarios: Sequence[DemandScenario], days: int,
                  pattern_step_s: int) -> dict[str, list[float]]:
    """Per mapped demand pattern, the multipliers of ``days`` days: the scenarios' days in
    order (a scenario of one day gives one, a run of consecutive days each of its days),
    cycled; a scenario that does not map a pattern uses the INP's multipliers of that day."""
    n_day = DAY_S // pattern_step_s
    orig = _patterns(text)
    seq = [(sc, k) for sc in scenarios for k in range(scenario_days(sc, pattern_step_s))]
    out = {}
    for pid in sorted({pid for s in scenarios for pid in s.patterns}):
        base = np.asarray(orig.get(pid) or [1.0], float)
        parts = []
        for d in range(days):
            sc, k = seq[d % len(seq)]
            v = np.asarray(sc.patterns[pid], float) if pid in sc.patterns else None
            parts.append(v[(k * n_day + np.arange(n_day)) % v.size] if v is not None
                         else base[(d * n_day + np.arange(n_day)) % base.size])
        out[pid] = np.concatenate(parts).tolist()
    return out


def _with_patterns(text: str, patterns: Mapping[str, Sequence[float]]) -> str:
    head, sep, rest = text.partition("[PATTERNS]\n")
    body, nxt, tail = rest.partition("\n[")
    keep = [ln for ln in body.splitlines() if ln.split(";", 1)[0].split()[:1] not in ([p] for p in patterns)]
    for pid, vals in patterns.items():
        keep += [f"{pid:<16} " + " ".join(f"{v:.6g}" for v in vals[i:i + 6]) for i in range(0, len(vals), 6)]
    return head + sep + "\n".join(keep) + "\n" + nxt + tail


def horizon_text(inp: InpText, info: NetworkInfo, days: int) -> InpText:
    """A one-day INP text (and its rule slots) run for ``days`` days: the duration, and
    ``AT TIME`` controls as clock time (the threshold controls come first in
    ``[CONTROLS]``, so their slots keep their places); the demand patterns are the
    scenarios', set in memory per run."""
    if days == 1:
        return inp
    text, _ = clock_controls(inp.text, info.start_clock_s)
    text = text.replace(", 24 h, tariff in [ENERGY]", f", {days} days, tariff in [ENERGY]", 1)  # the title
    return InpText(with_duration(text, days * DAY_S), inp.slots)


def week_text(text: str, info: NetworkInfo, scenarios: Sequence[DemandScenario],
              days: int = DAYS) -> tuple[str, int]:
    """A one-day INP text made a ``days``-day one: duration, ``AT TIME`` controls as clock
    time, the scenarios' demand patterns concatenated.

    Returns
    -------
    text, converted : the INP text and how many controls were converted to clock time.
    """
    text, converted = clock_controls(text, info.start_clock_s)
    text = with_duration(text, days * DAY_S)
    return _with_patterns(text, week_patterns(text, scenarios, days, info.pattern_step_s)), converted


def run_days(inp: InpText, info: NetworkInfo, scenarios: Sequence[DemandScenario], label: str,
             demand_charge: float = 0.0, days: int = DAYS,
             storage: StoragePrices = NO_STORAGE, max_steps: int | None = None) -> MultiDayRun:
    """Run one control (its one-day INP text) for ``days`` consecutive days.

    Parameters
    ----------
    inp : the one-day INP (the evaluator's, with the tariff and the control to check).
    info : the network.
    scenarios : the demand days, cycled.
    label : what the control is ("current control", "optimised").
    demand_charge : currency per kW of each day's peak pump power.
    days : how many days.
    storage : the price of each tank's stored water (currency/m³).
    max_steps : stop a run that takes more hydraulic steps (failed, too slow).
    """
    text, converted = week_text(inp.text, info, scenarios, days)
    with Simulator(InpText(text, inp.slots), info) as sim:
        run = sim.run(trace=True, max_steps=max_steps,
                      slow_reason=f", the control it is checked against takes {(max_steps or 0) // STEP_LIMIT}")
    if not run.completed or run.trace is None:
        why = run.error.text if run.error else "no trace"
        return MultiDayRun(label, False, why, float("nan"), (), converted_controls=converted,
                           n_steps=sim.last_steps)
    tr = run.trace
    t = tr.times_s.astype(float)
    kw = tr.pump_kw.sum(axis=1)
    dt = np.diff(t)
    price = sim.prices[((tr.times_s[:-1] + sim.pstart) // sim.pstep) % len(sim.prices)]
    day_of = (t[:-1] // DAY_S).astype(int)
    costs = []
    for d in range(days):
        sel = day_of == d
        e = float(np.sum(kw[:-1][sel] * dt[sel] / 3600.0 * price[sel]))
        peak = float(kw[:-1][sel].max()) if sel.any() else 0.0
        costs.append(e + demand_charge * peak)
    hours = np.arange(0, days * 24 + 1, dtype=float)
    tanks = {tid: tuple(np.round(np.interp(hours * 3600, t, tr.tank_level_m[:, i]), 4).tolist())
             for i, tid in enumerate(tr.tank_ids)}
    day_levels = {tid: tuple(v[::24]) for tid, v in tanks.items()}
    sv = storage.value(run) * run.days  # the whole run's, spread over its days below
    return MultiDayRun(label, True, "", float(np.mean(costs)) + sv / days, tuple(costs),
                       tuple(hours.tolist()), tanks, day_levels,
                       {tid: round(drift(v), 6) for tid, v in day_levels.items()}, converted, sv,
                       run.n_steps)


@dataclass(frozen=True)
class MultiDayCheck:
    """Today's control and the rules over the same consecutive days."""

    days: int
    baseline: MultiDayRun
    best: MultiDayRun

    def to_json(self) -> dict:
        """``run.json``'s ``multiday`` entry."""
        b, o = self.baseline, self.best
        return {"days": self.days, "baseline_label": b.label,
                "baseline_mean_cost": _num(b.mean_daily_cost), "best_mean_cost": _num(o.mean_daily_cost),
                "baseline_storage_value": _num(b.storage_value), "best_storage_value": _num(o.storage_value),
                "drift_m_per_day": dict(o.drift_m_per_day),
                "baseline_drift_m_per_day": dict(b.drift_m_per_day),
                "baseline_daily_cost": [_num(c) for c in b.daily_cost],
                "best_daily_cost": [_num(c) for c in o.daily_cost],
                "completed": b.completed and o.completed,
                "error": "; ".join(x for x in (b.error, o.error) if x),
                "controls_converted_to_clocktime": b.converted_controls,
                "times_h": list(o.times_h or b.times_h),
                "tanks_m": {tid: {"baseline": list(b.tanks_m.get(tid, ())), "best": list(v)}
                            for tid, v in o.tanks_m.items()}}


def _num(v: float) -> float | None:
    return None if v is None or not np.isfinite(v) else round(float(v), 4)


__all__ = ["DAYS", "clock_controls", "with_duration", "drift", "scenario_days", "week_patterns",
           "horizon_text", "week_text", "run_days",
           "MultiDayRun", "MultiDayCheck"]


def multiday_check(cfg: SiteConfig, info: NetworkInfo, space: ThresholdSpace, scenarios: Sequence[DemandScenario],
                   best_x: np.ndarray, baseline_x: np.ndarray | None = None,
                   baseline_label: str = "current control", days: int = DAYS,
                   inp_text: Callable[[np.ndarray | None], InpText] | None = None,
                   storage: StoragePrices = NO_STORAGE,
                   baseline_run: MultiDayRun | None = None) -> MultiDayCheck:
    """The rules ``best_x`` against the baseline (``baseline_x``, or the INP's current
    control when None) over ``days`` consecutive days of the cycled ``scenarios``.

    Parameters
    ----------
    cfg : the site config (tariff, controlled pumps).
    info : the network.
    space : the site's ThresholdSpace.
    scenarios : the demand days (cycled in this order).
    best_x, baseline_x : decision vectors, m.
    inp_text : the first day's INP of a vector (None: today's control), as the evaluator
        runs it (:meth:`Evaluator.inp_text`: the pumps' status at 00:00 included); default
        the rules alone.
    storage : the price of stored water (the first scenario's), so that the mean daily
        costs are storage-fair as every other cost.
    baseline_run : the baseline's days, when an earlier check of the same run has them.
    """
    first = scenarios[0].patterns

    def inp(x: np.ndarray | None) -> InpText:
        if inp_text is not None:
            return inp_text(None if x is None else np.asarray(x, float))
        if x is None:
            return write_inp(cfg, info, patterns=first)
        return write_inp(cfg, info, space=space, thresholds=space.to_set(np.asarray(x, float)), patterns=first)

    dc = cfg.tariff.demand_charge
    base = baseline_run or run_days(inp(baseline_x), info, scenarios, baseline_label, dc, days, storage)
    limit = STEP_LIMIT * base.n_steps if base.n_steps else None
    return MultiDayCheck(days, base, run_days(inp(best_x), info, scenarios, "optimised", dc, days,
                                              storage, limit))


__all__ += ["multiday_check", "drift_refusal", "MAX_DRIFT_M_PER_DAY"]
