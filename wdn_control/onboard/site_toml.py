"""The site TOML that ``init`` writes: text built line by line, every comment saying why.

Every string from the model or the history is written with ``json.dumps`` (a JSON string
of an ordinary id is a valid TOML basic string), never interpolated raw; comments have
their control characters replaced so that no id can end a comment line.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from wdn_control.errors import InputError
from wdn_control.fileio import read_csv_text
from wdn_control.model.config import BAND_STEPS, Grid
from wdn_control.model.network import NetworkInfo, load_model
from wdn_control.onboard.diagnosis import metres
from wdn_control.onboard.plan import HORIZON_DAYS, Choice, Proposal, pump_periods


def _s(text: str) -> str:
    """A TOML basic string (JSON string syntax, which TOML accepts for ordinary text)."""
    return json.dumps(str(text), ensure_ascii=False)


def _c(text: str) -> str:
    """A TOML comment line: no line breaks or control characters from ids can end it."""
    return "# " + re.sub(r"[\x00-\x1f\x7f]", " ", str(text))


def _clock(s: int) -> str:
    return f"{s // 3600:02d}:{s % 3600 // 60:02d}"


def _num(v: float) -> str:
    """A number as TOML reads it back exactly enough (to the nanometre): a grid through
    today's thresholds (e.g. 5.4864 m, 18 ft) must keep them on it."""
    return repr(round(float(v), 9))


def _grid_toml(g: Grid) -> str:
    return f"{{ min = {_num(g.min_m)}, max = {_num(g.max_m)}, step = {_num(g.step_m)} }}"


def _demand(history: Path, out_dir: Path, wn, info: NetworkInfo) -> tuple[list[str], list[Choice]]:
    """The ``[demand]`` table: the timestamp and flow columns found in the CSV's header."""
    import pandas as pd

    # the [demand] reader's own: its separator (, ; tab |), a comment or Excel sep= line
    text = read_csv_text(history, "history file", sep=None, nrows=200)
    if text.empty:
        raise InputError(f"{history}: the history has a header and no readings; expected rows "
                         "of a timestamp and the metered flows under it (--history)")

    def number(col: pd.Series) -> pd.Series:  # decimal commas of a ;-separated file
        t = col.str.strip()
        t = t.where(~t.str.fullmatch(r"[-+]?\d+,\d+"), t.str.replace(",", ".", regex=False))
        return pd.to_numeric(t, errors="coerce")

    head = pd.DataFrame({c: (number(text[c]) if number(text[c]).notna().all() else text[c])
                         for c in text.columns})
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
               "no column name names a pattern: the first flow column drives every demand "
               "pattern; the others are listed commented out")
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


def render_toml(prop: Proposal, out: Path, history: Path | None = None,
                today_csv: str | None = None) -> tuple[str, list[Choice]]:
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
    L += ["[tariff]", _c("EDIT: the INP's own [ENERGY] prices, currency per kWh; check them."
                         if prop.tariff_from_inp else
                         "EDIT: an EXAMPLE time-of-use tariff, currency per kWh; put your own."),
          "blocks = ["]
    for b in prop.tariff.blocks:
        L.append(f'  {{ start = "{_clock(b.start_s)}", end = "{_clock(b.end_s)}", price = {b.price:.10g} }},')
    L += ["]", f"demand_charge = {prop.tariff.demand_charge:.10g}  # EDIT: currency per kW of the "
          "day's peak pump power", ""]
    f = prop.feasibility
    why = {c.subject: c.why for c in prop.choices}
    L += ["[feasibility]", _c("Calibrated on today's control: today's control is feasible "
                              "under these limits (checked by init)."),
          f"service_pressure_m = {f.service_pressure_m:g}  " + _c(why.get("service_pressure_m", "")),
          "calibrate = true",
          f"tank_end_tolerance_m = {f.tank_end_tolerance_m:g}  " + _c(why.get("tank_end_tolerance_m", "")),
          f"tank_min_margin_m = {f.tank_min_margin_m:g}  " + _c(why.get("tank_min_margin_m", ""))]
    if f.pressure_allowance_m > 0.0:
        L.append(f"pressure_allowance_m = {_num(f.pressure_allowance_m)}  "
                 + _c(why.get("pressure_allowance_m", "")))
    if f.max_starts_per_day is not None:
        L.append(f"max_starts_per_day = {f.max_starts_per_day}  " + _c(why.get("max_starts_per_day", "")))
    L.append("")
    if info.tanks:
        L += [_c("Costs are storage-fair: the energy bill plus the water the tanks end the day"),
              _c("short of their start, at the kWh/m³ of the pumps that fill each tank (found"),
              _c("from today's run) x the tariff's lowest price. Name a tank's pumps or fix its"),
              _c("value per m³ below; value = false compares energy bills alone."),
              "[storage]", "value = true",
              f"# [storage.tanks.{_s(info.tanks[0].id)}]",
              f"# pumps = [{_s(info.pumps[0].id) if info.pumps else ''}]",
              "# value_per_m3 = 0.01", ""]
    for pl in prop.pumps:
        block = ["[[pumps]]", f"id = {_s(pl.pump)}"]
        if pl.sensor is not None and pl.grids is not None:
            block.append(f"sensor = {_s(pl.sensor)}  " + _c(f"{pl.sensor_kind}"))
            if pl.bypass:
                block.append(f"bypass = [{', '.join(_s(b) for b in pl.bypass)}]  "
                             + _c("switched by today's controls on the same node"))
            if pl.lag_of is not None:
                block.append(f"lag_of = {_s(pl.lag_of)}  " + _c(
                    "its thresholds stay at or below the lead's (today's staggered control)"))
            if pl.bypass_open_setting is not None:
                block.append(f"bypass_open_setting = {pl.bypass_open_setting:g}  "
                             + _c("the valves' loss coefficient when today's rules open them"))
            block.append("periods = [")
            for per in pump_periods(pl, prop.tariff):
                block.append(f'  {{ name = "{per.name}", start = "{_clock(per.start_s)}", '
                             f'end = "{_clock(per.end_s)}" }},')
            block.append("]")
            block.append(f"lower = {_grid_toml(pl.grids.lower)}")
            block.append(f"upper = {_grid_toml(pl.grids.upper)}")
            if pl.min_band_m is not None:
                default = BAND_STEPS * max(pl.grids.lower.step_m, pl.grids.upper.step_m)
                block.append(f"min_band_m = {_num(pl.min_band_m)}  " + _c(
                    f"today's band on this sensor, narrower than the default {default:g} m: "
                    "today's control stays a point of the space (widen it if the pump chatters)"))
        head = [_c(f"Pump {pl.pump}: {pl.why}.")]
        if pl.today_m is not None:
            head.append(_c(f"Today's control on this sensor: ON below {pl.today_m[0]:.2f} m, OFF "
                           f"above {pl.today_m[1]:.2f} m"
                           + (f" (all pumps as thresholds: {today_csv})." if today_csv else ".")))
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
    L += [_c("Each candidate runs the days the gate's check replays, the tanks carried from"),
          _c("one day to the next; its cost is their mean day, so the best found is judged on"),
          _c("the horizon it was learned on. 1 evaluates one day (seven times faster; a best"),
          _c("that draws a tank down day after day is then refused by the check)."),
          "[objective]", f"days = {HORIZON_DAYS}", ""]
    ch: list[Choice] = []
    if history is not None:
        lines, ch = _demand(history, out_dir, load_model(info.path), info)
        L += lines
    L += ["[execution]", 'executor = "processes"  # local worker processes; "serial" for one',
          "workers = 0  # 0: one per CPU core", ""]
    L += NIGHTLY_COMMENTED
    return "\n".join(L), ch


# the nightly job, written commented out: it works as it is once the "# " is removed
NIGHTLY_COMMENTED = [
    _c("The nightly job (`wdn-control nightly --once`, or `wdn-control serve` on its"),
    _c("schedule): remove the '# ' of the lines below to turn it on. Paths are relative"),
    _c("to this file."),
    "# [nightly]",
    '# store = "runs/store.sqlite"      # the nights, their evaluations and deployments',
    '# outbox = "runs/outbox"           # one folder per night; latest -> the rules in force',
    '# workdir = "runs/work"',
    '# log = "runs/nightly.log"',
    '# schedule = "0 2 * * *"           # cron: at 02:00 every night',
    '# timezone = "UTC"                 # the site\'s IANA time zone, e.g. Europe/Rome',
    "# budget = 60                      # evaluations per night after the warm starts",
    "# gate_margin = 0.01               # new rules must be 1 % cheaper than those in force",
    "# manual_approval = false          # true: an operator deploys with `wdn-control deploy`",
    ""]
