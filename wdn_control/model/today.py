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
CLOCKTIME 6 AM``, or ``AT TIME`` controls that repeat every day) is a point of the space
where each of its periods lies wholly within a stretch the timer holds it ON or OFF
(``init`` splits the tariff's periods at the timer's clock times) and its tank's grids
reach past the tank's range: in an ON period, ON below a level above the tank's top (it
starts at once and never stops); in an OFF period, ON below a level at or under its
bottom (never reached) and OFF above the lowest level a band over that (it stops at
once).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import wntr
from wntr.network.controls import (
    AndCondition,
    Comparison,
    Control,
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


def daily_timer(wn: wntr.network.WaterNetworkModel, pump: str) -> tuple[tuple[int, int], ...] | None:
    """The clock-time stretches ``[start_s, end_s)`` (s after midnight; one that runs across
    midnight ends before it starts) in which a daily timer holds the pump ON, or None
    where its controls are not one.

    A timer: every control that switches the pump is a simple control setting its status
    at a time (``AT TIME``, seconds after the start, or ``AT CLOCKTIME``, every day); no
    rule switches it; every event falls on a whole minute; and each day of the run (at
    least one: the tool runs a shorter INP for 24 h) switches it at the same clock times
    to the same status, the first day starting from the pump's initial status. None
    where the pump is ON all day or OFF all day, too.
    """
    t_opt = wn.options.time
    # the tool runs at least a day (a snapshot or a shorter INP is extended to 24 h)
    dur, start = max(float(t_opt.duration), DAY_S), float(t_opt.start_clocktime)
    events: list[tuple[float, int]] = []  # (s after the start, status)
    for _, ctl in wn.controls():
        acts = [a for a in control_actions(ctl) if a.target()[0].name == pump]
        if not acts:
            continue
        status = switched_to(acts[0]) if len(acts) == 1 else None
        if not isinstance(ctl, Control) or status is None:
            return None
        cond = ctl.condition
        if status not in (0, 1) or getattr(cond, "_relation", None) != Comparison.eq:
            return None
        if isinstance(cond, SimTimeCondition) and not cond._repeat:
            times = [float(cond._threshold)]
        elif isinstance(cond, TimeOfDayCondition) and cond._repeat is True and not cond._first_day:
            first = (float(cond._threshold) - start) % DAY_S
            times = list(np.arange(first, dur, DAY_S))
        else:
            return None
        events += [(t, status) for t in times if t < dur]
    if not events or any((start + t) % 60 for t, _ in events):
        return None
    events.sort()
    if any(a[0] == b[0] and a[1] != b[1] for a, b in zip(events, events[1:])):
        return None  # two statuses at once: EPANET's priority decides, not a timer

    def status_at(t: float) -> int:
        s = _status_value(wn.get_link(pump).initial_status)
        for te, se in events:
            if te > t:
                break
            s = se
        return int(s == 1)

    edges = sorted({0, *(int(round(start + t)) % DAY_S for t, _ in events)})
    bounds = [*edges, DAY_S]
    on: list[tuple[int, int]] = []
    for a, b in zip(bounds, bounds[1:]):
        mid = 0.5 * (a + b)  # the stretch's middle, every day the run covers it
        seen = {status_at(t) for t in np.arange((mid - start) % DAY_S, dur, DAY_S)}
        if len(seen) != 1:
            return None
        if seen == {1}:
            if on and on[-1][1] == a:
                on[-1] = (on[-1][0], b)
            else:
                on.append((a, b))
    if len(on) > 1 and on[0][0] == 0 and on[-1][1] == DAY_S:  # one stretch across midnight
        on = [(on[-1][0], on[0][1]), *on[1:-1]]
    if not on or on == [(0, DAY_S)]:
        return None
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
