"""Hydraulic feasibility (paper c3): every check named, with its margin.

Feasible means: EPANET ran without error or warning; every junction with demand kept
at least its pressure floor at every hydraulic step; every tank stayed above its
minimum level (plus a margin) and ended the day no lower than it started, less a
tolerance; and, when the site sets it, no pump started more often than allowed.

With ``calibrate = true`` (the default) the limits are set against the current control
on the same demand day (docs/design.md §5), so that today's control is feasible and nobody is
worse off than today: a junction at or above the service pressure today must stay at
or above it; a junction below it today must stay at or above today's minimum less
``pressure_allowance_m``; a tank must end no lower than ``start - tolerance`` or, if
today's control ends it lower still, than today's end level. With ``calibrate =
false`` the floor is the service pressure everywhere and the tank rule is plain.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wdn_control.model.config import Feasibility
from wdn_control.simulation.results import DayRun, Violation

EPS_M = 1e-6  # numerical slack, metres


@dataclass(frozen=True)
class Limits:
    """The limits one scenario is checked against (metres)."""

    junctions: tuple[str, ...]
    pressure_floor_m: np.ndarray = field(repr=False)
    settings: Feasibility = field(default_factory=Feasibility)
    tank_end_floor_m: dict[str, float] = field(default_factory=dict)  # calibrated ends


def service_limits(junctions: tuple[str, ...], settings: Feasibility) -> Limits:
    """The service pressure at every demand junction."""
    return Limits(junctions, np.full(len(junctions), settings.service_pressure_m), settings)


def calibrate(baseline: DayRun, junctions: tuple[str, ...], settings: Feasibility) -> Limits:
    """Limits from the current control's run on the same scenario."""
    if not settings.calibrate or not baseline.completed:
        return service_limits(junctions, settings)
    svc = settings.service_pressure_m
    base = baseline.junction_min_m
    floor = np.where(base >= svc, svc, base - settings.pressure_allowance_m)
    ends = {t.tank: min(t.start_m - settings.tank_end_tolerance_m, t.end_m)
            for t in baseline.tanks}
    return Limits(junctions, floor, settings, ends)


def _hhmm(t: int | None) -> str:
    if t is None:
        return "-"
    h, r = divmod(int(t), 3600)
    return f"{h:02d}:{r // 60:02d}"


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
    if run.warnings:
        w = run.warnings[0]
        codes = sorted({m.code for m in run.warnings})
        out.append(Violation("epanet_warning", f"warning {w.code}", float(w.code), 0.0, -1.0, "",
                             w.time_s, len(run.warnings),
                             f"EPANET warning {w.code} at {_hhmm(w.time_s)}: {w.text}"
                             + (f" ({len(run.warnings)} warnings, codes {codes})"
                                if len(run.warnings) > 1 else "")))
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
        floor = t.min_limit_m + s.tank_min_margin_m
        if t.min_m < floor + 1e-3:  # EPANET holds an empty tank at exactly its minimum
            out.append(Violation(
                "tank_min_level", t.tank, t.min_m, floor, t.min_m - floor, "m", None, 1,
                f"tank {t.tank} fell to {t.min_m:.2f} m, at or below its lowest allowed "
                f"level {floor:.2f} m (margin {t.min_m - floor:.2f} m)"))
        need = limits.tank_end_floor_m.get(t.tank, t.start_m - s.tank_end_tolerance_m)
        if t.end_m < need - EPS_M:
            out.append(Violation(
                "tank_end_level", t.tank, t.end_m, need, t.end_m - need, "m", 86400, 1,
                f"tank {t.tank} ended the day at {t.end_m:.2f} m, below {need:.2f} m (start "
                f"{t.start_m:.2f} m less the tolerance {s.tank_end_tolerance_m:.2f} m, or "
                f"today's end level if lower; margin {t.end_m - need:.2f} m)"))
    if s.max_starts_per_day is not None:
        for p in run.pumps:
            if p.starts > s.max_starts_per_day:
                out.append(Violation(
                    "pump_starts", p.pump, float(p.starts), float(s.max_starts_per_day),
                    float(s.max_starts_per_day - p.starts), "starts", None, 1,
                    f"pump {p.pump} started {p.starts} times, more than the "
                    f"{s.max_starts_per_day} allowed per day"))
    return tuple(out)
