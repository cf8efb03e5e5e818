"""Write the INP files that EPANET runs: the current control, or threshold rules.

Both come from the site's INP through WNTR (the model and writer), set to a 24-h day,
with the tariff in ``[ENERGY]`` (price 1 per kWh times a price pattern holding the
tariff), ``ENERGY YES`` in ``[REPORT]``, and per-pump prices removed so that the site
tariff applies to every pump. For threshold control, the controls and rules acting on
the controlled pumps are removed (all others kept), so are their speed patterns (each
runs at its run speed, :func:`drop_speed_patterns`), and the thresholds written in one of
two forms (:mod:`wdn_control.formats.rules`): simple controls at the head of
``[CONTROLS]`` (what the evaluator runs, periods switched by it; standalone where every
period is the whole day), or rules at the head of ``[RULES]`` with a 2-s rule step (the
standalone form of periods). The INP's own rule time step is kept otherwise.
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from wdn_control.formats.rules import (
    STANDALONE_RULE_STEP_S,
    ControlSlot,
    controls_block,
    level_to_inp,
    rules_block,
    tank_controls,
)
from wdn_control.model.config import SiteConfig
from wdn_control.model.inpcompat import read_network
from wdn_control.model.network import NetworkInfo, control_actions
from wdn_control.model.problem import ThresholdSet, ThresholdSpace
from wdn_control.model.tariff import DAY_S

if TYPE_CHECKING:  # WNTR is imported where an INP is written: a pool worker runs given texts
    import wntr

TARIFF_PATTERN = "WDN_TARIFF"
CONTROLS, RULES = "controls", "rules"  # the two forms of threshold control


@dataclass(frozen=True)
class InpText:
    """An INP file's text and, for threshold control as simple controls, where each
    threshold sits (empty for the current control and for the rules form)."""

    text: str
    slots: tuple[ControlSlot, ...] = ()


def pressure_step(cfg: SiteConfig, info: NetworkInfo) -> int | None:
    """The hydraulic step (s) the site's INPs are written with where a threshold reads a
    junction's pressure and ``[simulation] pressure_step_s`` is shorter than the INP's
    own; None: the INP's step."""
    s = cfg.simulation.pressure_step_s
    if s and any(not p.sensor_is_tank for p in cfg.pumps) and s < info.hydraulic_step_s:
        return int(s)
    return None


def standalone_form(space: ThresholdSpace) -> str:
    """The form of an INP that EPANET runs alone as the evaluator runs it: controls where
    every period is the whole day, rules (clock windows) otherwise."""
    return CONTROLS if all(q.period.whole_day for q in space.pairs) else RULES


def run_speeds(info: NetworkInfo, space: ThresholdSpace) -> dict[str, float]:
    """The controlled pumps that threshold control starts at a speed setting other than
    1 (a speed pattern's, :func:`~wdn_control.model.network.speed_range`): pump id -> speed."""
    controlled = {q.pump for q in space.pairs}
    return {p.id: p.run_speed for p in info.pumps if p.id in controlled and p.run_speed != 1.0}


def threshold_block(space: ThresholdSpace, thresholds: ThresholdSet, info: NetworkInfo,
                    form: str, unit: str | None = None) -> tuple[str, str, tuple[ControlSlot, ...]]:
    """The section header and the threshold lines of ``form`` (what heads that section
    in the INP, and ``rules.txt``), and for controls where each threshold sits;
    ``unit``: pressures in that unit instead of the INP's (``rules.txt``)."""
    fu, speeds = info.flow_units, run_speeds(info, space)
    if form == RULES:
        tanks = {t.id: (t.min_level_m, t.max_level_m) for t in info.tanks}
        return "[RULES]", rules_block(space, thresholds, fu, exact=True, unit=unit, speeds=speeds,
                                      tank_range=tanks)[0], ()
    if form == CONTROLS:
        return ("[CONTROLS]", *controls_block(space, thresholds, fu, unit, speeds=speeds))
    raise ValueError(f"unknown form {form!r}")


def drop_speed_patterns(wn: wntr.network.WaterNetworkModel, info: NetworkInfo,
                        pumps: Sequence[str]) -> None:
    """Each of ``pumps`` that has a speed pattern runs at its run speed instead: EPANET
    sets such a pump from its pattern at every hydraulic step, which would re-open it
    after every rule that stops it (the thresholds now say when it runs)."""
    wanted = set(pumps)
    for p in info.pumps:
        if p.id in wanted and p.speed_pattern:
            link = wn.get_link(p.id)
            link.speed_timeseries.pattern_name = None
            link.base_speed = p.run_speed
            if link.initial_setting:  # a pump open at 00:00 starts at that speed
                link.initial_setting = p.run_speed


def controls_replaced(wn: wntr.network.WaterNetworkModel, pumps: Sequence[str]) -> list[str]:
    """Names of the controls and rules whose actions act on any of ``pumps``."""
    wanted = set(pumps)
    return [name for name, ctl in wn.controls()
            if any(a.target()[0].name in wanted for a in control_actions(ctl))]


def write_inp(cfg: SiteConfig, info: NetworkInfo, *,
              space: ThresholdSpace | None = None, thresholds: ThresholdSet | None = None,
              patterns: Mapping[str, Sequence[float]] | None = None,
              initial_status: Mapping[str, bool] | None = None,
              form: str = CONTROLS) -> InpText:
    """The INP text of one day under the current control or under ``thresholds``.

    Parameters
    ----------
    cfg : the site (tariff and controlled pumps).
    info : the network description.
    space, thresholds : give both for threshold control; neither for the current control.
    patterns : demand pattern id -> multipliers to use instead of the INP's (a scenario).
    initial_status : link id -> open at 00:00 (the learned rules' start,
        :meth:`~wdn_control.model.problem.ThresholdSpace.start_status`); an opened pump
        runs at speed 1 unless the INP sets another.
    form : ``controls`` (the evaluator's; with periods it needs the evaluator to enable
        them) or ``rules`` (standalone with periods); see :func:`standalone_form`.
    """
    from wntr.network.base import LinkStatus

    wn = read_network(info.path)
    wn.options.time.duration = DAY_S
    step = pressure_step(cfg, info)
    if step:  # a junction's pressure is recomputed at least this often
        wn.options.time.hydraulic_timestep = step
    if patterns:
        for pid, mult in patterns.items():
            wn.get_pattern(pid).multipliers = list(mult)
    prices = cfg.tariff.pattern(info.pattern_step_s, info.pattern_zero_clock_s)
    if TARIFF_PATTERN in wn.pattern_name_list:
        wn.remove_pattern(TARIFF_PATTERN)
    wn.add_pattern(TARIFF_PATTERN, list(prices))
    wn.options.energy.global_price = 1.0 / 3.6e6  # 1 currency/kWh; WNTR stores per J
    wn.options.energy.global_pattern = TARIFF_PATTERN
    wn.options.energy.demand_charge = cfg.tariff.demand_charge
    wn.options.report.status = "NO"  # a status log of every switch is not needed
    for p in wn.pump_name_list:
        pump = wn.get_link(p)
        pump.energy_price = None
        pump.energy_pattern = None
    speeds = run_speeds(info, space) if space is not None else {}
    for lid, on in (initial_status or {}).items():
        link = wn.get_link(lid)
        link.initial_status = LinkStatus.Open if on else LinkStatus.Closed
        if on and link.link_type == "Pump" and not link.initial_setting:
            link.initial_setting = speeds.get(lid, 1.0)
    slots: tuple[ControlSlot, ...] = ()
    block = ""
    if space is not None:
        if thresholds is None:
            raise ValueError("threshold control needs thresholds")
        for name in controls_replaced(wn, [x for q in space.pairs for x in (q.pump, *q.bypass)]):
            wn.remove_control(name)
        drop_speed_patterns(wn, info, [q.pump for q in space.pairs])
        _, block, slots = threshold_block(space, thresholds, info, form)
        if form == RULES:
            wn.options.time.rule_timestep = STANDALONE_RULE_STEP_S
    text = _written(wn, info)
    if form == RULES and space is not None:
        text, block = _tank_controls_with_rules(wn, info, space, text, block)
    if block:
        head = "[RULES]\n" if form == RULES else "[CONTROLS]\n"
        if head not in text:
            raise ValueError(f"WNTR wrote no {head.strip()} section")
        text = text.replace(head, head + block + "\n", 1)
    return InpText(_title(_energy_report_on(text), cfg, space is not None), slots)


def _written(wn: wntr.network.WaterNetworkModel, info: NetworkInfo) -> str:
    import wntr

    with tempfile.TemporaryDirectory(prefix="wdn-inp-") as tmp:
        out = Path(tmp) / "model.inp"
        wntr.network.write_inpfile(wn, str(out), units=info.flow_units)
        return out.read_text()


def _tank_controls_with_rules(wn: wntr.network.WaterNetworkModel, info: NetworkInfo,
                              space: ThresholdSpace, text: str, block: str) -> tuple[str, str]:
    """The INP's other level controls on a threshold tank, moved into ``[RULES]``.

    EPANET times a control to the second but checks rules every rule step: a threshold
    equal to another pump's level on the same tank (a lead/lag station) would switch a
    second apart and the second switch might never come. As rules, both are checked on
    the same clock, as the evaluator's controls are. A rule does not act at 00:00, where
    a control does: the link's status at 00:00 is set to what its control gives there.
    """
    from wntr.network.base import LinkStatus

    tanks = {q.sensor for q in space.pairs if q.sensor_is_tank}
    head, sep, rest = text.partition("[CONTROLS]\n")
    if not tanks or not sep:
        return text, block
    body = rest.partition("\n[")[0]
    moved = tank_controls(body, tanks)
    if not moved:
        return text, block
    changed = False
    for c in moved:  # EPANET applies a control at 00:00: the rule cannot, the status does
        lvl = level_to_inp(wn.get_node(c.tank).init_level, info.flow_units)
        opens = c.opens()
        link = wn.get_link(c.link)
        if c.holds(lvl) and opens is not None and (link.initial_status == LinkStatus.Open) != opens:
            link.initial_status = LinkStatus.Open if opens else LinkStatus.Closed
            if opens and link.link_type == "Pump" and not link.initial_setting:
                link.initial_setting = 1.0
            changed = True
    if changed:
        text = _written(wn, info)
        head, sep, rest = text.partition("[CONTROLS]\n")
        body = rest.partition("\n[")[0]
    drop = {c.line for c in tank_controls(body, tanks)}
    kept = "\n".join(ln for ln in body.splitlines() if ln not in drop)
    text = head + sep + kept + rest[len(body):]
    rules = ["; the INP's own level controls on the threshold tanks, as rules (one clock)"]
    lim = {t.id: (level_to_inp(t.min_level_m, info.flow_units), level_to_inp(t.max_level_m, info.flow_units))
           for t in info.tanks}
    rules += [c.rule(k + 1, lim.get(c.tank)) for k, c in enumerate(moved)]
    return text, block + "\n" + "\n".join(rules)


def _energy_report_on(text: str) -> str:
    """``ENERGY YES`` in ``[REPORT]`` (WNTR 1.5 writes the STATUS value there instead)."""
    head, sep, rest = text.partition("[REPORT]\n")
    if not sep:
        raise ValueError("WNTR wrote no [REPORT] section")
    body, nxt, tail = rest.partition("\n[")
    lines = [ln for ln in body.splitlines() if not ln.strip().upper().startswith("ENERGY")]
    lines.insert(0, "ENERGY     YES")
    return head + sep + "\n".join(lines) + "\n" + nxt + tail


def comment_text(text: str, limit: int = 60) -> str:
    """User text made safe for one INP line: no line break or control character (which
    would start a new line, and so a section), cut to ``limit`` characters."""
    flat = "".join(ch if ch.isprintable() else " " for ch in str(text))
    flat = " ".join(flat.split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


def _title(text: str, cfg: SiteConfig, rules: bool) -> str:
    what = "learned threshold rules" if rules else "current control"
    line = f"wdn-control: site {comment_text(cfg.name)}, {what}, 24 h, tariff in [ENERGY]"
    head, sep, rest = text.partition("[TITLE]\n")  # plain text: no regex sees user text
    return head + sep + line + "\n" + rest if sep else text
