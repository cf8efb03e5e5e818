"""What ``init`` proposes for a network: per pump, its sensor and grids, and why."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from wdn_control.model.config import MAX_HORIZON_DAYS, Feasibility, Grid, Period
from wdn_control.model.network import NetworkInfo
from wdn_control.model.sensors import GridProposal
from wdn_control.model.tariff import DAY_S, Tariff, price_periods
from wdn_control.onboard.diagnosis import Diagnosis


@dataclass(frozen=True)
class Choice:
    """One thing ``init`` decided, and why."""

    subject: str
    choice: str
    why: str

    def as_dict(self) -> dict[str, str]:
        return {"subject": self.subject, "choice": self.choice, "why": self.why}


# the objective's days in a site init writes: the days the multi-day check replays
HORIZON_DAYS = MAX_HORIZON_DAYS


@dataclass(frozen=True)
class PumpPlan:
    """A pump of the new site: controlled or not, its sensor and grids."""

    pump: str
    controlled: bool
    sensor: str | None
    sensor_kind: str  # "tank" | "junction" | ""
    why: str
    grids: GridProposal | None
    bypass: tuple[str, ...] = ()
    fills: str | None = None  # the tank the pump fills, when found
    range_m: tuple[float, float] | None = None  # what the sensor covers today
    today_m: tuple[float, float] | None = None  # today's ON-below / OFF-above at the sensor
    # the switching band (m) where today's is narrower than the default; None: the default
    min_band_m: float | None = None
    # a throttled bypass's loss coefficient when open, as today's rules set it; None: OPEN
    bypass_open_setting: float | None = None
    lag_of: str | None = None  # the lead pump of its station ([[pumps]] lag_of)
    always_on: bool = False  # no control switches it and it runs all day today
    # the clock-time stretches (s after midnight) a daily timer runs it today, where its
    # tank's grids reach past the tank's range so that the timer is a point of the space
    timer: tuple[tuple[int, int], ...] | None = None


@dataclass(frozen=True)
class Proposal:
    """What ``init`` proposes for a network (before writing)."""

    info: NetworkInfo
    pumps: tuple[PumpPlan, ...]
    tariff: Tariff
    feasibility: Feasibility
    choices: tuple[Choice, ...]
    diagnosis: Diagnosis
    today_kwh: float
    tariff_from_inp: bool = False  # the INP's [ENERGY] prices, not the example tariff

    def as_dict(self) -> dict[str, object]:
        """Plain data (ids as strings, metres) for ``--json``."""
        i = self.info
        return {
            "network": str(i.path), "flow_units": i.flow_units, "duration_h": i.duration_s / 3600,
            "hydraulic_step_s": i.hydraulic_step_s, "pattern_step_s": i.pattern_step_s,
            "junctions": len(i.junctions), "today_kwh": self.today_kwh,
            "pumps": [{"id": p.id, "suction": p.suction, "discharge": p.discharge,
                       "initial_status": p.initial_status,
                       "controlled_by": [c.name for c in i.controls if p.id in c.targets]}
                      for p in i.pumps],
            "tanks": [{"id": t.id, "elevation_m": t.elevation_m, "init_level_m": t.init_level_m,
                       "min_level_m": t.min_level_m, "max_level_m": t.max_level_m} for t in i.tanks],
            "controls": [{"name": c.name, "kind": c.kind, "text": c.text, "targets": list(c.targets)}
                         for c in i.controls],
            "plan": [{"pump": p.pump, "controlled": p.controlled, "sensor": p.sensor,
                      "sensor_kind": p.sensor_kind, "fills": p.fills, "why": p.why,
                      "range_m": list(p.range_m) if p.range_m else None, "bypass": list(p.bypass),
                      "today_m": list(p.today_m) if p.today_m else None,
                      "min_band_m": p.min_band_m, "bypass_open_setting": p.bypass_open_setting,
                      "lag_of": p.lag_of,
                      "lower": grid_dict(p.grids.lower) if p.grids else None,
                      "upper": grid_dict(p.grids.upper) if p.grids else None,
                      "grids_why": p.grids.why if p.grids else ""} for p in self.pumps],
            "choices": [c.as_dict() for c in self.choices],
            "diagnosis": self.diagnosis.as_dict(),
        }


@dataclass(frozen=True)
class InitResult:
    """``init``'s outcome: where the TOML went, its text, and the proposal behind it."""

    path: Path | None
    toml: str
    proposal: Proposal
    today_csv: Path | None = None  # today's control as a thresholds CSV, when it is one


def grid_dict(g: Grid) -> dict[str, float]:
    return {"min": g.min_m, "max": g.max_m, "step": g.step_m}


def grid_text(g: Grid) -> str:
    return f"{g.min_m:g}-{g.max_m:g} step {g.step_m:g} m"


def tariff_periods(tariff: Tariff) -> tuple[Period, ...]:
    """The control periods ``init`` writes for a tariff: their edges at its price changes
    (:func:`~wdn_control.model.tariff.price_periods`)."""
    return tuple(Period(n, a, b) for n, a, b in price_periods(tariff))


def pump_periods(pl: PumpPlan, tariff: Tariff) -> tuple[Period, ...]:
    """The control periods of a pump of the new site: the tariff's (:func:`tariff_periods`),
    split where the pump has a daily timer today at the clock times it switches it, so
    that each period lies wholly within a stretch the timer holds it ON or OFF and the
    timer is a point of the space; a period split is named by each part's start
    (``night0100``)."""
    periods = tariff_periods(tariff)
    if not pl.timer:
        return periods
    edges = sorted({e % DAY_S for ab in pl.timer for e in ab})
    out = []
    for p in periods:
        length = DAY_S if p.whole_day else (p.end_s - p.start_s) % DAY_S
        cuts = sorted({(e - p.start_s) % DAY_S for e in edges} - {0})
        bounds = [0, *[c for c in cuts if c < length], length]
        if len(bounds) == 2:
            out.append(p)
            continue
        for a, b in zip(bounds, bounds[1:]):
            s, e = (p.start_s + a) % DAY_S, (p.start_s + b) % DAY_S
            out.append(Period(f"{p.name}{s // 3600:02d}{s % 3600 // 60:02d}", s, e or DAY_S))
    return tuple(out)
