"""EPANET ``[RULES]`` text for threshold control, in the INP's own units.

Per pump and period two rules carry the paper's hysteresis::

    RULE 335_578394_DAY_ON
    IF SYSTEM CLOCKTIME >= 6:00 AM
    AND SYSTEM CLOCKTIME < 11:00 PM
    AND JUNCTION 40 PRESSURE < 12.8
    AND PUMP 335 STATUS = CLOSED
    THEN PUMP 335 STATUS = OPEN

With a tank as sensor the premise is ``TANK T1 LEVEL < 2.1`` (feet in US-unit files).

A window across midnight is written ``IF CLOCKTIME >= 11 PM OR CLOCKTIME < 6 AM AND ...``:
EPANET folds premises left to right, so the OR rescues only the first premise and the
AND premises that follow apply to the window as a whole (proved by a test). Either way
the pressure premise has the same index in every rule, which lets the evaluator change
thresholds in memory with ``EN_setpremisevalue``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

from wntr.epanet.util import FlowUnits, HydParam, from_si

from wdn_control.model.config import Period
from wdn_control.model.problem import ThresholdSet, ThresholdSpace
from wdn_control.model.tariff import DAY_S

MAX_ID = 31  # EPANET's MAXID


@dataclass(frozen=True)
class RuleSlot:
    """Where one decision coordinate lives in the rules: 1-based rule id, premise index."""

    coordinate: int
    rule_id: str
    premise: int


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
    return float(from_si(FlowUnits[flow_units], 1.0, HydParam.Pressure))


@lru_cache(maxsize=None)
def _length_per_metre(flow_units: str) -> float:
    return float(from_si(FlowUnits[flow_units], 1.0, HydParam.Length))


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


def _window(period: Period) -> list[str]:
    if period.whole_day:
        return []
    a, b = clock_text(period.start_s), clock_text(period.end_s)
    if period.wraps:
        return [f"SYSTEM CLOCKTIME >= {a}", f"OR SYSTEM CLOCKTIME < {b}"]
    if period.end_s == DAY_S:
        return [f"SYSTEM CLOCKTIME >= {a}"]
    if period.start_s == 0:
        return [f"SYSTEM CLOCKTIME < {b}"]
    return [f"SYSTEM CLOCKTIME >= {a}", f"AND SYSTEM CLOCKTIME < {b}"]


def rules_block(space: ThresholdSpace, ts: ThresholdSet, flow_units: str) -> tuple[str, tuple[RuleSlot, ...]]:
    """The rules for a candidate, and where each coordinate sits.

    Parameters
    ----------
    space : the site's search space.
    ts : thresholds, metres.
    flow_units : the INP's flow units (``GPM``, ``LPS``...), which fix the pressure unit.

    Returns
    -------
    text, slots
        ``text`` has no ``[RULES]`` header; ``slots[i]`` locates coordinate ``i``.
    """
    us = flow_units in ("CFS", "GPM", "MGD", "IMGD", "AFD")
    lines: list[str] = ["; wdn-control threshold rules: pressure values in "
                        + ("psi, tank levels in ft" if us else "m, tank levels in m")]
    slots: list[RuleSlot] = []
    tau = space.tau
    for j, q in enumerate(space.pairs):
        t = ts.get(q.pump, q.period.name)
        window = _window(q.period)
        for kind, op, value, status, action, coord in (
                ("ON", "<", t.on_below_m, "CLOSED", "OPEN", j),
                ("OFF", ">", t.off_above_m, "OPEN", "CLOSED", j + tau)):
            rid = rule_id(q.pump, q.period.name, kind)
            prem = list(window)
            joiner = "AND" if prem else "IF"
            what = f"TANK {q.sensor} LEVEL" if q.sensor_is_tank else f"JUNCTION {q.sensor} PRESSURE"
            prem.append(f"{joiner} {what} {op} "
                        f"{threshold_to_inp(value, flow_units, q.sensor_is_tank):.6g}")
            slots.append(RuleSlot(coord, rid, len(prem)))
            prem.append(f"AND PUMP {q.pump} STATUS = {status}")
            if not prem[0].startswith("IF"):
                prem[0] = "IF " + prem[0]
            lines.append(f"RULE {rid}")
            lines.extend(prem)
            lines.append(f"THEN PUMP {q.pump} STATUS = {action}")
            for b in q.bypass:  # a bypass is closed while its pump runs
                lines.append(f"AND LINK {b} STATUS = {status}")
            lines.append("")
    ids = [s.rule_id for s in slots]
    if len(set(ids)) != len(ids):  # EPANET would keep one of two same-named rules
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"rule ids collide: {', '.join(dup)}")
    return "\n".join(lines), tuple(sorted(slots, key=lambda s: s.coordinate))
