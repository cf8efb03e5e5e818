"""What each limit costs, read from the evaluations a run already has.

A limit the site sets (a junction's pressure floor, a tank's lowest or end level, a pump's
starts per day) is what keeps a cheaper candidate from being deployed. For each limit,
the evaluations that failed that limit and nothing else say what it costs: the cheapest
of them, and by how much it missed. The tool never relaxes a limit itself; this is what
the utility needs to decide whether it should.

Only the limits a utility can move count: a day EPANET could not finish or warned about
is no limit, and an evaluation that failed several limits (or one check at several
junctions) is nobody's alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from wdn_control.optimize.optimizer import Trial

LIMIT_CHECKS = {"min_pressure": "the pressure floor at junction {}",
                "tank_min_level": "tank {}'s lowest level", "tank_end_level": "tank {}'s end level",
                "pump_starts": "pump {}'s starts per day"}
"""The checks that are a site's limits, and how the report and the CLI name one of them."""


def limit_name(check: str, subject: str) -> str:
    """A limit in words: ``the pressure floor at junction J297``."""
    return LIMIT_CHECKS.get(check, check + " {}").format(subject)


@dataclass(frozen=True)
class LimitCost:
    """One limit and the cheapest candidate it alone refused.

    Attributes
    ----------
    check, subject : the check (``min_pressure``, ``tank_min_level``, ``tank_end_level``,
        ``pump_starts``) and its junction, tank or pump.
    limit : the limit that candidate missed (m; starts for ``pump_starts``).
    candidates : evaluations that failed this limit and no other.
    cost : the cheapest of them, currency per day (the run's storage-fair objective).
    shortfall : by how much it missed the limit (m, or starts; > 0).
    best_cost : the cost of the rules the run recommends (its best, or the baseline),
        currency per day; None when unknown.
    saving : ``best_cost - cost``: what the limit keeps from the run, currency per day
        (> 0 where it costs money; None without ``best_cost``).
    """

    check: str
    subject: str
    limit: float
    candidates: int
    cost: float
    shortfall: float
    best_cost: float | None
    saving: float | None

    @property
    def unit(self) -> str:
        return "starts" if self.check == "pump_starts" else "m"


def sole_limit(t: Trial) -> tuple[str, str, float, float, int] | None:
    """The one site limit ``t`` failed, or None (feasible, several, or no site limit)."""
    if t.feasible or len(t.failed) != 1 or not math.isfinite(t.cost):
        return None
    f = t.failed[0]
    return f if f[0] in LIMIT_CHECKS and f[4] == 1 else None


def limits_cost(trials: Sequence[Trial], best_cost: float | None = None) -> tuple[LimitCost, ...]:
    """Every limit that alone refused an evaluation, the costliest to the run first.

    Parameters
    ----------
    trials : the run's evaluations (any order; lies of a batch are left out).
    best_cost : the cost of the rules the run delivers, currency per day (a run's best
        must also pass the multi-day check, so it may cost more than its cheapest
        feasible evaluation); default: the cheapest feasible evaluation.

    Returns
    -------
    One :class:`LimitCost` per limit, sorted by the cheapest candidate it refused.
    """
    real = [t for t in trials if t.phase != "lie"]
    feas = [t.cost for t in real if t.feasible and math.isfinite(t.cost)]
    best = best_cost if best_cost is not None else (min(feas) if feas else None)
    by: dict[tuple[str, str], list[tuple[float, float, float]]] = {}
    for t in real:
        if (f := sole_limit(t)) is not None:
            by.setdefault((f[0], f[1]), []).append((t.cost, -f[2], f[3]))
    out = []
    for (check, subject), rows in by.items():
        cost, short, limit = min(rows)  # the cheapest; of equal costs the nearest miss
        out.append(LimitCost(check, subject, limit, len(rows), cost, short, best,
                             None if best is None else best - cost))
    return tuple(sorted(out, key=lambda c: (c.cost, c.check, c.subject)))


def describe_limit_cost(c: dict, currency: str) -> str:
    """One limit's cost in a sentence (``c``: a :class:`LimitCost` as run.json holds it)."""
    unit = "starts" if c["check"] == "pump_starts" else "m"
    nd = 0 if unit == "starts" else 2
    what = limit_name(c["check"], c["subject"])
    s = (f"{what} (held at {c['limit']:.{nd}f} {unit}) refused {c['candidates']} candidate(s) alone; "
         f"the cheapest, {c['shortfall']:.{nd}f} {unit} short of it, costs {c['cost']:.2f} {currency}/day")
    if c.get("saving") is not None and c["saving"] > 0:
        s += f", {c['saving']:.2f} {currency}/day less than the rules this run recommends"
    return s
