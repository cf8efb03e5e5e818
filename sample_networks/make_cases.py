"""Write the hard cases made from EPANET's Net1 (``net1/Net1.inp``), nothing else changed:

- ``net1_week/Net1_week.inp``: demand pattern ``1`` (12 values at 2 h: one day) repeated
  over seven days, each day scaled by its weekday factor (Monday to Friday 0.95, 1.00,
  1.05, 1.10, 1.00, the weekend 0.80 and 0.70); the duration 168 h.
- ``net1_lag/Net1_lag.inp``: a lead/lag station. A second pump ``9B``, the same curve,
  in parallel with pump 9, switched on the same tank with staggered levels (ON below
  105 ft, OFF above 125 ft; pump 9 keeps 110 / 140 ft), and the demand doubled
  (``Demand Multiplier 2.0``) so that one pump cannot keep up at the peak and the lag
  pump runs (about 10 h of 24).
- ``net1_no_controls/Net1_no_controls.inp``: pumps with no controls. The body of
  ``[CONTROLS]`` emptied, so pump 9 runs all day (its initial status is open) and
  nothing says when it may stop: today's control is "always on".
- ``net1_rules/Net1_rules.inp``: pump 9's two controls written as two rules (``IF TANK 2
  LEVEL BELOW 110 THEN PUMP 9 STATUS IS OPEN``, ``... ABOVE 140 ... CLOSED``), which
  EPANET checks at its rule step (6 min here) instead of at the exact crossing.
- ``net1_timer/Net1_timer.inp``: pump 9 on a daily timer, as many utilities run a pump
  for the night tariff: ``LINK 9 OPEN AT CLOCKTIME 8 PM`` and ``LINK 9 CLOSED AT CLOCKTIME
  2 PM`` instead of its two level controls (it runs 18 h of 24, whatever tank 2 holds).
- ``net1_clock_rules/Net1_clock_rules.inp``: the same timer as one rule on the clock,
  as SCADA-minded models write it: ``IF SYSTEM CLOCKTIME >= 2 PM AND SYSTEM CLOCKTIME <
  8 PM THEN PUMP 9 STATUS IS CLOSED ELSE PUMP 9 STATUS IS OPEN`` (EPANET checks it at its
  rule step, 6 min here, on which 14:00 and 20:00 fall).

Line ends are kept as the source has them (CRLF). Run from the repository root::

    python sample_networks/make_cases.py
"""

from __future__ import annotations

import re
from pathlib import Path

HERE = Path(__file__).resolve().parent
DAY_FACTORS = (0.95, 1.00, 1.05, 1.10, 1.00, 0.80, 0.70)
_PUMP_9 = " 9               \t9               \t10              \tHEAD 1\t;\n"
_CONTROL_9 = " LINK 9 CLOSED IF NODE 2 ABOVE 140\n"
_CONTROL_9_ON = " LINK 9 OPEN IF NODE 2 BELOW 110\n"


def week_text(text: str, patterns: tuple[str, ...] = ("1",),
              factors: tuple[float, ...] = DAY_FACTORS) -> str:
    """The INP text with each of ``patterns`` (one day long) made ``len(factors)`` days
    long, day ``d`` scaled by ``factors[d]``, and the duration with it."""
    head, sep, rest = text.partition("[PATTERNS]\n")
    body, nxt, tail = rest.partition("\n[")
    keep = [ln for ln in body.splitlines() if ln.split()[:1] not in ([p] for p in patterns)]
    for pattern in patterns:
        day = [float(v) for ln in body.splitlines() if ln.split()[:1] == [pattern]
               for v in ln.split(";")[0].split()[1:]]
        week = [round(f * v, 4) for f in factors for v in day]
        keep += [f" {pattern:<16}\t" + "\t".join(f"{v:<10g}" for v in week[i:i + 6])
                 for i in range(0, len(week), 6)]
    out = head + sep + "\n".join(keep) + "\n" + nxt + tail
    return re.sub(r"^(\s*Duration\s+)\S+.*$", lambda m: f"{m.group(1)}{24 * len(factors)}:00 ", out,
                  count=1, flags=re.IGNORECASE | re.MULTILINE)


def lag_text(text: str) -> str:
    """Net1's text with the lag pump 9B beside pump 9, its staggered controls, and the
    demand doubled."""
    for old in (_PUMP_9, _CONTROL_9, "Demand Multiplier  \t1.0"):
        if old not in text:
            raise ValueError(f"not Net1 as shipped: {old.strip()!r} is missing")
    text = text.replace(_PUMP_9, _PUMP_9 + " 9B              \t9               \t10              \tHEAD 1\t;\n")
    text = text.replace(_CONTROL_9, _CONTROL_9 + " LINK 9B OPEN IF NODE 2 BELOW 105\n"
                                                 " LINK 9B CLOSED IF NODE 2 ABOVE 125\n")
    return text.replace("Demand Multiplier  \t1.0", "Demand Multiplier  \t2.0")


def no_controls_text(text: str) -> str:
    """The INP text with the bodies of ``[CONTROLS]`` and ``[RULES]`` emptied (comments
    kept): every pump keeps its initial status all day."""
    out, drop = [], False
    for ln in text.split("\n"):
        head = ln.strip().upper()
        if head.startswith("["):
            drop = head in ("[CONTROLS]", "[RULES]")
        elif drop and head and not head.startswith(";"):
            continue
        out.append(ln)
    return "\n".join(out)


def _with_rules(text: str, rules: str) -> str:
    """Net1's text with pump 9's two level controls removed and ``rules`` in ``[RULES]``."""
    for old in (_CONTROL_9_ON, _CONTROL_9, "[RULES]\n"):
        if old not in text:
            raise ValueError(f"not Net1 as shipped: {old.strip()!r} is missing")
    text = text.replace(_CONTROL_9_ON, "").replace(_CONTROL_9, "")
    return text.replace("[RULES]\n", "[RULES]\n" + rules, 1)


def rules_text(text: str) -> str:
    """Net1's text with pump 9's controls as two rules of one condition each."""
    return _with_rules(text, "RULE 1\nIF TANK 2 LEVEL BELOW 110\nTHEN PUMP 9 STATUS IS OPEN\n\n"
                             "RULE 2\nIF TANK 2 LEVEL ABOVE 140\nTHEN PUMP 9 STATUS IS CLOSED\n\n")


def timer_text(text: str) -> str:
    """Net1's text with pump 9's level controls replaced by a daily timer: ON at 20:00,
    OFF at 14:00."""
    for old in (_CONTROL_9_ON, _CONTROL_9):
        if old not in text:
            raise ValueError(f"not Net1 as shipped: {old.strip()!r} is missing")
    return (text.replace(_CONTROL_9_ON, " LINK 9 OPEN AT CLOCKTIME 8 PM\n")
            .replace(_CONTROL_9, " LINK 9 CLOSED AT CLOCKTIME 2 PM\n"))


def clock_rules_text(text: str) -> str:
    """Net1's text with pump 9's level controls replaced by one rule on the clock: OFF from
    14:00 to 20:00, ON otherwise (its ELSE)."""
    return _with_rules(text, "RULE TIMER9\nIF SYSTEM CLOCKTIME >= 2 PM\nAND SYSTEM CLOCKTIME < 8 PM\n"
                             "THEN PUMP 9 STATUS IS CLOSED\nELSE PUMP 9 STATUS IS OPEN\n\n")


def _write(make, folder: str, name: str) -> Path:
    with open(HERE / "net1" / "Net1.inp", newline="") as f:  # its CRLF line ends kept
        src = f.read()
    eol = "\r\n" if "\r\n" in src else "\n"
    out = HERE / folder / name
    out.parent.mkdir(exist_ok=True)
    with open(out, "w", newline="") as f:
        f.write(make(src.replace(eol, "\n")).replace("\n", eol))
    return out


def main() -> None:
    print(_write(week_text, "net1_week", "Net1_week.inp"))
    print(_write(lag_text, "net1_lag", "Net1_lag.inp"))
    print(_write(no_controls_text, "net1_no_controls", "Net1_no_controls.inp"))
    print(_write(rules_text, "net1_rules", "Net1_rules.inp"))
    print(_write(timer_text, "net1_timer", "Net1_timer.inp"))
    print(_write(clock_rules_text, "net1_clock_rules", "Net1_clock_rules.inp"))


if __name__ == "__main__":
    main()
