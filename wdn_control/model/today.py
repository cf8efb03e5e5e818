"""Today's control as thresholds: where a pump's INP controls are a level (or pressure)
hysteresis on one node, they are a point of the search space (a known-feasible start).

A pump run by ``LINK P OPEN IF NODE T BELOW a`` and ``LINK P CLOSED IF NODE T ABOVE b``
(``a < b``; or ``LINK P 1`` and ``LINK P 0``, speed settings that open and close it) is
exactly the threshold control ``on_below = a``, ``off_above = b`` with ``T`` as sensor,
in every period of the day; so is a pump run by the two rules ``IF TANK T
LEVEL BELOW a THEN PUMP P STATUS IS OPEN`` and ``... ABOVE b THEN ... CLOSED`` (one
condition each, perhaps guarded by ``AND PUMP P STATUS IS CLOSED``/``OPEN``; no ELSE), which EPANET checks at its rule step rather than at the exact
crossing (``init``'s replay says how much that changes). A pump that no control or rule switches and
that starts open runs all day: on a tank it is the pair whose OFF level lies above the
tank's top (never reached), its ON the highest level a band below it.

A pump run by a daily timer (``LINK P OPEN AT CLOCKTIME 10 PM`` and ``... CLOSED AT
CLOCKTIME 6 AM``, ``AT TIME`` controls that repeat every day, or rules that read the
clock alone, ``IF SYSTEM CLOCKTIME >= 6 AM AND SYSTEM CLOCKTIME < 10 PM THEN PUMP P
STATUS IS CLOSED ELSE PUMP P STATUS IS OPEN``) is a point of the space
where each of its periods lies wholly within a stretch the timer holds it ON or OFF
(``init`` splits the tariff's periods at the timer's clock times) and its tank's grids
reach past the tank's range: in an ON period, ON below a level above the tank's top (it
starts at once and never stops); in an OFF period, ON below a level at or under its
bottom (never reached) and OFF above the lowest level a band over that (it stops at
once).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import wntr
from wntr.network.controls import (
    AndCondition,
    Comparison,
    Control,
    OrCondition,
    Rule,
    SimTimeCondition,
    TimeOfDayCondition,
)

from wdn_control.model.inpcompat import read_network
from wdn_control.model.network import control_actions
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.sensors import FINE_STEP_M, fit_step, reachable_pair
from wdn_control.model.tariff import DAY_S

_BELOW = (Comparison.lt, Comparison.le)
_ABOVE = (Comparison.gt, Comparison.ge)


@dataclass(frozen=True)
class TodayThresholds:
    """A pump's current control read as a threshold pair (m at ``sensor``)."""

    pump: str
    sensor: str
    sensor_is_tank: bool
    on_below_m: float
    off_above_m: float


def _status_value(value: object) -> int | None:
    try:
        return int(value)  # LinkStatus: 0 closed, 1 open
    except (TypeError, ValueError):
        return None


def switched_to(action: object) -> int | None:
    """The status (1 open, 0 closed) an action sets on a pump, or None where it sets
    something else. A speed setting of 0 closes a pump and one of 1 opens it at its own
    speed, as EPANET runs ``LINK P 0`` and ``LINK P 1`` (WNTR reads them as a base speed),
    where the pump's speed is 1; any other speed is not a threshold control's ON."""
    link, attr = action.target()
    if attr == "status":
        return _status_value(action._value)
    if attr == "base_speed" and getattr(link, "link_type", "") == "Pump":
        v = float(action._value)
        if v == 0.0:
            return 0
        if v == 1.0 and float(getattr(link, "base_speed", 1.0)) == 1.0:
            return 1
    return None


def _unguarded(cond: object, pump: str, status: int | None) -> object:
    """``cond`` without a guard on the pump's own status: ``IF level < a AND PUMP P STATUS
    IS CLOSED THEN P OPEN`` acts as ``IF level < a THEN P OPEN`` (opening an open pump
    changes nothing), as SCADA-style rules write it. Any other condition is returned as
    it is."""
    if not isinstance(cond, AndCondition):
        return cond
    parts = (cond._condition_1, cond._condition_2)
    for k, g in enumerate(parts):
        src = getattr(g, "_source_obj", None)
        if (getattr(g, "_source_attr", None) == "status" and src is not None and src.name == pump
                and getattr(g, "_relation", None) == Comparison.eq and status is not None
                and _status_value(getattr(g, "_threshold", None)) == 1 - status):
            return parts[1 - k]
    return cond


def today_thresholds(wn: wntr.network.WaterNetworkModel, pump: str) -> TodayThresholds | None:
    """The pump's simple controls as ``on_below``/``off_above`` (m), or None.

    A pump that a control opens below a tank level and none closes (it stops when EPANET
    finds the tank full) is read with its OFF level one grid step above the tank's top;
    one that a control closes above a tank level and none opens again, with its ON level
    one step below the tank's bottom (never reached: once stopped, it stays stopped).
    None when the pump's controls are not exactly one OPEN-below and one CLOSED-above
    condition on the level of one tank (or the pressure of one junction), with the ON
    level below the OFF level, each a simple control or a rule of one condition (and at
    most a guard on the pump's own status) and no ELSE -- e.g. clock-time controls, rules
    that combine other conditions, or several sensors.
    """
    on: list[tuple[str, str, float]] = []
    off: list[tuple[str, str, float]] = []
    for _, ctl in wn.controls():
        acts = [a for a in control_actions(ctl) if a.target()[0].name == pump]
        if not acts:
            continue
        simple = isinstance(ctl, Control) or (isinstance(ctl, Rule) and not ctl._else_actions)
        status = switched_to(acts[0]) if len(acts) == 1 else None
        if not simple or status is None:
            return None
        cond = _unguarded(ctl.condition, pump, status)
        src, attr = getattr(cond, "_source_obj", None), getattr(cond, "_source_attr", None)
        rel, value = getattr(cond, "_relation", None), getattr(cond, "_threshold", None)
        if src is None or attr not in ("level", "pressure") or value is None:
            return None
        if status == 1 and rel in _BELOW:
            on.append((src.name, attr, float(value)))
        elif status == 0 and rel in _ABOVE:
            off.append((src.name, attr, float(value)))
        else:
            return None
    if len(on) == 1 and not off and on[0][1] == "level":  # stopped only by a full tank
        off = [(on[0][0], "level", _beyond(wn.get_node(on[0][0]), top=True))]
    if len(off) == 1 and not on and off[0][1] == "level":  # once stopped, never restarted
        on = [(off[0][0], "level", _beyond(wn.get_node(off[0][0]), top=False))]
    if len(on) != 1 or len(off) != 1 or on[0][:2] != off[0][:2] or not on[0][2] < off[0][2]:
        return None
    (sensor, attr, lo), (_, _, hi) = on[0], off[0]
    return TodayThresholds(pump, sensor, attr == "level", lo, hi)


def _beyond(tank: object, top: bool) -> float:
    """A level one grid step above the tank's top, or below its bottom but not below 0 (m):
    a threshold there is never reached (EPANET keeps a tank's level within its minimum and
    maximum, and an ON threshold switches below its level, not at it)."""
    lo, hi = float(tank.min_level), float(tank.max_level)
    step = fit_step(hi - lo, FINE_STEP_M)
    # below the bottom, never below 0 m: a level is never below its minimum, nor ``<`` 0
    return round(hi + step, 9) if top else round(max(lo - step, 0.0), 9)


def _clock_condition(cond: object, start: float) -> "Callable[[float], bool] | None":
    """A rule's condition as a test of the run's time ``t`` (s after its start), where it
    reads the clock alone (``SYSTEM CLOCKTIME`` every day, ``SYSTEM TIME``, joined by AND
    and OR) at whole minutes; None where it reads anything else."""
    if isinstance(cond, (AndCondition, OrCondition)):
        a = _clock_condition(cond._condition_1, start)
        b = _clock_condition(cond._condition_2, start)
        if a is None or b is None:
            return None
        if isinstance(cond, AndCondition):
            return lambda t: a(t) and b(t)
        return lambda t: a(t) or b(t)
    rel = getattr(cond, "_relation", None)
    if rel not in (Comparison.eq, *_BELOW, *_ABOVE):
        return None
    value = float(getattr(cond, "_threshold", math.nan))
    if not math.isfinite(value) or value % 60:  # played on the minute: a time off it is not a timer's
        return None
    if isinstance(cond, TimeOfDayCondition) and cond._repeat is True and not cond._first_day:
        return lambda t: bool(rel((start + t) % DAY_S, value))
    if isinstance(cond, SimTimeCondition) and not cond._repeat:
        return lambda t: bool(rel(t, value))
    return None


def daily_timer(wn: wntr.network.WaterNetworkModel, pump: str) -> tuple[tuple[int, int], ...] | None:
    """The clock-time stretches ``[start_s, end_s)`` (s after midnight; one that runs across
    midnight ends before it starts) in which a daily timer holds the pump ON, or None
    where its controls are not one.

    A timer: every control that switches the pump sets its status at a time (``AT
    TIME``, seconds after the start, or ``AT CLOCKTIME``, every day), and every rule that
    switches it reads the clock alone (``IF SYSTEM CLOCKTIME >= 6 AM AND SYSTEM
    CLOCKTIME < 10 PM THEN PUMP P STATUS IS CLOSED ELSE PUMP P STATUS IS OPEN``; an ``=``
    is an event, as ``AT``); the pump's status, played minute by minute from its initial
    one (the rules at every minute, after the controls of that minute), changes on whole
    minutes only, never two ways at one minute (EPANET's priorities would decide), and
    is the same at each clock minute of every day of the run (at least one: the tool
    runs a shorter INP for 24 h). None where the pump is ON all day or OFF all day, too.
    """
    t_opt = wn.options.time
    # the tool runs at least a day (a snapshot or a shorter INP is extended to 24 h)
    dur, start = max(float(t_opt.duration), DAY_S), float(t_opt.start_clocktime)
    if start % 60:
        return None
    events: dict[int, int] = {}  # minute of the run -> the status a control sets then
    rules: list[tuple[Callable[[float], bool], int | None, int | None]] = []
    for _, ctl in wn.controls():
        acts = [a for a in control_actions(ctl) if a.target()[0].name == pump]
        if not acts:
            continue
        if isinstance(ctl, Control):
            status = switched_to(acts[0]) if len(acts) == 1 else None
            cond = ctl.condition
            if status is None or getattr(cond, "_relation", None) != Comparison.eq:
                return None
            if isinstance(cond, SimTimeCondition) and not cond._repeat:
                times = [float(cond._threshold)]
            elif isinstance(cond, TimeOfDayCondition) and cond._repeat is True and not cond._first_day:
                times = list(np.arange((float(cond._threshold) - start) % DAY_S, dur, DAY_S))
            else:
                return None
            for te in (te for te in times if te < dur):
                if te % 60 or events.setdefault(int(te // 60), status) != status:
                    return None  # off the minute, or two statuses at once
            continue
        then = [a for a in ctl._then_actions if a.target()[0].name == pump]
        other = [a for a in (ctl._else_actions or []) if a.target()[0].name == pump]
        if len(then) > 1 or len(other) > 1 or len(acts) != len(control_actions(ctl)):
            return None  # a rule that also switches other links is not this pump's timer
        s_then = switched_to(then[0]) if then else None
        s_else = switched_to(other[0]) if other else None
        test = _clock_condition(ctl.condition, start)
        if test is None or (then and s_then is None) or (other and s_else is None):
            return None
        rules.append((test, s_then, s_else))
    if not events and not rules:
        return None
    minutes = int(dur // 60)
    s = int(_status_value(wn.get_link(pump).initial_status) == 1)
    played = np.empty(minutes, int)
    for k in range(minutes):
        s = events.get(k, s)
        now = {st for test, a, b in rules if (st := a if test(60.0 * k) else b) is not None}
        if len(now) > 1 or (now and k in events and now != {events[k]}):
            return None
        s = now.pop() if now else s
        played[k] = s
    day = np.full(1440, -1)
    first = int(start // 60)
    for k, st in enumerate(played):
        m = (first + k) % 1440
        if day[m] not in (-1, st):
            return None
        day[m] = st
    if (day < 0).any() or day.min() == day.max():
        return None
    on: list[tuple[int, int]] = []
    for m in np.flatnonzero(day == 1):
        a = int(m) * 60
        if on and on[-1][1] == a:
            on[-1] = (on[-1][0], a + 60)
        else:
            on.append((a, a + 60))
    if len(on) > 1 and on[0][0] == 0 and on[-1][1] == DAY_S:  # one stretch across midnight
        on = [(on[-1][0], on[0][1]), *on[1:-1]]
    return tuple(on)


def timer_runs(on: tuple[tuple[int, int], ...], clock_s: int) -> bool:
    """Whether a daily timer's ON stretches (:func:`daily_timer`) hold the pump ON at
    ``clock_s`` (s after midnight)."""
    return any(a <= clock_s < b if a < b else (clock_s >= a or clock_s < b) for a, b in on)


def timer_pair(on: bool, lower: np.ndarray, upper: np.ndarray, gap: float,
               min_level_m: float, max_level_m: float) -> tuple[float, float] | None:
    """The thresholds (m) that hold a tank-sensed pump ON (``on``) or OFF for a whole
    period whatever its status when the period starts, on grids ``lower``/``upper``.

    ON: ON below the lowest lower level above the tank's top (every level is below it)
    and OFF above the lowest upper level a ``gap`` over that (never reached). OFF: ON
    below the highest lower level at or under the tank's minimum (never reached) and OFF
    above the lowest upper level a ``gap`` over that. None where the grids do not reach.
    """
    lo = lower[lower > max_level_m + 1e-9] if on else lower[lower <= min_level_m + 1e-9]
    if not lo.size:
        return None
    a = float(lo[0] if on else lo[-1])
    up = upper[upper >= a + gap - 1e-9]
    return (a, float(up[0])) if up.size else None


def _timer(wn: wntr.network.WaterNetworkModel, space: ThresholdSpace, j: int,
           timers: dict[str, tuple[tuple[int, int], ...] | None]) -> TodayThresholds | None:
    """Pair ``j``'s thresholds that act as its pump's daily timer in pair ``j``'s period,
    where the period lies wholly within one stretch of the timer; else None."""
    q = space.pairs[j]
    if q.pump not in timers:
        timers[q.pump] = daily_timer(wn, q.pump)
    on = timers[q.pump]
    if on is None or not q.sensor_is_tank:
        return None
    per = q.period
    if per.whole_day:
        return None
    length = (per.end_s - per.start_s) % DAY_S
    inside = [timer_runs(on, (per.start_s + k * 60) % DAY_S) for k in range(length // 60)]
    if len(set(inside)) != 1:
        return None
    tank = wn.get_node(q.sensor)
    pair = timer_pair(inside[0], np.asarray(space.levels[j], float),
                      np.asarray(space.levels[j + space.tau], float), float(space.gaps[j]),
                      float(tank.min_level), float(tank.max_level))
    return None if pair is None else TodayThresholds(q.pump, q.sensor, True, *pair)


def today_point(space: ThresholdSpace,
                wn: wntr.network.WaterNetworkModel | str | Path) -> np.ndarray | None:
    """Today's control as a decision vector of ``space`` (m), or None where it is not one.

    ``wn`` is the network's model or its INP path. It is one when every controlled pump's
    controls translate
    (:func:`today_thresholds`) onto the sensor the site configures for it; the values
    are today's in every period, whether or not they fall on the grid, but for a tank
    level beyond the tank's range, taken as the level that acts the same just beyond it
    (:func:`~wdn_control.model.sensors.reachable_pair`, at the grid's step).
    """
    if not isinstance(wn, wntr.network.WaterNetworkModel):
        wn = read_network(wn)
    x = np.empty(space.dim)
    cache: dict[str, TodayThresholds | None] = {}
    timers: dict[str, tuple[tuple[int, int], ...] | None] = {}
    for j, q in enumerate(space.pairs):
        if q.pump not in cache:
            cache[q.pump] = today_thresholds(wn, q.pump)
        t = cache[q.pump]
        if t is None:
            t = _always_on(wn, space, j)
        timed = t is None  # a daily timer's pair is at the grids' ends by design
        if timed:
            t = _timer(wn, space, j, timers)
        if t is None or t.sensor != q.sensor or t.sensor_is_tank != q.sensor_is_tank:
            return None
        pair = (t.on_below_m, t.off_above_m)
        if t.sensor_is_tank and not timed:  # a level beyond the tank's range, as its grid takes it
            tank, lv = wn.get_node(t.sensor), np.asarray(space.levels[j + space.tau], float)
            if lv.size > 1:
                pair = reachable_pair(pair, tank.min_level, tank.max_level, float(lv[1] - lv[0]))
        x[j], x[j + space.tau] = pair
    return x


def always_on(wn: wntr.network.WaterNetworkModel, pump: str) -> bool:
    """No control or rule switches the pump and it starts open: it runs all day."""
    for _, ctl in wn.controls():
        if any(a.target()[0].name == pump for a in control_actions(ctl)):
            return False
    return _status_value(wn.get_link(pump).initial_status) == 1


def _always_on(wn: wntr.network.WaterNetworkModel, space: ThresholdSpace, j: int) -> TodayThresholds | None:
    """Pair ``j``'s thresholds that keep its pump ON all day, where its pump runs all day
    today on a tank whose top level its OFF grid reaches above; else None."""
    q = space.pairs[j]
    if not q.sensor_is_tank or not always_on(wn, q.pump):
        return None
    up = np.asarray(space.levels[j + space.tau], float)
    if up[-1] <= wn.get_node(q.sensor).max_level:
        return None
    lo = np.asarray(space.levels[j], float)
    ok = lo[lo <= up[-1] - space.gaps[j] + 1e-6]
    if not ok.size:
        return None
    return TodayThresholds(q.pump, q.sensor, True, float(ok[-1]), float(up[-1]))
