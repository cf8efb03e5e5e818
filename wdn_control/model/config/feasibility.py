"""``[feasibility]``: what "safe" means at the site (pressures, tanks, pump starts)."""

from __future__ import annotations

from wdn_control.model.config.keys import Key, keyed
from wdn_control.model.config.reader import TableReader
from wdn_control.model.config.records import Feasibility, TankLimits

FEASIBILITY_KEYS = keyed(
    Key("service_pressure_m", "number", "Least pressure head at every demand junction, at "
        "every hydraulic step.", 20.0, "m", 0.0),
    Key("calibrate", "true or false", "Hold a junction that today's control already keeps "
        "below `service_pressure_m` at today's own minimum instead (less the allowance), so "
        "that today's control is feasible.", True),
    Key("pressure_allowance_m", "number", "How far below a calibrated floor a candidate may "
        "go: the utility's trade of pressure for cost.", 0.0, "m", 0.0),
    Key("tank_end_tolerance_m", "number", "How far below its reference (`tank_end_reference`) "
        "a tank may end the day.", 0.1, "m", 0.0),
    Key("tank_min_margin_m", "number", "Least distance above each tank's minimum level, at "
        "every step.", 0.0, "m", 0.0),
    Key("max_starts_per_day", "integer", "Most starts of any controlled pump in a day.", None,
        "starts/day", 1, none="no limit"),
    Key("warning_window_minutes", "number", "An EPANET warning that today's control raises on "
        "the same day within this many minutes (same code) does not count against a "
        "candidate; warning 6 (negative pressures) is left to the pressure check.", 60.0, "min", 0.0),
    Key("tanks", "table", "Per-tank limits, `[feasibility.tanks.ID]` (below).", None,
        none="the site's limits for every tank"),
    Key("tank_end_reference", "one of", '"start": a tank ends no lower than min(its start, '
        'today\'s end) − tolerance (the stored water\'s value settles the rest); "today": no '
        "lower than today's control ends it, less the tolerance.", "start",
        choices=("start", "today")),
)
TANK_LIMIT_KEYS = keyed(
    Key("min_margin_m", "number", "This tank's `tank_min_margin_m`.", None, "m", 0.0,
        none="the site's"),
    Key("end_tolerance_m", "number", "This tank's `tank_end_tolerance_m`.", None, "m", 0.0,
        none="the site's"),
)


def read_feasibility(r: TableReader) -> Feasibility:
    """The ``[feasibility]`` table and its ``tanks.ID`` sub-tables."""
    r.check_keys()
    tanks = [TankLimits(tid, t.number("min_margin_m"), t.number("end_tolerance_m"))
             for tid, t in r.per_tank(TANK_LIMIT_KEYS)]
    return Feasibility(
        service_pressure_m=r.number("service_pressure_m"),
        calibrate=r.get("calibrate", bool),
        pressure_allowance_m=r.number("pressure_allowance_m"),
        tank_end_tolerance_m=r.number("tank_end_tolerance_m"),
        tank_min_margin_m=r.number("tank_min_margin_m"),
        max_starts_per_day=r.integer("max_starts_per_day"),
        warning_window_minutes=r.number("warning_window_minutes"),
        tanks=tuple(tanks),
        tank_end_reference=r.choice("tank_end_reference"),
    )
