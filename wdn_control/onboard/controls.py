"""What today's controls read: for each link, the nodes its controls compare, and with what."""

from __future__ import annotations

from dataclasses import dataclass

import wntr

from wdn_control.model.network import control_actions


@dataclass(frozen=True)
class Read:
    node: str
    kind: str  # "tank" | "junction"
    values: tuple[float, ...]  # thresholds today's control compares it with (m)
    text: str


def control_reads(wn: wntr.network.WaterNetworkModel) -> dict[str, list[Read]]:
    """For every link that today's controls act on, the nodes they read and the thresholds
    they compare them with (one pass over the controls)."""
    by_link: dict[str, dict[str, Read]] = {}
    tanks, junctions = set(wn.tank_name_list), set(wn.junction_name_list)
    for _, ctl in wn.controls():
        cond = getattr(ctl, "_condition", None)  # never truth-tested: WNTR evaluates it
        if cond is None:
            continue
        nodes = [o.name for o in cond.requires() if getattr(o, "name", None) in tanks | junctions]
        if not nodes:
            continue
        text = str(ctl)
        for link in {a.target()[0].name for a in control_actions(ctl)}:
            seen = by_link.setdefault(link, {})
            for name in nodes:
                prev = seen.get(name)
                seen[name] = Read(name, "tank" if name in tanks else "junction",
                                   (prev.values if prev else ()) + _thresholds(cond, name),
                                   prev.text if prev else text)
    return {k: list(v.values()) for k, v in by_link.items()}


def _thresholds(cond: object, node: str) -> tuple[float, ...]:
    """Threshold values of the level/pressure comparisons with ``node`` in a condition."""
    found = []
    stack = [cond]
    while stack:
        c = stack.pop()
        src = getattr(c, "_source_obj", None)
        if src is not None and getattr(src, "name", None) == node and getattr(c, "_source_attr", "") in ("level", "pressure"):
            found.append(float(getattr(c, "_threshold")))
        stack += [getattr(c, k) for k in ("_condition_1", "_condition_2") if getattr(c, k, None) is not None]
    return tuple(found)


def bypass_open_setting(wn: wntr.network.WaterNetworkModel, links: tuple[str, ...],
                        node: str) -> float | None:
    """The loss coefficient today's controls on ``node`` (the pump's sensor) give the bypass
    links, where the bypass is throttle control valves that those controls set (None:
    opened fully).

    Only a TCV's setting is dimensionless and means the same in every unit system; one
    value for all of a pump's bypass links, or None where they differ.
    """
    if not links or not all(getattr(wn.get_link(b), "valve_type", "") == "TCV" for b in links):
        return None
    values = set()
    for _, ctl in wn.controls():
        cond = getattr(ctl, "_condition", None)
        if cond is None or node not in {getattr(o, "name", None) for o in cond.requires()}:
            continue  # a time control, or one on another node
        for a in control_actions(ctl):
            obj, attr = a.target()
            if obj.name in links and attr == "setting":
                values.add(float(a._value))  # WNTR keeps a TCV's setting as written
    return values.pop() if len(values) == 1 else None


def bypass_links(reads: dict[str, list[Read]], pumps: set[str], pump: str, node: str) -> tuple[str, ...]:
    """Links (not pumps) switched only by controls on the pump's node: they follow it."""
    return tuple(lk for lk, rs in reads.items()
                 if lk != pump and lk not in pumps and rs and all(r.node == node for r in rs))
