"""EPANET text for threshold control, in the INP's own units: simple controls and rules.

**Simple controls** (:func:`controls_block`) are what the evaluator runs. Per pump and
period two controls carry the paper's hysteresis::

    LINK 335 OPEN IF NODE 40 BELOW 12.8
    LINK 335 CLOSED IF NODE 40 ABOVE 14.5

EPANET times a control on a tank level exactly (it cuts the hydraulic step at the second
the level reaches the threshold) and applies one on a junction's pressure at every
hydraulic solution. A control has no clock window, so with more than one period the
evaluator gives a period's controls their thresholds while it is in force (an unreachable
level outside it) and cuts the hydraulic step at its edges; each :class:`ControlSlot`
says which period a control belongs to. Where every pump has one whole-day period the controls alone are the standalone INP.

**Rules** (:func:`rules_block`) are the standalone form of periods, for EPANET alone (it
can enable a control only through the toolkit). Per pump and period two rules::

    RULE 335_578394_DAY_ON
    IF SYSTEM CLOCKTIME >= 6:00 AM
    AND SYSTEM CLOCKTIME < 11:00 PM
    AND JUNCTION 40 PRESSURE < 12.8
    AND PUMP 335 STATUS = CLOSED
    THEN PUMP 335 STATUS = OPEN

With a tank as sensor the premise is ``TANK T1 LEVEL < 2.1`` (feet in US-unit files).

A window across midnight is two rules, ``..._ON1`` from its start to midnight and
``..._ON2`` from midnight to its end: no rule mixes OR with AND, so a PLC that binds AND
before OR reads the text as EPANET does (EPANET folds premises left to right). Rules
are checked every rule time step; written with a 2-s step (:data:`STANDALONE_RULE_STEP_S`) they switch within two
seconds of the controls' exact time. A premise's value is moved by EPANET's tolerance so
that the rule switches at the threshold itself, and a threshold at its tank's minimum or
maximum level is written to hold at the full (empty) tank (:func:`exact_premise`): a
full tank never passes its maximum.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

from wdn_control.model.config import Period
from wdn_control.model.problem import ThresholdSet, ThresholdSpace
from wdn_control.model.tariff import DAY_S
from wdn_control.model.units import from_metres, inp_pressure_unit, inp_units, length_from_metres, level_unit

MAX_ID = 31  # EPANET's MAXID
# The rule time step of a standalone INP whose thresholds change with the clock (rules),
# s: a rule switches within this of the exact crossing. Not 1 s: EPANET 2.3 updates tank
# levels at every rule step and snaps a tank that is filling to empty when it is within
# one second's inflow of empty (tanklevels: V - q <= Vmin), so under 1-s steps a tank at
# its minimum never fills (ky4's T-2: 22.5 pump hours instead of today's 12.3).
STANDALONE_RULE_STEP_S = 2
RULE_TOL = 1e-3  # EPANET's tolerance on a rule premise's value, in the INP's units
# how near its own limit a full (empty) tank's level must come for a rule there to hold,
# INP units: far above EPANET's rounding of a tank's level, far below any switching error
LIMIT_EPS = 1e-6


@dataclass(frozen=True)
class RuleSlot:
    """Where one decision coordinate lives in the rules: 1-based rule id, premise index."""

    coordinate: int
    rule_id: str
    premise: int


@dataclass(frozen=True)
class ControlSlot:
    """One simple control of threshold control: which coordinate sets its level, where it
    is (1-based index in ``[CONTROLS]``) and the period it acts in (``None``: all day)."""

    coordinate: int
    control: int
    period: Period | None


def clock_text(s: int) -> str:
    """Clock time in EPANET's rule syntax: ``11:00 PM``."""
    s %= DAY_S
    h, m = divmod(s // 60, 60)
    suffix = "AM" if h < 12 else "PM"
    h12 = h % 12 or 12
    return f"{h12}:{m:02d} {suffix}"


HASH_LEN = 6  # hex digits of the stable suffix: 16.7 million values per (pump, period)


def rule_id(pump: str, period: str, kind: str) -> str:
    """A rule id within EPANET's 31 characters, unique by construction.

    The readable part (the pump id with characters outside ``[A-Za-z0-9_.-]`` replaced,
    cut to fit) is followed by a short hash of the exact pump id and period, so pumps
    ``P<1>`` and ``P(1)``, or two long ids that share their first 20 characters, get
    different ids: ``P_1__3f9a1c_DAY_ON``. :func:`rules_block` checks for collisions.
    """
    import hashlib

    digest = hashlib.sha1(f"{pump}\x00{period}".encode("utf-8")).hexdigest()[:HASH_LEN]
    base = re.sub(r"[^A-Za-z0-9_.-]", "_", pump)
    per = period.upper()[:8]
    tail = f"_{digest}_{per}_{kind}"
    return (base[: max(1, MAX_ID - len(tail))] + tail)[:MAX_ID]


@lru_cache(maxsize=None)
def _per_metre(flow_units: str) -> float:
    return 1.0 / inp_units(flow_units).pressure_m


@lru_cache(maxsize=None)
def _length_per_metre(flow_units: str) -> float:
    return 1.0 / inp_units(flow_units).length_m


def pressure_to_inp(value_m: float, flow_units: str) -> float:
    """Metres of head -> the INP's pressure unit (psi for US units), rounded as written.

    The rules text and the in-memory premise values both come from here, so that a file
    and the evaluator hold the very same numbers.
    """
    return float(f"{value_m * _per_metre(flow_units):.6g}")


def level_to_inp(value_m: float, flow_units: str) -> float:
    """A tank level in metres -> the INP's length unit (feet for US units), as written.

    EPANET compares ``TANK id LEVEL`` premises with head less elevation in length units
    (in US-unit files a tank's pressure is psi while its level is feet).
    """
    return float(f"{value_m * _length_per_metre(flow_units):.6g}")


def threshold_to_inp(value_m: float, flow_units: str, tank: bool) -> float:
    """A threshold in metres -> the value its rule premise holds (level or pressure)."""
    return level_to_inp(value_m, flow_units) if tank else pressure_to_inp(value_m, flow_units)


def _value(value_m: float, flow_units: str, tank: bool, unit: str | None) -> float:
    """A threshold as its premise holds it: in the INP's units, or with ``unit`` (m, bar,
    psi) in that pressure unit and its level unit (ft beside psi)."""
    if unit is None:
        return threshold_to_inp(value_m, flow_units, tank)
    v = length_from_metres(value_m, level_unit(unit)) if tank else from_metres(value_m, unit)
    return float(f"{v:.6g}")


def exact_premise(value: float, below: bool, limit: float | None = None) -> float:
    """The premise value at which a rule switches where a control at ``value`` does.

    EPANET holds ``x < v`` up to ``v + RULE_TOL`` and ``x > v`` from ``v - RULE_TOL``: the
    value is moved by :data:`RULE_TOL` the other way. A tank's level reaches its own
    minimum or maximum (``limit``, the one on the switching side) and never passes it,
    and a full tank's level may read a hair below its maximum: a threshold within
    :data:`RULE_TOL` of the limit is written to hold from :data:`LIMIT_EPS` inside it, at
    the full (empty) tank, as EPANET's control there does (it is lenient by a second's
    flow), where at the limit itself the rule would hold or not by rounding.
    """
    if limit is not None and abs(value - limit) <= RULE_TOL:
        return limit - RULE_TOL + LIMIT_EPS if below else limit + RULE_TOL - LIMIT_EPS
    return value - RULE_TOL if below else value + RULE_TOL


def _unit_line(kind: str, flow_units: str, unit: str | None) -> str:
    """The header comment that says the block's units (and when they are not the INP's)."""
    p = unit or inp_pressure_unit(flow_units)
    line = f"; wdn-control threshold {kind}: pressure values in {p}, tank levels in {level_unit(p)}"
    if unit is not None and unit != inp_pressure_unit(flow_units):
        line += (f" (not this INP's {inp_pressure_unit(flow_units)}: for EPANET load rules.inp, "
                 "which is written in the INP's units)")
    return line


def _windows(period: Period) -> list[list[str]]:
    """The clock premises of a period, one list per rule: a window across midnight is two
    rules (from its start to midnight, from midnight to its end), so that no rule mixes
    OR with AND and the text reads the same under any operator precedence."""
    if period.whole_day:
        return [[]]
    a, b = clock_text(period.start_s), clock_text(period.end_s)
    if period.wraps:
        return [[f"SYSTEM CLOCKTIME >= {a}"], [f"SYSTEM CLOCKTIME < {b}"]]
    if period.end_s == DAY_S:
        return [[f"SYSTEM CLOCKTIME >= {a}"]]
    if period.start_s == 0:
        return [[f"SYSTEM CLOCKTIME < {b}"]]
    return [[f"SYSTEM CLOCKTIME >= {a}", f"AND SYSTEM CLOCKTIME < {b}"]]


def rules_block(space: ThresholdSpace, ts: ThresholdSet, flow_units: str,
                exact: bool = False, unit: str | None = None,
                speeds: Mapping[str, float] | None = None,
                tank_range: Mapping[str, tuple[float, float]] | None = None,
                ) -> tuple[str, tuple[RuleSlot, ...]]:
    """The rules for a candidate, and where each coordinate sits.

    Parameters
    ----------
    space : the site's search space.
    ts : thresholds, metres.
    flow_units : the INP's flow units (``GPM``, ``LPS``...), which fix the pressure unit.
    exact : write each premise value less (``<``) or plus (``>``) EPANET's tolerance
        :data:`RULE_TOL`, which EPANET adds to them: the standalone form, which switches
        at the thresholds themselves, as the evaluator's controls do.
    unit : write pressures in this unit (m, bar, psi) and levels in its level unit instead
        of the INP's (``rules.txt`` in the site's export unit; EPANET reads the INP's).
    speeds : pump id -> the speed setting its ON action gives (:func:`on_action`); a pump
        not named is opened (speed 1).
    tank_range : tank id -> its minimum and maximum level (m): with ``exact``, a threshold
        at a tank's limit is written to hold there (:func:`exact_premise`).

    Returns
    -------
    text, slots
        ``text`` has no ``[RULES]`` header; ``slots`` locate each coordinate (a window across midnight: in two rules).
    """
    lines: list[str] = [_unit_line("rules", flow_units, unit)]
    if exact:
        lines.append(f"; each value is its threshold less (ON) or plus (OFF) {RULE_TOL:g}, EPANET's "
                     "premise tolerance, so that a rule switches at the threshold itself")
    slots: list[RuleSlot] = []
    tau = space.tau
    for j, q in enumerate(space.pairs):
        t = ts.get(q.pump, q.period.name)
        windows = _windows(q.period)
        for kind, op, value, status, action, coord in (
                ("ON", "<", t.on_below_m, "CLOSED", "OPEN", j),
                ("OFF", ">", t.off_above_m, "OPEN", "CLOSED", j + tau)):
            what = f"TANK {q.sensor} LEVEL" if q.sensor_is_tank else f"JUNCTION {q.sensor} PRESSURE"
            v = _value(value, flow_units, q.sensor_is_tank, unit)
            if exact:  # EPANET holds "< v" up to v + 0.001: the premise at v - 0.001 holds below v
                lim = (tank_range or {}).get(q.sensor) if q.sensor_is_tank else None
                edge = None if lim is None else _value(lim[0] if op == "<" else lim[1],
                                                       flow_units, True, unit)
                v = exact_premise(v, op == "<", edge)
            for k, window in enumerate(windows, 1):
                rid = rule_id(q.pump, q.period.name, kind if len(windows) == 1 else f"{kind}{k}")
                prem = list(window)
                prem.append(f"{'AND' if prem else 'IF'} {what} {op} {v:.10g}")
                slots.append(RuleSlot(coord, rid, len(prem)))
                prem.append(f"AND PUMP {q.pump} STATUS = {status}")
                if not prem[0].startswith("IF"):
                    prem[0] = "IF " + prem[0]
                lines.append(f"RULE {rid}")
                lines.extend(prem)
                lines.append(f"THEN PUMP {q.pump} " + (_rule_on(q.pump, speeds) if action == "OPEN"
                                                        else "STATUS = CLOSED"))
                for b in q.bypass:  # a bypass is closed while its pump runs
                    if status == "OPEN" and q.bypass_open_setting is not None:  # throttled
                        lines.append(f"AND LINK {b} SETTING = {q.bypass_open_setting:.6g}")
                    else:
                        lines.append(f"AND LINK {b} STATUS = {status}")
                lines.append("")
    ids = [s.rule_id for s in slots]
    if len(set(ids)) != len(ids):  # EPANET would keep one of two same-named rules
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"rule ids collide: {', '.join(dup)}")
    return "\n".join(lines), tuple(sorted(slots, key=lambda s: s.coordinate))


def controls_block(space: ThresholdSpace, ts: ThresholdSet, flow_units: str,
                   unit: str | None = None,
                   speeds: Mapping[str, float] | None = None) -> tuple[str, tuple[ControlSlot, ...]]:
    """The simple controls of a candidate, and where each sits.

    Per pump and period: ``LINK pump OPEN IF NODE sensor BELOW on`` and ``LINK pump
    CLOSED IF NODE sensor ABOVE off``; a bypass gets the opposite action on the same
    condition (closed while its pump runs; when it stops, opened, or given the pump's
    ``bypass_open_setting`` where today's rules throttle it). The block goes at the head of ``[CONTROLS]``.

    Parameters
    ----------
    space : the site's search space.
    ts : thresholds, metres.
    flow_units : the INP's flow units, which fix the pressure and length units.
    unit : as for :func:`rules_block` (text for an operator, not for EPANET).
    speeds : as for :func:`rules_block`.

    Returns
    -------
    text, slots
        ``text`` has no ``[CONTROLS]`` header; one slot per control line, in order
        (EPANET's index 1 first: the block heads the section).
    """
    lines = [_unit_line("controls", flow_units, unit)]
    slots: list[ControlSlot] = []
    tau = space.tau
    for j, q in enumerate(space.pairs):
        t = ts.get(q.pump, q.period.name)
        gate = None if q.period.whole_day else q.period
        if gate is not None:
            lines.append(f"; pump {q.pump}, period {q.period.name} "
                         f"({clock_text(q.period.start_s)} to {clock_text(q.period.end_s)}): "
                         "in force in that window only (the evaluator switches them)")
        opened = "OPEN" if q.bypass_open_setting is None else f"{q.bypass_open_setting:.6g}"
        for coord, value, word, pump_action, bypass_action in (
                (j, t.on_below_m, "BELOW", on_action(q.pump, speeds), "CLOSED"),
                (j + tau, t.off_above_m, "ABOVE", "CLOSED", opened)):
            v = f"{_value(value, flow_units, q.sensor_is_tank, unit):.6g}"
            for link, action in ((q.pump, pump_action), *((b, bypass_action) for b in q.bypass)):
                lines.append(f"LINK {link} {action} IF NODE {q.sensor} {word} {v}")
                slots.append(ControlSlot(coord, 1 + len(slots), gate))
    return "\n".join(lines), tuple(slots)


def on_action(pump: str, speeds: Mapping[str, float] | None) -> str:
    """What a simple control that starts ``pump`` sets: ``OPEN`` (EPANET gives speed 1),
    or the pump's speed setting where it runs at another (a control's setting opens a
    closed pump)."""
    v = (speeds or {}).get(pump, 1.0)
    return "OPEN" if v == 1.0 else f"{v:.6g}"


def _rule_on(pump: str, speeds: Mapping[str, float] | None) -> str:
    a = on_action(pump, speeds)
    return "STATUS = OPEN" if a == "OPEN" else f"SETTING = {a}"


_TANK_CONTROL = re.compile(
    r"^\s*(?P<kind>\w+)\s+(?P<link>\S+)\s+(?P<action>\S+)\s+IF\s+(?:NODE|TANK)\s+(?P<tank>\S+)\s+"
    r"(?P<rel>ABOVE|BELOW)\s+(?P<level>[-+0-9.eE]+)\s*(?:;.*)?$", re.I)


@dataclass(frozen=True)
class TankControl:
    """A simple control of the INP on a tank's level (``LINK l OPEN IF TANK t BELOW v``)."""

    line: str
    kind: str  # the link's keyword as written: Pump, Pipe, Valve, Link
    link: str
    action: str  # OPEN, CLOSED or a setting
    tank: str
    below: bool
    level: float  # INP length units

    def holds(self, level: float) -> bool:
        """Whether EPANET's control acts at this level (INP units)."""
        return level <= self.level if self.below else level >= self.level

    def opens(self) -> bool | None:
        """True for OPEN, False for CLOSED, None for a setting."""
        a = self.action.upper()
        return True if a == "OPEN" else False if a == "CLOSED" else None

    def rule(self, k: int, limits: tuple[float, float] | None = None) -> str:
        """The control as a rule that switches where it does, in the standalone form;
        ``limits``: the tank's minimum and maximum level (INP units, :func:`exact_premise`)."""
        edge = None if limits is None else limits[0] if self.below else limits[1]
        v = exact_premise(self.level, self.below, edge)
        obj = self.kind.upper() if self.kind.upper() in ("PUMP", "PIPE", "VALVE") else "LINK"
        a = self.action.upper()
        act = f"STATUS = {a}" if a in ("OPEN", "CLOSED") else f"SETTING = {self.action}"
        return "\n".join([f"RULE WDN_TANK_CONTROL_{k}",
                          f"IF TANK {self.tank} LEVEL {'<' if self.below else '>'} {v:.10g}",
                          f"THEN {obj} {self.link} {act}", ""])


def tank_controls(controls_text: str, tanks: set[str]) -> tuple[TankControl, ...]:
    """The lines of a ``[CONTROLS]`` body that act on the level of one of ``tanks``."""
    out = []
    for line in controls_text.splitlines():
        m = _TANK_CONTROL.match(line)
        if m and m.group("tank") in tanks:
            out.append(TankControl(line, m.group("kind"), m.group("link"), m.group("action"),
                                   m.group("tank"), m.group("rel").upper() == "BELOW",
                                   float(m.group("level"))))
    return tuple(out)
