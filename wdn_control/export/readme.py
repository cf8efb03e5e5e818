"""``README.txt`` of a published night: what to load, in which order, what each column of
``scada.csv`` means, and how to go back. Plain text, for the operator at the plant."""

from __future__ import annotations

from wdn_control.export.scada import COST_BASIS
from wdn_control.model.units import level_unit
from wdn_control.records.run import RunRecord

COLUMN_HELP = {
    "site": "the site's name in its config",
    "pump_id": "the pump, as the network model names it",
    "sensor_id": "the junction (pressure) or tank (level) the pump's rule reads",
    "quantity": "pressure, or level (a tank's water level above its bottom)",
    "unit": "the unit of the two switching values on this row",
    "period": "the name of the time window the row is in force in",
    "start": "start of the window, clock time (HH:MM)",
    "end": "end of the window (a window that ends before it starts runs across midnight)",
    "time_zone": "the time zone of start and end",
    "switch_on_below": "start the pump when the sensor reads below this value",
    "switch_off_above": "stop the pump when the sensor reads above this value",
    "valid_from": "the date the rules apply from",
    "run_id": "the run that computed them (site, time, config hash)",
    "expected_cost_per_day": "the pumping cost per day the rules are expected to give",
    "cost_basis": "what expected_cost_per_day is: " + COST_BASIS,
    "currency": "the currency of expected_cost_per_day",
}


def readme_text(run: RunRecord, unit: str, exported: bool, why: str, back: str) -> str:
    """The text of ``README.txt`` for a run folder.

    Parameters
    ----------
    run : the run.
    unit : the pressure unit of ``scada.csv`` and ``rules.txt`` (levels: ft beside psi, else m).
    exported : whether the folder holds the exports (only approved rules are exported).
    why : the decision's reason.
    back : how to go back, as the report's decision says it (a rollback command only
        where the site has a nightly store).
    """
    head = [f"wdn-control: pump rules for site {run.site or run.network}, valid from {run.valid_from}",
            ""]
    if not exported:
        return "\n".join(head + [
            "HELD: nothing to load from this folder.",
            f"Why: {why}.",
            "The rules in force stay as they are: the folder that `latest` points to in the",
            "outbox (or, before any deployment, the network's own controls).",
            "report.html explains the decision.", ""])
    lines = head + [
        f"Decision: DEPLOY. Why: {why}.", "",
        "What to load, in this order:",
        "  1. scada.csv  the switching values, one row per pump and time window: load",
        "                them into the SCADA or the pump controllers.",
        "  2. rules.inp  the network model with these rules (EPANET 2.2 or later): open it",
        "                to see the rules act before loading them; its values are in the",
        "                model's own units.",
        "  3. rules.txt  the same rules as text, one condition per line joined by AND only,",
        "                for a controller programmed by hand.",
        "  report.html   the figures behind the decision, for the manager.", "",
        f"Units: pressures in {unit}, tank levels in {level_unit(unit)} above the tank's bottom;",
        f"clock times in {run.timezone or 'UTC'}.", "",
        "Columns of scada.csv:"]
    width = max(len(c) for c in COLUMN_HELP)
    lines += [f"  {c.ljust(width)}  {h}" for c, h in COLUMN_HELP.items()]
    if run.best is not None and any(t.quantity == "level" for t in run.best.thresholds):
        lines += ["", "A tank's level never passes its maximum or minimum: a switch_off_above equal",
                  "to the tank's maximum level means when the tank is full (compare with >= there),",
                  "a switch_on_below equal to its minimum, when it is empty."]
    lines += ["", "A text cell that begins with ' was written so to stop a spreadsheet from",
              "reading it as a formula: the ' is not part of the id.", "",
              back[:1].upper() + back[1:] + ".", ""]
    return "\n".join(lines)
