"""``[[pumps]]``: each controlled pump, its sensor, its periods and its threshold grids."""

from __future__ import annotations

import re

import numpy as np

from wdn_control.model.config.keys import Key, keyed
from wdn_control.model.config.reader import TableReader
from wdn_control.model.config.records import (
    BAND_STEPS,
    DEFAULT_PERIODS,
    Grid,
    Period,
    PumpControl,
)
from wdn_control.model.tariff import DAY_S

MAX_GRID_LEVELS = 10_000  # levels per threshold grid: each is held and searched

PUMP_KEYS = keyed(
    Key("id", "string", "The pump's link id in the INP."),
    Key("sensor", "string", "The junction (thresholds on its pressure head) or tank (on its "
        "level above the tank's bottom) whose reading switches the pump.", None,
        none="the pump's discharge node"),
    Key("periods", "list", "Clock-time windows `{name, start, end}` that tile the day once; "
        "each has its own pair of thresholds.", None,
        none='"day" 06:00–23:00 and "night" 23:00–06:00 (`init` writes the tariff\'s edges)'),
    Key("lower", "table", "Grid `{min, max, step}` of the ON threshold: the pump starts when "
        "the sensor reads below it."),
    Key("upper", "table", "Grid `{min, max, step}` of the OFF threshold: the pump stops when "
        "the sensor reads above it."),
    Key("bypass", "list", "Links (pipes, valves) the pump's rules close while it runs and "
        "open when it stops, such as a bypass pipe.", []),
    Key("bypass_open_setting", "number", "The loss coefficient the bypass links (throttle "
        "control valves) are given when the pump stops, as today's rules set it; `init` "
        "writes it when today's rules do.", None, lo=0.0, none="fully open"),
    Key("lag_of", "string", "The lead pump of this pump's station (another listed pump on "
        "the same sensor and periods): in every period this pump's ON and OFF thresholds stay "
        "at or below the lead's, so it starts after the lead as the level falls and stops "
        "before it as the level rises (today's staggered lead/lag control is such a point).",
        None, none="no order between the pumps"),
    Key("min_band_m", "number", "Least OFF − ON threshold: a band sensor noise cannot cross.",
        None, "m", 0.0, none=f"{BAND_STEPS} steps of the coarser grid, narrowed to what the "
        "grids allow"),
)
GRID_KEYS = keyed(
    Key("min", "number", "Lowest threshold of the grid.", unit="m", lo=0.0),
    Key("max", "number", "Highest threshold, at least `min`.", unit="m", lo=0.0),
    Key("step", "number", "Grid step; divides `max − min`; at most "
        f"{MAX_GRID_LEVELS:,} levels.", unit="m", lo=0.0, above=True),
)
PERIOD_KEYS = keyed(
    Key("name", "string", "Letters and digits; names the period's rules."),
    Key("start", 'clock time "HH:MM"', "Start, local clock time."),
    Key("end", 'clock time "HH:MM"', "End (24:00 allowed); before `start`: the period wraps "
        "midnight."),
)


def read_grid(r: TableReader, k: str) -> Grid:
    """The grid under key ``k`` (``lower`` or ``upper``)."""
    g = r.sub(k, GRID_KEYS, required=True)
    g.check_keys()
    lo, hi = g.number("min"), g.number("max")
    step = g.number("step")
    if hi < lo:
        raise g.fail("max", f"empty grid: max {hi} is below min {lo}")
    n = (hi - lo) / step
    if n + 1 > MAX_GRID_LEVELS:  # the grid is held and searched level by level
        raise g.fail("step", f"a step of {step:g} gives {n + 1:.3g} levels between {lo:g} and "
                             f"{hi:g}; at most {MAX_GRID_LEVELS} levels per threshold (a step of "
                             f"at least {(hi - lo) / (MAX_GRID_LEVELS - 1):.3g} m): finer than a "
                             "sensor reads, and the search would hold every level in memory")
    if abs(n - round(n)) > 1e-6:
        raise g.fail("step", f"expected a step that divides max - min ({hi - lo:g}), got {step:g}")
    return Grid(lo, hi, step)


def read_pump(r: TableReader) -> PumpControl:
    """One ``[[pumps]]`` table."""
    r.check_keys()
    pid = r.get("id", str)
    sensor = r.get("sensor", str)
    if sensor is not None and not sensor.strip():
        raise r.fail("sensor", "empty; leave the key out for the pump's discharge node, or name "
                               "a junction or a tank")
    bypass = r.get("bypass", list, what="a list of link ids")
    if not all(isinstance(b, str) for b in bypass):
        raise r.fail("bypass", f"expected a list of link ids (strings), got {bypass!r}")
    lower, upper = read_grid(r, "lower"), read_grid(r, "upper")
    if lower.min_m >= upper.max_m:
        raise r.fail("lower", f"lower grid ({lower.min_m:g}-{lower.max_m:g} m) lies entirely at "
                              f"or above the upper grid ({upper.min_m:g}-{upper.max_m:g} m): "
                              "no pair with on_below < off_above exists")
    band = r.number("min_band_m")
    if band is None:  # the default, narrowed to what the grids allow
        band = min(BAND_STEPS * max(lower.step_m, upper.step_m), upper.max_m - lower.min_m)
    elif lower.min_m + band > upper.max_m + 1e-9:
        raise r.fail("min_band_m", f"a band of {band:g} m does not fit the grids: the lowest ON "
                                   f"threshold ({lower.min_m:g} m) plus the band exceeds the "
                                   f"highest OFF threshold ({upper.max_m:g} m); expected at most "
                                   f"{upper.max_m - lower.min_m:g}")
    periods = DEFAULT_PERIODS
    if "periods" in r.table:
        raw = r.get("periods", list)
        if not raw:
            raise r.fail("periods", "expected at least one period")
        out = []
        for i, p in enumerate(raw):
            if not isinstance(p, dict):
                raise r.fail(f"periods[{i}]", f"expected a table {{name, start, end}}, got {p!r}")
            pr = r.item("periods", i, p, PERIOD_KEYS)
            pr.check_keys()
            name = pr.get("name", str)
            if not re.fullmatch(r"[A-Za-z0-9]+", name):
                raise pr.fail("name", f"expected letters and digits only, got {name!r}")
            out.append(Period(name, pr.clock("start"), pr.clock("end", allow_24=True)))
        check_periods(r, out)
        periods = tuple(out)
    setting = r.number("bypass_open_setting")
    if setting is not None and not bypass:
        raise r.fail("bypass_open_setting", "a setting for the bypass links, but the pump has "
                                            "no bypass: name them in bypass or leave this out")
    lag_of = r.get("lag_of", str)
    if lag_of is not None and lag_of == pid:
        raise r.fail("lag_of", f"{pid!r} is the pump itself; expected the lead pump of its station")
    return PumpControl(pid, sensor, periods, lower, upper, tuple(bypass), round(band, 9),
                       bypass_open_setting=setting, lag_of=lag_of)


def first_off(p: PumpControl) -> float:
    """The lowest OFF threshold any valid pair of ``p`` can have (m): the first level of
    its upper grid at least its band above its lowest ON threshold."""
    lv = p.upper.values()
    gap = max(p.min_band_m, 0.01)
    ok = lv[lv >= p.lower.min_m + gap - 1e-6]
    return float(ok[0]) if ok.size else float("inf")


def check_lags(r: TableReader, pumps: list[PumpControl]) -> None:
    """Each ``lag_of`` names another listed pump with the same periods, no cycle, and grids
    that hold an ordered pair under every valid pair of the lead: the lag's lowest ON at
    or below the lead's, and its lowest OFF at or below the lead's."""
    by = {p.pump: (i, p) for i, p in enumerate(pumps)}
    for i, p in enumerate(pumps):
        if p.lag_of is None:
            continue
        key = f"pumps[{i}].lag_of"
        if p.lag_of not in by:
            raise r.fail(key, f"unknown pump {p.lag_of!r}; expected one of the listed pumps "
                              f"({', '.join(sorted(by))})")
        lead = by[p.lag_of][1]
        seen, q = {p.pump}, lead
        while q.lag_of is not None:  # a chain lead <- lag <- lag is fine, a loop is not
            if q.pump in seen or q.lag_of not in by:
                raise r.fail(key, f"the lead/lag order loops ({' -> '.join([*seen, q.pump])}); "
                                  "expected a chain that ends at a lead pump")
            seen.add(q.pump)
            q = by[q.lag_of][1]
        if [(x.name, x.start_s, x.end_s) for x in p.periods] != \
                [(x.name, x.start_s, x.end_s) for x in lead.periods]:
            raise r.fail(key, f"pump {p.pump!r} and its lead {lead.pump!r} have different periods; "
                              "expected the same periods, so that each period's thresholds can be "
                              "ordered")
        if p.lower.min_m > lead.lower.min_m + 1e-9 or first_off(p) > first_off(lead) + 1e-6:
            raise r.fail(key, f"the grids of pump {p.pump!r} do not reach below its lead's: its "
                              f"lowest ON ({p.lower.min_m:g} m) and lowest OFF "
                              f"({first_off(p):g} m) must be at or below the lead's "
                              f"({lead.lower.min_m:g} m and {first_off(lead):g} m); expected "
                              "grids that hold a lag band under every band of the lead")


def check_periods(r: TableReader, periods: list[Period]) -> None:
    """Periods of one pump must tile the day exactly once."""
    names = [p.name for p in periods]
    if len(set(names)) != len(names):
        raise r.fail("periods", f"period names must be unique, got {names}")
    cover = np.zeros(DAY_S // 60, dtype=int)
    for p in periods:
        minutes = np.arange(DAY_S // 60) * 60
        cover += np.array([p.contains(m) for m in minutes])
    if not np.all(cover == 1):
        bad = int(np.argmax(cover != 1)) * 60
        raise r.fail("periods", "periods must cover the whole day exactly once; "
                                f"{'gap' if cover[bad // 60] == 0 else 'overlap'} at "
                                f"{bad // 3600:02d}:{bad % 3600 // 60:02d}")
