"""``init``: a first site configuration for a network, and why each choice was made.

For every pump that today's controls switch the site gets a ``[[pumps]]`` table (pumps
without a control are written commented out; of the pumps whose controls read the same
node, the one that runs most leads and the others keep today's control): its sensor is
the node today's control reads, where there is one (a tank is allowed); otherwise the
tank the pump fills, found hydraulically (the tank whose level moves most when the pump
is kept off all day), or the junction beside that tank (``sensors = "junction"``). Grids
come from the range the sensor covers (a tank: its minimum to maximum level; a junction
beside a tank: that range seen at the junction; any other junction: what it sees today),
at the resolution of :mod:`wdn_control.model.sensors`, through today's thresholds where
a pump's control today is one pair on its sensor (with today's band where it is narrower
than the default), so that today's control is a point of the space; a pump that a daily
timer runs today gets the tariff's periods split at the timer's clock times and grids
reaching past its tank's range, so that the timer is one too
(:func:`wdn_control.model.today.timer_pair`). Feasibility is
calibrated on today's control, and checked: today's control must pass the limits
written, and today's control run as thresholds too (:mod:`wdn_control.onboard.replay`).
"""

from __future__ import annotations

import os
import re
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import wntr

from wdn_control.errors import InputError, OutputError, WdnError
from wdn_control.fileio import check_output, inert_cell, make_folder, path_problem, write_atomic
from wdn_control.model.config import (
    BAND_STEPS,
    Feasibility,
    Grid,
    ObjectiveSettings,
    Period,
    PumpControl,
    SiteConfig,
)
from wdn_control.model.config.pumps import first_off
from wdn_control.model.horizon import auto_days, longest_pattern
from wdn_control.model.network import NetworkInfo, check_config, describe, load_model
from wdn_control.model.sensors import (
    GridProposal,
    beside_tank_grids,
    junction_grids,
    reachable_pair,
    tank_grids,
)
from wdn_control.model.tariff import Tariff
from wdn_control.model.today import daily_timer, timer_pair, timer_runs, today_thresholds
from wdn_control.onboard.controls import Read, bypass_links, bypass_open_setting, control_reads
from wdn_control.onboard.diagnosis import (
    Diagnosis,
    Finding,
    diagnose,
    metres,
    today_infeasible,
    zero_speed_pumps,
)
from wdn_control.onboard.plan import (
    HORIZON_DAYS,
    Choice,
    InitResult,
    Proposal,
    PumpPlan,
    grid_text,
    pump_periods,
    tariff_periods,
)
from wdn_control.onboard.replay import finding, horizon_starts, replay_today, why_not_today
from wdn_control.onboard.site_toml import render_toml
from wdn_control.onboard.tariff import example_tariff, inp_tariff
from wdn_control.onboard.today import TodayRun, run_today, run_without
from wdn_control.simulation import feasibility

SENSOR_MODES = ("auto", "junction")
RESPONSE_M = 0.05  # a tank whose level moves less than this does not depend on the pump
SERVICE_PRESSURE_M = 20.0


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
               sensors: str, zero: bool, index: dict[str, list[Read]],
               always_on: bool = False, alone: bool = False) -> PumpPlan:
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
        bypass = bypass_links(index, set(wn.pump_name_list), pump, node)
        throttle = bypass_open_setting(wn, bypass, node)
        if kind == "tank":
            fills = node
    else:
        fills, how = _fills(info, pump, today)
        bypass, throttle = (), None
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
    # this pump's own hysteresis on its sensor, when today's control is one: the grids pass
    # through it and the band is no wider, so that it is a point of the space as it is
    own = today_thresholds(wn, pump)
    exact = (own is not None and read is not None and own.sensor == node
             and own.sensor_is_tank == (kind == "tank"))
    pair = ((own.on_below_m, own.off_above_m) if exact else
            _pair(values) if read is not None else None)
    if kind == "tank":
        t = tanks[node]
        grids = tank_grids(t.min_level_m, t.max_level_m, values, pair if exact else None)
        if pair is not None:  # as the grids take it: within one step of the tank's range
            pair = reachable_pair(pair, t.min_level_m, t.max_level_m, grids.upper.step_m)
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
            on_tank = read is not None and read.node == fills
            grids = beside_tank_grids(t.min_level_m, t.max_level_m, off, rng,
                                      values if on_tank else ())
            pair = (pair[0] + off, pair[1] + off) if pair and on_tank else None
        else:
            grids = junction_grids(*rng, today=values if read is not None else (),
                                   pair=pair if exact else None)
    timer = daily_timer(wn, pump) if read is None and own is None and kind == "tank" else None
    if timer is not None:  # ON above the tank's top, OFF from below its bottom: the timer
        t = tanks[node]
        grids = _timer_grids(grids, t.min_level_m, t.max_level_m)
        band = BAND_STEPS * max(grids.lower.step_m, grids.upper.step_m)
        lv, uv = grids.lower.values(), grids.upper.values()
        on = timer_pair(True, lv, uv, band, t.min_level_m, t.max_level_m)
        off = timer_pair(False, lv, uv, band, t.min_level_m, t.max_level_m)
        why += (f"; a daily timer runs it today ({', '.join(f'{_hhmm(a)}-{_hhmm(b)}' for a, b in timer)}):"
                f" as thresholds, where it runs ON below {on[0]:.2f} m (above the tank's top: it "
                f"starts at once and runs on), elsewhere ON below {off[0]:.2f} m (never reached) "
                f"and OFF above {off[1]:.2f} m, the periods split at its clock times")
    if always_on and pair is None and kind != "tank" and alone:
        always_on = False  # no pump is switched at all: offered on its sensor as it is
    if always_on and pair is None and kind != "tank":
        return PumpPlan(pump, False, node, kind, why + "; it runs all day today with no control "
                        "and fills no tank found: no sensor says when it may stop, so it keeps "
                        "today's control", grids, bypass, fills, rng)
    if always_on and pair is None:  # no control, running all day: OFF above what is never reached
        grids, pair = _always_on(grids, tanks[node].max_level_m)
        why += (f"; it runs all day today with no control: ON below {pair[0]:.2f} m, OFF above "
                f"{pair[1]:.2f} m (above the tank's top level, never reached) keeps it running "
                "as today")
    return PumpPlan(pump, controlled, node, kind, why, grids, bypass, fills, rng, pair,
                    _band(grids, pair) if exact else None, throttle, always_on=always_on, timer=timer)


def _timer_grids(grids: GridProposal, bottom_m: float, top_m: float) -> GridProposal:
    """The grids of a tank-sensed pump run by a daily timer today: the lower grid reaching
    down to the tank's bottom level or under it and up above its top, the upper one a
    default band above that, each by whole steps, so that both the pair that holds the
    pump ON for a whole period and the one that holds it OFF are on them."""
    lo, up = grids.lower, grids.upper
    band = BAND_STEPS * max(lo.step_m, up.step_m)
    down = max(0, int(np.ceil((lo.min_m - bottom_m) / lo.step_m - 1e-9)))
    top = max(0, int(np.floor((top_m - lo.max_m) / lo.step_m + 1e-9)) + 1)
    lo = Grid(round(lo.min_m - down * lo.step_m, 9), round(lo.max_m + top * lo.step_m, 9), lo.step_m)
    more = max(0, int(np.ceil((lo.max_m + band - up.max_m) / up.step_m - 1e-9)))
    up = Grid(up.min_m, round(up.max_m + more * up.step_m, 9), up.step_m)
    return replace(grids, lower=lo, upper=up, why=grids.why + (
        f", the lower one {lo.min_m:g}-{lo.max_m:g} m and the upper one up to {up.max_m:g} m "
        "(past the tank's range: today's timer as thresholds)"))


def _always_on(grids: GridProposal, top_m: float) -> tuple[GridProposal, tuple[float, float]]:
    """The grids and a pair that keep a pump ON all day: the upper grid reaching the first
    of its steps above ``top_m`` (the tank's top level), OFF there, which the tank never
    reads; ON below the highest lower level a default band under it
    (:func:`wdn_control.model.today.today_point` reads the same pair)."""
    up = grids.upper
    n = max(0, int(np.floor((top_m - up.max_m) / up.step_m + 1e-9)) + 1)
    if n:
        up = Grid(up.min_m, round(up.max_m + n * up.step_m, 9), up.step_m)
        grids = replace(grids, upper=up, why=grids.why + f", the upper one up to {up.max_m:g} m "
                        "(above the tank's top: OFF there keeps the pump ON)")
    off = up.max_m
    band = min(BAND_STEPS * max(grids.lower.step_m, up.step_m), off - grids.lower.min_m)
    lv = grids.lower.values()
    return grids, (float(lv[lv <= off - band + 1e-9][-1]), float(off))


def _band(grids: GridProposal, pair: tuple[float, float]) -> float | None:
    """Today's band (m, rounded down to the micrometre) where it is narrower than the default
    switching band (:data:`BAND_STEPS` steps of the grid), else None (the default)."""
    today = pair[1] - pair[0]
    default = BAND_STEPS * max(grids.lower.step_m, grids.upper.step_m)
    return float(np.floor(today * 1e6 + 1e-6) / 1e6) if today < default - 1e-9 else None


def _pair(values: tuple[float, ...]) -> tuple[float, float] | None:
    """Today's two thresholds on a sensor as (ON below, OFF above): the pump starts at the
    lower one and stops at the upper one (it fills what it reads)."""
    v = sorted(set(round(x, 6) for x in values))
    return (v[0], v[-1]) if len(v) >= 2 else None


def _stations(plans: list[PumpPlan], index: dict[str, list[Read]], today: TodayRun) -> list[PumpPlan]:
    """Pumps whose controls today read the same node form a station, controlled as one:
    every pump of it that runs today learns its own thresholds on the shared sensor, a
    standby pump that never runs today keeps today's control.

    The lead is the pump that starts first as the level falls (today's highest ON
    threshold; ties: the most hours). Each other running pump, in the order of today's
    ON thresholds, is the lag of the pump just above it where today's pair lies at or
    below that pump's (ON and OFF: today's staggered lead/lag control), so that the order
    ``[[pumps]] lag_of`` keeps is one today's control already obeys; a pair that is not
    staggered is controlled without an order.
    """
    hours = {p.pump: p.hours_on for p in today.run.pumps} if today.ok else {}
    groups: dict[str, list[int]] = {}
    for k, pl in enumerate(plans):
        if pl.controlled and pl.grids is not None:  # the node its sensor stands for: the tank, or itself
            groups.setdefault(pl.fills or str(pl.sensor), []).append(k)
    out = list(plans)
    for ks in groups.values():
        if len(ks) < 2:
            continue
        running = [k for k in ks if hours.get(plans[k].pump, 0.0) > 0.0]
        for k in ks:
            if k not in running:
                out[k] = replace(plans[k], controlled=False, why=(
                    f"{plans[k].why}; it never runs today: a standby pump of the station on "
                    f"{plans[k].sensor}, which keeps today's control"))
        ranked = sorted(running, key=lambda k: (-(plans[k].today_m or (-np.inf, -np.inf))[0],
                                                -hours.get(plans[k].pump, 0.0), k))
        for a, k in zip(ranked, ranked[1:]):
            up, me = plans[a].today_m, plans[k].today_m
            lead = out[a]
            if up is None or me is None or me[0] > up[0] + 1e-6 or me[1] > up[1] + 1e-6:
                out[k] = replace(plans[k], why=(
                    f"{plans[k].why}; it shares its sensor with pump {lead.pump}, but today's "
                    "thresholds are not staggered below that pump's: both learn thresholds, "
                    "in no order"))
                continue
            grids = _below(plans[k], lead)
            if not _holds_below(replace(plans[k], grids=grids), lead):
                out[k] = replace(plans[k], why=(
                    f"{plans[k].why}; it shares its sensor with pump {lead.pump} and today's "
                    "thresholds are staggered below that pump's, but its band is wider than "
                    "its grids leave room for under the lead's lowest: both learn thresholds, "
                    "in no order"))
                continue
            out[k] = replace(plans[k], lag_of=lead.pump, grids=grids, why=(
                f"{plans[k].why}; the lag of pump {lead.pump} on the same sensor (today ON "
                f"below {me[0]:.2f} m / OFF above {me[1]:.2f} m against {up[0]:.2f} / "
                f"{up[1]:.2f} m): its thresholds stay at or below the lead's"))
    return out


def _band_of(pl: PumpPlan) -> float:
    """The switching band the site gives the pump: today's narrower one, else the default
    (:data:`BAND_STEPS` steps of the coarser grid, narrowed to what the grids allow)."""
    g = pl.grids
    return (pl.min_band_m if pl.min_band_m is not None else
            min(BAND_STEPS * max(g.lower.step_m, g.upper.step_m), g.upper.max_m - g.lower.min_m))


def _first_off(pl: PumpPlan) -> float:
    """The lowest OFF threshold any valid pair of the pump can have (m)."""
    return first_off(PumpControl(pl.pump, pl.sensor, (), pl.grids.lower, pl.grids.upper,
                                 min_band_m=_band_of(pl)))


def _holds_below(lag: PumpPlan, lead: PumpPlan) -> bool:
    """The config's check of ``lag_of``: the lag's lowest ON and lowest OFF at or below the
    lead's (:func:`wdn_control.model.config.pumps.check_lags`)."""
    return (lag.grids.lower.min_m <= lead.grids.lower.min_m + 1e-9
            and _first_off(lag) <= _first_off(lead) + 1e-6)


def _below(lag: PumpPlan, lead: PumpPlan) -> GridProposal:
    """The lag's grids, their bottoms lowered by whole steps (never below 0) until they hold
    a band under every band of the lead: its lowest ON and its lowest OFF at or below the
    lead's (the config's check of ``lag_of``). The grids still pass through today's levels."""
    g = lag.grids
    for _ in range(1000):
        cur = replace(lag, grids=g)
        if _holds_below(cur, lead):
            return g
        low_on = g.lower.min_m > lead.grids.lower.min_m + 1e-9
        low_off = _first_off(cur) > _first_off(lead) + 1e-6
        lo, up = g.lower, g.upper
        # the lowest OFF is the upper grid's first level a band above the lowest ON: lower
        # the upper grid's bottom while it is what stands above, else the lower grid's
        off_by_up = up.min_m > lo.min_m + _band_of(cur) + 1e-9
        if (low_on or (low_off and not off_by_up)) and lo.min_m - lo.step_m >= 0:
            lo = Grid(round(lo.min_m - lo.step_m, 9), lo.max_m, lo.step_m)
        if low_off and off_by_up and up.min_m - up.step_m >= 0:
            up = Grid(round(up.min_m - up.step_m, 9), up.max_m, up.step_m)
        if (lo, up) == (g.lower, g.upper):
            return g
        g = replace(g, lower=lo, upper=up, why=g.why + ("" if "lead's" in g.why else
                                                        ", reaching below the lead's"))
    return g


def _hhmm(s: int) -> str:
    return f"{s // 3600:02d}:{s % 3600 // 60:02d}"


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


def _site(info: NetworkInfo, plans: list[PumpPlan], tariff: Tariff, feas: Feasibility) -> SiteConfig:
    """The site the proposal's TOML describes (sensors resolved), to run it before writing."""
    pumps = []
    for pl in plans:
        if not pl.controlled or pl.grids is None:
            continue
        lo, up = pl.grids.lower, pl.grids.upper
        pumps.append(PumpControl(pl.pump, pl.sensor, pump_periods(pl, tariff), lo, up, pl.bypass,
                                 _band_of(pl), bypass_open_setting=pl.bypass_open_setting,
                                 lag_of=pl.lag_of))
    cfg = SiteConfig(path=info.path, name="init", network=info.path, currency="EUR",
                     tariff=tariff, feasibility=feas, pumps=tuple(pumps),
                     objective=ObjectiveSettings(HORIZON_DAYS))
    return check_config(cfg, info)


def _on_junctions(plans: list[PumpPlan]) -> dict[str, tuple[float, float]]:
    """Today's thresholds on each controlled pump's junction sensor (m), as the site's
    today CSV writes them; none for a pump on a tank or run by a timer."""
    return {pl.pump: pl.today_m for pl in plans
            if pl.controlled and pl.grids is not None and pl.sensor_kind == "junction"
            and pl.today_m is not None and not pl.timer}


def _starts_over_horizon(info: NetworkInfo, plans: list[PumpPlan], tariff: Tariff, feas: Feasibility,
                         choices: list[Choice], most: dict[str, int] | None
                         ) -> tuple[Feasibility, list[Choice]]:
    """``max_starts_per_day`` raised to twice the most starts of a controlled pump on any
    day of the horizon under today's control, where a later day starts it more often than
    the first (else ``check`` would find today's control infeasible); ``most``: those
    starts per pump where the replay ran today's horizon already (None: run it here)."""
    ctl = {pl.pump for pl in plans if pl.controlled and pl.grids is not None}
    if not ctl or feas.max_starts_per_day is None:
        return feas, choices
    if most is None:
        try:
            most = horizon_starts(_site(info, plans, tariff, feas), info)
        except WdnError:  # a site the TOML cannot hold: loading it will say why
            return feas, choices
    top = max((n for p, n in most.items() if p in ctl), default=0)
    if 2 * top <= feas.max_starts_per_day:
        return feas, choices
    pump = max((p for p in most if p in ctl), key=lambda p: most[p])
    why = (f"twice the most starts of a controlled pump in a day of the {HORIZON_DAYS} under "
           f"today's control ({top}, pump {pump}; the first day's are fewer): keeps rules from chattering")
    out = [Choice(c.subject, str(2 * top), why) if c.subject == "max_starts_per_day" else c
           for c in choices]
    return replace(feas, max_starts_per_day=2 * top), out


def _hours_off(rep) -> float:
    return sum(abs(r - t) for _, t, r in rep.hours)


def _replay(info: NetworkInfo, plans: list[PumpPlan], tariff: Tariff,
            feas: Feasibility
            ) -> tuple[Feasibility, list[Choice], list[Finding], list[PumpPlan], dict[str, int] | None]:
    """Today's control run as the proposed thresholds: the pressure allowance it needs to
    stay a feasible start (:mod:`wdn_control.onboard.replay`), or a finding why it is not;
    and today's most starts per pump in a day of the horizon (None where it did not run).

    Where it is not today (cost within 0.1 %, every pump's hours within 0.1 h) and a pump
    that runs differently has bypass links, it is run again with those links left to
    today's own controls; the plans that reproduce today more closely are kept, and said.
    """
    if not any(p.controlled and p.grids is not None for p in plans):
        return feas, [], [], plans, None
    try:
        rep = replay_today(_site(info, plans, tariff, feas), info, translated=_on_junctions(plans))
    except WdnError:  # a site the TOML cannot hold: loading it will say why
        return feas, [], [], plans, None
    if rep is None:
        return feas, [], [], plans, None
    ch = []
    tied = {p for p, _, _ in rep.differing()} & {pl.pump for pl in plans if pl.bypass}
    if not rep.reproduced and tied:
        untied = [replace(pl, bypass=(), bypass_open_setting=None) if pl.pump in tied else pl
                  for pl in plans]
        try:
            again = replay_today(_site(info, untied, tariff, feas), info,
                                 translated=_on_junctions(untied))
        except WdnError:
            again = None
        if again is not None and (again.reproduced or _hours_off(again) < _hours_off(rep)):
            for pl in plans:
                if pl.pump in tied:
                    t, r = next((t, r) for p, t, r in rep.hours if p == pl.pump)
                    ch.append(Choice(f"pump {pl.pump} bypass", "left to today's controls", (
                        f"tied to the pump's thresholds, {', '.join(pl.bypass)} made today's "
                        f"control as thresholds run {pl.pump} {r:.2f} h against today's "
                        f"{t:.2f} h; left to today's own controls it runs "
                        + next(f"{a:.2f} h" for p, _, a in again.hours if p == pl.pump))))
            plans, rep = untied, again
    # a pump that runs all day with no control is today only while its translation runs it
    # as today; one that does not (EPANET stops it at a full tank, a threshold does not)
    # keeps today's control, and its lags are then controlled without an order
    off = {p for p, _, _ in rep.differing()} & {pl.pump for pl in plans if pl.always_on and pl.controlled}
    if not rep.reproduced and off:
        hours = {p: (t, r) for p, t, r in rep.hours}

        def kept_plan(pl: PumpPlan) -> PumpPlan:
            if pl.pump in off:
                t, r = hours[pl.pump]
                return replace(pl, controlled=False, lag_of=None, why=pl.why + (
                    f"; run as those thresholds it ran {r:.2f} h against today's {t:.2f} h: it "
                    "keeps today's control"))
            if pl.lag_of in off:
                return replace(pl, lag_of=None, why=pl.why + f"; its lead {pl.lag_of} keeps "
                               "today's control: no order")
            return pl

        kept = [kept_plan(pl) for pl in plans]
        try:  # (a site left with no pump to control keeps them: a start that is not today
            # beats nothing to learn, and the replay's finding says how far it is)
            again = (replay_today(_site(info, kept, tariff, feas), info, translated=_on_junctions(kept))
                     if any(pl.controlled for pl in kept) else None)
        except WdnError:
            again = None
        if again is not None and (again.reproduced or _hours_off(again) < _hours_off(rep)):
            plans, rep = kept, again
    if rep.allowance_m > feas.pressure_allowance_m:
        feas = replace(feas, pressure_allowance_m=rep.allowance_m)
        cause = ("its junction sensors' pressures are not the tanks' levels" if rep.translated
                 else "EPANET times level controls exactly and checks rules each second")
        ch.append(Choice("pressure_allowance_m", f"{rep.allowance_m:g}", (
            f"today's control run as threshold rules falls {rep.shortfall_m * 1000:.1f} mm below "
            f"today's minimum pressure at junction {rep.shortfall_at} ({cause}): a junction below "
            "the service pressure today may go this much lower, so that today's control stays a "
            "feasible start")))
    why = why_not_today(info, {pl.pump: pl.bypass for pl in plans if pl.controlled})
    return feas, ch, finding(rep, why), plans, dict(rep.today_starts)


def _pump_choices(plans: list[PumpPlan], switched: set[str]) -> list[Choice]:
    """Each pump: controlled or left as today, its sensor, its grids, and why."""
    out = []
    for pl in plans:
        state = "controlled" if pl.controlled else "left as today (commented out)"
        reason = pl.why
        if not pl.controlled and pl.grids is not None and pl.pump not in switched and not pl.always_on:
            reason = "today's controls do not switch it; " + pl.why
        out.append(Choice(f"pump {pl.pump}", f"{state}; sensor {pl.sensor or '-'}"
                          + (f" ({pl.sensor_kind})" if pl.sensor else ""), reason))
        if pl.grids is not None:
            out.append(Choice(f"pump {pl.pump} grids",
                              f"lower {grid_text(pl.grids.lower)}, upper {grid_text(pl.grids.upper)}",
                              pl.grids.why))
    return out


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
    zero = zero_speed_pumps(wn)
    switched = {p.id for p in info.pumps if any(p.id in c.targets for c in info.controls)}
    runs = {p.pump for p in today.run.pumps if p.hours_on > 0} if today.ok else set()
    choices: list[Choice] = []
    # running with no control: always ON today, as thresholds at the top of their grids on
    # the tank they fill, so that today's control is a point of the space (the first night
    # starts from it); on a junction, where no pump is switched, offered as they are
    unswitched = (runs - switched) - zero
    if not switched - zero:
        if runs - zero:
            choices.append(Choice("pumps", ", ".join(sorted(runs - zero)), "no control switches any "
                                  "pump today: the pumps that run today are offered for control, "
                                  "on a tank today's ON all day as thresholds at the top of "
                                  "its grids"))
    elif unswitched:
        choices.append(Choice("pumps", ", ".join(sorted(unswitched)), "no control switches them "
                              "but they run today: they are offered for control too, today's "
                              "ON all day as thresholds at the top of their grids"))
    offered = switched | runs
    index = control_reads(wn)
    plans = [_plan_pump(wn, info, p.id, today, p.id in offered, sensors, p.id in zero, index,
                        always_on=p.id in unswitched, alone=not switched - zero)
             for p in info.pumps]
    plans = _stations(plans, index, today)
    at = len(choices)  # the pumps' choices go here, once the replay has had its say
    tariff, why_tariff = inp_tariff(wn, info)
    own = tariff is not None
    if tariff is None:
        tariff = example_tariff(info)
        choices.append(Choice("tariff", "an example two-level tariff", "EDIT: put your own prices; "
                              f"block edges lie on the network's pattern step ({why_tariff})"))
    else:
        choices.append(Choice("tariff", "the INP's [ENERGY] prices", why_tariff + "; EDIT: check "
                              "them against your contract"))
    periods = tariff_periods(tariff)
    choices.append(Choice("periods", ", ".join(f"{p.name} {_hhmm(p.start_s)}-{_hhmm(p.end_s)}" for p in periods),
                          "their edges are the tariff's price changes: night is the cheapest "
                          "price's longest run" if len(periods) > 1 else "a flat tariff: one "
                          "period, the whole day"))
    pid, length = longest_pattern(info)
    choices.append(Choice("objective", f"{HORIZON_DAYS} consecutive days", (
        "the days the gate's multi-day check replays: each candidate is evaluated over them, the "
        "tanks carried over, the cost their mean day, so that the best found is judged on the "
        "horizon it was learned on"
        + (f" (demand pattern {pid} covers {length / 3600:g} h)" if auto_days(info) > 1 else "")
        + "; [objective] days = 1 evaluates one day, seven times faster")))
    feas, fch = _feasibility(info, today, plans)
    choices += fch
    if today.ok:
        feas, rch, replayed, plans, starts = _replay(info, plans, tariff, feas)
        choices += rch
        feas, choices = _starts_over_horizon(info, plans, tariff, feas, choices, starts)
        limits = feasibility.calibrate(today.run, info.demand_junctions, feas)
        found = today_infeasible(feasibility.check(today.run, limits))
        found = found or replayed  # today's own failure says more than its translation's
        findings = sorted(findings + found, key=lambda f: f.severity != "fatal")
    choices[at:at] = _pump_choices(plans, switched)
    if not any(p.controlled for p in plans) and not any(f.code == "no_pumps" for f in findings):
        findings.insert(0, Finding("fatal", "no_controllable_pump",
                                   "no pump can be put under threshold control (none that "
                                   "runs or is switched today has a usable sensor)", (), "",
                                   "see the findings below"))
    return Proposal(info, tuple(plans), tariff, feas, tuple(choices), Diagnosis(tuple(findings)),
                    today.run.energy_cost if today.ok else float("nan"), tariff_from_inp=own)


def init_site(network: str | Path, out: str | Path | None = None, history: str | Path | None = None,
              sensors: str = "auto", force: bool = False) -> InitResult:
    """Propose a site for ``network`` and write its TOML (``out`` None: text only).

    An existing ``out`` (an operator's edited config) is never replaced unless ``force``.

    Raises
    ------
    NetworkError, InputError
        the INP or the history cannot be read.
    """

    if out is not None and Path(out).exists() and not force:
        raise InputError(f"{out}: the file exists; init does not replace a site config "
                         "(use --force, or another --out)")
    if out is not None:
        check_output(out, "--out")
        today_csv = Path(out).with_name(f"{Path(out).stem}_today.csv")
        for written, flag in ((Path(out), "--out"), (today_csv, "today's thresholds CSV")):
            for given, what in ((network, "the network"), (history, "the --history file")):
                if given is not None and written.resolve() == Path(given).resolve():
                    raise OutputError(f"{written}: {flag} names {what}; writing there would "
                                      "replace it: choose another --out")
    prop = propose(network, sensors)
    target = Path(out) if out is not None else Path(network).with_name("site.toml")
    hist = Path(history) if history is not None else None
    if hist is not None and (why := path_problem(hist)) is not None:
        raise InputError(f"{hist}: --history: history file {why}")
    csv_path = target.with_name(f"{target.stem}_today.csv")
    ctl = [p for p in prop.pumps if p.controlled]
    has_today = bool(ctl) and all(p.today_m or p.timer for p in ctl)
    text, ch = render_toml(prop, target, hist, csv_path.name if has_today else None)
    if has_today:
        ch.append(Choice("today's control as thresholds", csv_path.name,
                         "every controlled pump is switched today by two thresholds on its "
                         "sensor: 'evaluate --thresholds' runs them as learned rules would"))
    prop = replace(prop, choices=prop.choices + tuple(ch))
    if hist is not None and prop.diagnosis.ok:  # a config that runs as it is, as promised
        text, prop = _sized_to_history(target, text, prop)
    path = write_atomic(target, text) if out is not None else None
    today = None
    if out is not None and has_today:
        rows = ["pump,period,on_below_m,off_above_m"]
        rows += [f"{_csv(p.pump)},{per.name},{on:.6f},{off:.6f}"
                 for p in ctl for per, (on, off) in _today_rows(p, prop)]
        today = write_atomic(csv_path, "\n".join(rows) + "\n")
    return InitResult(path, text, prop, today)


def _sized_to_history(target: Path, text: str, prop: Proposal) -> tuple[str, Proposal]:
    """The TOML ``text`` (to be written at ``target``) with ``[demand] scenarios`` and,
    where the history holds no run of ``[objective] days``, the days lowered to what its
    clean days give, and the choice said. Read as the site will read it (a copy beside
    ``target``, removed); where it cannot be read so, or the history has no clean day,
    the text stays and the next command says why."""
    from wdn_control.model.horizon import horizon_days
    from wdn_control.model.site import load_site
    from wdn_control.scenarios.history import read_site_history
    from wdn_control.scenarios.select import most_scenarios

    make_folder(target.parent)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".toml")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        site = load_site(tmp)
        d, days = site.cfg.demand, horizon_days(site.cfg, site.info)
        prof = read_site_history(d, site.info.pattern_step_s)
    except WdnError:
        return text, prop
    finally:
        os.unlink(tmp)
    most = {k: most_scenarios(prof, d.columns, d.select, d.window_days, k) for k in range(days, 0, -1)}
    if most[days] >= d.scenarios:
        return text, prop
    fit = next((k for k, n in most.items() if n >= 1), None)
    if fit is None:
        why = (f"the history has no clean day in the last window_days = {d.window_days} days: "
               "no scenario can be drawn; see 'wdn-control scenarios' for its cleaning report")
        return text, replace(prop, choices=prop.choices + (Choice("[demand] scenarios", "none", why),))
    n = min(d.scenarios, most[fit])
    lines = [f"scenarios = {n}  # the most the history's clean days give (init)"
             if ln == f"scenarios = {d.scenarios}" and n != d.scenarios else
             f"days = {fit}  # the longest run of clean days in the history (init)"
             if ln == f"days = {days}" and fit != days else ln for ln in text.split("\n")]
    why = (f"the history's clean days in the last {d.window_days} give {most[fit]} "
           f"{'day(s)' if fit == 1 else f'run(s) of {fit} consecutive days'}"
           + ("" if fit == days else f", none of {days}: [objective] days = {fit}")
           + "; raise them as the history grows")
    choices = tuple(Choice(c.subject, f"{fit} consecutive day(s)", f"{c.why}; lowered to the "
                           f"longest run of clean days in the history ({fit})")
                    if c.subject == "objective" and fit != days else c for c in prop.choices)
    return "\n".join(lines), replace(prop, choices=choices + (Choice("[demand] scenarios", str(n), why),))


def _today_rows(pl: PumpPlan, prop: Proposal) -> list[tuple[Period, tuple[float, float]]]:
    """Each period of a controlled pump with today's control there as thresholds (m)."""
    periods = pump_periods(pl, prop.tariff)
    if not pl.timer:
        return [(per, pl.today_m) for per in periods]
    tank = next(t for t in prop.info.tanks if t.id == pl.sensor)
    pair = {on: timer_pair(on, pl.grids.lower.values(), pl.grids.upper.values(), _band_of(pl),
                           tank.min_level_m, tank.max_level_m) for on in (True, False)}
    return [(per, pair[timer_runs(pl.timer, per.start_s)]) for per in periods]


def _csv(text: str) -> str:
    """A CSV field, inert in a spreadsheet (:func:`inert_cell`) and quoted when it holds a
    comma, a quote or a line break."""
    text = inert_cell(text)
    return '"' + text.replace('"', '""') + '"' if re.search(r'[",\r\n]', text) else text
