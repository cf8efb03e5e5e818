"""What ``init`` proposes for a network: per pump, its sensor and grids, and why."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from wdn_control.model.config import MAX_HORIZON_DAYS, Feasibility, Grid, Period
from wdn_control.model.network import NetworkInfo
from wdn_control.model.sensors import GridProposal
from wdn_control.model.tariff import Tariff, price_periods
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
