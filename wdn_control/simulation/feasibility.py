"""Hydraulic feasibility (paper c3): every check named, with its margin.

Feasible means: EPANET ran without error or new warning; every junction with demand kept
at least its pressure floor at every hydraulic step; every tank stayed above its
minimum level (plus a margin) and ended the day no lower than it started, less a
tolerance; and, when the site sets it, no pump started more often than allowed.

With ``calibrate = true`` (the default) the limits are set against the current control
on the same demand day (docs/design.md §5), scenario by scenario, so that today's
control is feasible on every day by construction and nobody is worse off than today:

- a junction at or above the service pressure today must stay at or above it; a
  junction below it today must stay at or above today's minimum less
  ``pressure_allowance_m``;
- a tank must stay above its minimum level plus its margin; a tank that today's control
  takes to (or starts at) that level on this day is held to today's lowest level;
- a tank must end no lower than ``min(start, today's end) - tolerance`` (with
  ``tank_end_reference = "today"``: no lower than today's end less the tolerance);
- an EPANET warning that today's control raises on this day (same code, within
  ``warning_window_minutes``) is not held against a candidate; any other is, but for
  warning 6 ("negative pressures"): EPANET raises it when a junction with demand has a
  head below its elevation, which the pressure check measures junction by junction
  against its floor (a junction negative today is held to today's minimum, not to the
  hours at which today's control is negative).

Margins and tolerances may be set per tank (``[feasibility.tanks.ID]``). With
``calibrate = false`` the floor is the service pressure everywhere, every warning
counts (warning 6 through the pressure check), and the tank rules are plain.
"""

from __future__ import annotations

import numpy as np

from wdn_control.epanet import NEGATIVE_PRESSURES
from wdn_control.model.config import Feasibility
from wdn_control.simulation.results import DayRun, Limits, Violation

EPS_M = 1e-6  # numerical slack, metres
AT_LEVEL_M = 1e-3  # EPANET holds an empty tank at exactly its minimum: "at" means within 1 mm

__all__ = ["Limits", "calibrate", "check", "service_limits"]


def service_limits(junctions: tuple[str, ...], settings: Feasibility) -> Limits:
    """The service pressure at every demand junction, plain tank rules, every warning."""
    return Limits(junctions, np.full(len(junctions), settings.service_pressure_m), settings)


def calibrate(baseline: DayRun, junctions: tuple[str, ...], settings: Feasibility) -> Limits:
    """Limits from the current control's run on the same scenario.

    Parameters
    ----------
    baseline : today's control on this demand day.
    junctions : the demand junctions, in the order of ``baseline.junction_min_m``.
    settings : the site's ``[feasibility]``.
    """
    if not settings.calibrate or not baseline.completed:
        return service_limits(junctions, settings)
    svc = settings.service_pressure_m
    base = baseline.junction_min_m
    floor = np.where(base >= svc, svc, base - settings.pressure_allowance_m)
    ends, mins, held = {}, {}, set()
    for t in baseline.tanks:
        ref = t.end_m if settings.tank_end_reference == "today" else min(t.start_m, t.end_m)
        ends[t.tank] = ref - settings.tank_tolerance_m(t.tank)
        plain = t.min_limit_m + settings.tank_margin_m(t.tank)
        if t.min_m < plain + AT_LEVEL_M:
            mins[t.tank] = t.min_m
            held.add(t.tank)
        else:
            mins[t.tank] = plain
    return Limits(junctions, floor, settings, ends, mins, frozenset(held), baseline.warnings,
                  60.0 * settings.warning_window_minutes, True)


def _hhmm(t: int | None) -> str:
    """A run's time as ``HH:MM``; past the first day ``day N HH:MM``."""
    if t is None:
        return "-"
    d, r = divmod(int(t), 86400)
    h, r = divmod(r, 3600)
    return f"{h:02d}:{r // 60:02d}" if not d else f"day {d + 1} {h:02d}:{r // 60:02d}"


def check(run: DayRun, limits: Limits) -> tuple[Violation, ...]:
    """All violated checks of one day, worst subject first within each check."""
    s = limits.settings
    out: list[Violation] = []
    if not run.completed:
        e = run.error
        out.append(Violation("simulation", "EPANET", float(e.code) if e else 0.0, 0.0, -1.0, "",
                             e.time_s if e else None, 1,
                             f"simulation failed at {_hhmm(e.time_s if e else None)}: "
                             f"{e.text if e else 'unknown error'}"))
        return tuple(out)
    new = [w for w in run.warnings if w.code != NEGATIVE_PRESSURES
           and not any(b.code == w.code and abs(b.time_s - w.time_s) <= limits.window_s
                      for b in limits.tolerated)]
    if new:
        w = new[0]
        codes = sorted({m.code for m in new})
        told = " that today's control does not raise then" if limits.tolerated else ""
        out.append(Violation("epanet_warning", f"warning {w.code}", float(w.code), 0.0, -1.0, "",
                             w.time_s, len(new),
                             f"EPANET warning {w.code} at {_hhmm(w.time_s)}{told}: {w.text}"
                             + (f" ({len(new)} warnings, codes {codes})" if len(new) > 1 else "")))
    margin = run.junction_min_m - limits.pressure_floor_m
    bad = np.flatnonzero(margin < -EPS_M)
    if bad.size:
        k = bad[np.argmin(margin[bad])]
        j = limits.junctions[k]
        out.append(Violation(
            "min_pressure", j, float(run.junction_min_m[k]), float(limits.pressure_floor_m[k]),
            float(margin[k]), "m", int(run.junction_min_time_s[k]), int(bad.size),
            f"pressure at junction {j} fell to {run.junction_min_m[k]:.2f} m at "
            f"{_hhmm(run.junction_min_time_s[k])}, below its floor "
            f"{limits.pressure_floor_m[k]:.2f} m (margin {margin[k]:.2f} m; "
            f"{bad.size} junction{'s' if bad.size > 1 else ''} below floor)"))
    for t in run.tanks:
        floor = limits.tank_min_floor_m.get(t.tank, t.min_limit_m + s.tank_margin_m(t.tank))
        if t.tank in limits.tank_min_held:  # today's control reaches it: may touch, not pass
            if t.min_m < floor - AT_LEVEL_M:
                out.append(Violation(
                    "tank_min_level", t.tank, t.min_m, floor, t.min_m - floor, "m", None, 1,
                    f"tank {t.tank} fell to {t.min_m:.2f} m, below {floor:.2f} m, the lowest "
                    f"level today's control reaches on this day (margin {t.min_m - floor:.2f} m)"))
        elif t.min_m < floor + AT_LEVEL_M:
            out.append(Violation(
                "tank_min_level", t.tank, t.min_m, floor, t.min_m - floor, "m", None, 1,
                f"tank {t.tank} fell to {t.min_m:.2f} m, at or below its lowest allowed "
                f"level {floor:.2f} m (margin {t.min_m - floor:.2f} m)"))
        tol = s.tank_tolerance_m(t.tank)
        need = limits.tank_end_floor_m.get(t.tank, t.start_m - tol)
        if t.end_m < need - EPS_M:
            out.append(Violation(
                "tank_end_level", t.tank, t.end_m, need, t.end_m - need, "m", 86400 * run.days, 1,
                f"tank {t.tank} ended the {'day' if run.days == 1 else f'{run.days} days'} at {t.end_m:.2f} m, below {need:.2f} m (start "
                f"{t.start_m:.2f} m, or today's end level if lower, less the tolerance "
                f"{tol:.2f} m; margin {t.end_m - need:.2f} m)"))
    if s.max_starts_per_day is not None:
        for p in run.pumps:
            if p.starts > s.max_starts_per_day:
                out.append(Violation(
                    "pump_starts", p.pump, float(p.starts), float(s.max_starts_per_day),
                    float(s.max_starts_per_day - p.starts), "starts", None, 1,
                    f"pump {p.pump} started {p.starts} times, more than the "
                    f"{s.max_starts_per_day} allowed per day"))
    return tuple(out)
