"""Write the INP files that EPANET runs: the current control, or threshold rules.

Both come from the site's INP through WNTR (the model and writer), set to a 24-h day,
with the tariff in ``[ENERGY]`` (price 1 per kWh times a price pattern holding the
tariff), ``ENERGY YES`` in ``[REPORT]``, and per-pump prices removed so that the site
tariff applies to every pump. For threshold control, the controls and rules acting on
the controlled pumps are removed (all others kept) and the wdn-control rules are put at
the head of ``[RULES]``.
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import wntr
from wntr.network.base import LinkStatus

from wdn_control.formats.rules import RuleSlot, rules_block
from wdn_control.model.config import SiteConfig
from wdn_control.model.network import NetworkInfo, control_actions
from wdn_control.model.problem import ThresholdSet, ThresholdSpace
from wdn_control.model.tariff import DAY_S

TARIFF_PATTERN = "WDN_TARIFF"
# Rules are checked every RULE_STEP_S seconds between hydraulic steps (EPANET's default
# is a tenth of the hydraulic step): a PLC reads its sensor continuously, and a tank-level
# rule then switches when a level control would (EPANET times those exactly).
RULE_STEP_S = 1


@dataclass(frozen=True)
class InpText:
    """An INP file's text and, for threshold control, where each threshold sits."""

    text: str
    slots: tuple[RuleSlot, ...] = ()


def controls_replaced(wn: wntr.network.WaterNetworkModel, pumps: Sequence[str]) -> list[str]:
    """Names of the controls and rules whose actions act on any of ``pumps``."""
    wanted = set(pumps)
    return [name for name, ctl in wn.controls()
            if any(a.target()[0].name in wanted for a in control_actions(ctl))]


def write_inp(cfg: SiteConfig, info: NetworkInfo, *,
              space: ThresholdSpace | None = None, thresholds: ThresholdSet | None = None,
              patterns: Mapping[str, Sequence[float]] | None = None,
              initial_status: Mapping[str, bool] | None = None) -> InpText:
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
    """
    wn = wntr.network.WaterNetworkModel(str(info.path))
    wn.options.time.duration = DAY_S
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
    wn.options.time.rule_timestep = RULE_STEP_S
    for p in wn.pump_name_list:
        pump = wn.get_link(p)
        pump.energy_price = None
        pump.energy_pattern = None
    for lid, on in (initial_status or {}).items():
        link = wn.get_link(lid)
        link.initial_status = LinkStatus.Open if on else LinkStatus.Closed
        if on and link.link_type == "Pump" and not link.initial_setting:
            link.initial_setting = 1.0
    slots: tuple[RuleSlot, ...] = ()
    block = ""
    if space is not None:
        if thresholds is None:
            raise ValueError("threshold control needs thresholds")
        for name in controls_replaced(wn, [x for q in space.pairs for x in (q.pump, *q.bypass)]):
            wn.remove_control(name)
        block, slots = rules_block(space, thresholds, info.flow_units)
    with tempfile.TemporaryDirectory(prefix="wdn-inp-") as tmp:
        out = Path(tmp) / "model.inp"
        wntr.network.write_inpfile(wn, str(out), units=info.flow_units)
        text = out.read_text()
    text = text.replace("[RULES]\n", "[RULES]\n" + block + "\n", 1) if block else text
    return InpText(_title(_energy_report_on(text), cfg, space is not None), slots)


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
