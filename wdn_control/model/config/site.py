"""The file's tables, and the small ones: ``[site]``, ``[export]``, ``[simulation]``."""

from __future__ import annotations

from wdn_control.model.config.keys import Key, keyed
from wdn_control.model.config.reader import TableReader
from wdn_control.model.config.records import (
    MAX_HORIZON_DAYS,
    ExportSettings,
    ObjectiveSettings,
    SimulationSettings,
)

PRESSURE_UNITS = ("m", "bar", "psi")
_DEFAULTS = "every key's default"

SECTION_KEYS = keyed(
    Key("site", "table", "The site's name and network (required)."),
    Key("tariff", "table", "Energy prices (required)."),
    Key("pumps", "list", "One `[[pumps]]` table per controlled pump (at least one)."),
    Key("feasibility", "table", "What safe means: pressures, tanks, starts.", None,
        none=_DEFAULTS),
    Key("storage", "table", "How the tanks' stored water is priced.", None, none=_DEFAULTS),
    Key("optimizer", "table", "The search: budget, method, models.", None, none=_DEFAULTS),
    Key("simulation", "table", "How EPANET is run.", None, none=_DEFAULTS),
    Key("objective", "table", "The horizon each candidate is evaluated over.", None,
        none=_DEFAULTS),
    Key("export", "table", "The unit of the exported rules.", None, none=_DEFAULTS),
    Key("demand", "table", "The demand history and the scenario days.", None,
        none="the INP's own patterns"),
    Key("execution", "table", "Where evaluations run.", None, none=_DEFAULTS),
    Key("nightly", "table", "The nightly job.", None, none="no nightly job"),
)
SITE_KEYS = keyed(
    Key("name", "string", "The site's name, in reports and the store."),
    Key("network", "path", "The EPANET INP file, relative to the site file."),
    Key("currency", "string", "The currency every price is in.", "EUR"),
)
EXPORT_KEYS = keyed(
    Key("unit", "one of", "One pressure unit for every export (scada.csv, rules.txt, the "
        "report); tank levels in ft beside psi, else m. rules.inp stays in the INP's units.",
        None, choices=PRESSURE_UNITS, none="the INP's own (psi for US units)"),
    Key("scada_pressure_unit", "one of", "Older name of `unit`; give one of the two.", None,
        choices=PRESSURE_UNITS, none="`unit`"),
)
SIMULATION_KEYS = keyed(
    Key("pressure_step_s", "integer", "Longest hydraulic step while a threshold reads a "
        "junction's pressure (EPANET recomputes a pressure only at a solution; a tank's level "
        "it times exactly); 0: the INP's own step.", SimulationSettings().pressure_step_s,
        "s", 0),
)

OBJECTIVE_KEYS = keyed(
    Key("days", "integer", "Consecutive days each candidate is evaluated over, the tanks "
        "carried from one day to the next (as the multi-day check runs them); the cost is "
        "the mean per day. With a `[demand]` history each scenario is a run of this many "
        "consecutive clean days.", None, "days", 1, MAX_HORIZON_DAYS,
        none="the INP's longest demand pattern not driven by the history, in whole days "
             f"(at most {MAX_HORIZON_DAYS}); 1 for daily patterns",
        bound_why=f"the multi-day check replays {MAX_HORIZON_DAYS} days, and a longer "
                  "objective would not be checked"),
)


def read_export(r: TableReader) -> ExportSettings:
    """The ``[export]`` table."""
    r.check_keys()
    if "unit" in r.table and "scada_pressure_unit" in r.table:
        raise r.fail("scada_pressure_unit", "give one of unit and scada_pressure_unit (its older "
                     "name), not both")
    key = "scada_pressure_unit" if "scada_pressure_unit" in r.table else "unit"
    return ExportSettings(r.choice(key))


def read_simulation(r: TableReader) -> SimulationSettings:
    """The ``[simulation]`` table."""
    r.check_keys()
    return SimulationSettings(r.integer("pressure_step_s"))


def read_objective(r: TableReader) -> ObjectiveSettings:
    """The ``[objective]`` table."""
    r.check_keys()
    return ObjectiveSettings(r.integer("days"))
