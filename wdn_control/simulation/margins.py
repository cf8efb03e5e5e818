"""How far a day is from infeasible: the worst margin of its checks, in metres.

The verdict of :func:`~wdn_control.simulation.feasibility.check` is yes or no; an
optimizer that learns the constraints needs to know *how far* a candidate is from the
boundary, on both sides. The margin of a day is the smallest of: the lowest junction
pressure less its floor; each tank's lowest level less its lowest allowed level; each
tank's end level less its end floor; and, where the site limits pump starts, the starts
left (one start counted as 1 m). A day that EPANET could not run, or that raised a
warning of its own, counts as ``-HARD_M``. The sign always agrees with the verdict.
"""

from __future__ import annotations

import numpy as np

from wdn_control.simulation.feasibility import Limits
from wdn_control.simulation.results import DayRun, Violation

HARD_M = 5.0  # a failed or warning day: well outside the feasible region
TANK_EMPTY_M = 1e-3  # EPANET holds an empty tank at exactly its minimum (feasibility.py)


def day_margin(run: DayRun, limits: Limits, violations: tuple[Violation, ...]) -> float:
    """The worst margin of one day (m): >= 0 when feasible, < 0 when not.

    Parameters
    ----------
    run : the day's simulation.
    limits : the limits it was checked against.
    violations : what :func:`~wdn_control.simulation.feasibility.check` found.
    """
    hard = any(v.unit != "m" and v.check != "pump_starts" for v in violations)
    if not run.completed or hard:
        return -HARD_M
    s = limits.settings
    m = [float(np.min(run.junction_min_m - limits.pressure_floor_m))] if len(limits.junctions) else []
    for t in run.tanks:
        m.append(t.min_m - (t.min_limit_m + s.tank_min_margin_m) - TANK_EMPTY_M)
        m.append(t.end_m - limits.tank_end_floor_m.get(t.tank, t.start_m - s.tank_end_tolerance_m))
    if s.max_starts_per_day is not None:
        m += [float(s.max_starts_per_day - p.starts) for p in run.pumps]
    worst = min(m) if m else 0.0
    # the verdict's own tolerances decide the sign
    return min(worst, -1e-6) if violations else max(worst, 0.0)
