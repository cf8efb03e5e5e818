"""The run record: what a run found, typed, and ``run.json``, its file form (docs/design.md §6).

:class:`RunRecord` is the contract between the optimizer's job, the safety gate, the
exports and the report: they read its fields, never a JSON dict. A day's detail
(violations, pumps, tanks, warnings: ``ResultRecord.per_scenario``) and the reference
day's traces stay JSON-shaped mappings, written by :mod:`wdn_control.records.serialize`
and read only by the report. Keys that this version does not know are kept in
``extra`` and written back, so a newer file survives a round trip.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from wdn_control import __version__
from wdn_control.errors import InputError
from wdn_control.model.problem import ThresholdSpace
from wdn_control.records.serialize import hhmm, result_dict
from wdn_control.simulation.results import EvaluationResult, Trace

RUN_JSON = "run.json"
LOG = "evaluations.jsonl"
REQUIRED = ("network", "config_hash", "created_at", "mode", "acquisition", "seed", "currency",
            "scenarios", "evaluations", "best_seen", "baseline", "best", "savings")


@dataclass(frozen=True)
class ThresholdRecord:
    """One pump's thresholds in one period (m at its sensor)."""

    pump: str
    period: str
    sensor: str
    start: str  # HH:MM
    end: str
    on_below_m: float
    off_above_m: float
    quantity: str = "pressure"  # "level" for a tank sensor (m above its bottom)


def named_thresholds(thresholds: Iterable[ThresholdRecord]) -> dict[str, float]:
    """Thresholds by coordinate name (``pump/period/on_below``), m: what
    :meth:`ThresholdSpace.vector_of` reads."""
    out: dict[str, float] = {}
    for t in thresholds:
        out[ThresholdSpace.coordinate_name(t.pump, t.period, "on_below")] = t.on_below_m
        out[ThresholdSpace.coordinate_name(t.pump, t.period, "off_above")] = t.off_above_m
    return out


@dataclass(frozen=True)
class ResultRecord:
    """``baseline`` or ``best``: cost (currency/day), verdict, and the days' detail."""

    label: str
    cost: float | None  # the storage-fair cost: energy_cost + storage_value
    feasible: bool
    energy_kwh: float | None
    objective: str
    per_scenario: tuple[Mapping[str, Any], ...]
    thresholds: tuple[ThresholdRecord, ...] = ()
    exported_inp_cost: float | None = None
    trace: Mapping[str, Any] | None = None
    energy_cost: float | None = None  # what EPANET's energy report says (objective over days)
    storage_value: float | None = None  # the stored water's signed value (simulation/storage.py)

    def named_thresholds(self) -> dict[str, float]:
        """Thresholds by coordinate name (``pump/period/on_below``), m."""
        return named_thresholds(self.thresholds)


@dataclass(frozen=True)
class Savings:
    """Saving of the best against the baseline: currency per day, per 365-day year, %."""

    per_day: float
    per_year: float
    percent: float | None


@dataclass(frozen=True)
class GateRecord:
    """The nightly safety gate's verdict on a run."""

    passed: bool
    reason: str
    run_id: int | None = None


@dataclass(frozen=True)
class ScenarioRecord:
    """A demand day of the run: name, weight, multipliers per mapped pattern."""

    name: str
    weight: float
    patterns: Mapping[str, tuple[float, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class RunRecord:
    """A whole run, as ``run.json`` holds it."""

    network: str
    config_hash: str
    created_at: str
    software: str
    mode: str
    acquisition: str
    seed: int
    currency: str
    scenarios: tuple[ScenarioRecord, ...]
    objective: str
    best_seen: tuple[float | None, ...]
    baseline: ResultRecord
    best: ResultRecord | None
    savings: Savings | None
    site: str = ""
    config_path: str = ""
    flow_units: str = ""
    timezone: str = ""  # the IANA zone the clock times (periods, tariff) are in
    # today's own control (the INP's controls) on this run's scenarios, storage-fair: the
    # reference that stays when the baseline becomes the deployed rules
    original_cost: float | None = None
    initial_design: int = 0
    budget: int = 0
    stopped: str = "budget"
    resumed_evaluations: int = 0
    feasible_evaluations: int = 0
    # evaluations the workers did not deliver (died twice, or did not answer in time;
    # recorded infeasible) and what became of them in words (ops.execution.lost_summary)
    lost_evaluations: int = 0
    lost_reason: str = ""
    # where each evaluation's point came from (the optimizer's phase): initial, model,
    # trust, fallback, explore, local, random -> count (optimize/sources.py)
    proposal_sources: Mapping[str, int] = field(default_factory=dict)
    optimizer: str = ""  # the method as run: "local, then constrained (threshold rule)", "paper", "local"
    execution: Mapping[str, Any] = field(default_factory=dict)
    coordinates: tuple[str, ...] = ()
    gate: GateRecord | None = None
    improved: bool | None = None  # the best beats the baseline as the gate would have it
    improved_reason: str = ""  # why (the gate's own words, with no margin)
    # what the report needs to say what the numbers mean (all optional, additive)
    night: str = ""  # the night the rules are for (ISO date): their valid-from date
    limits: Mapping[str, Any] = field(default_factory=dict)  # what "safe" means: limits_of()
    tariff: Mapping[str, Any] = field(default_factory=dict)  # the prices: tariff_of()
    delivered_m3: Mapping[str, float] = field(default_factory=dict)  # scenario -> m³/day
    synthetic_demand: bool = False  # the demand history is generated, not measured
    trend: tuple[Mapping[str, Any], ...] = ()  # earlier nights: night, baseline/best cost, gate
    multiday: Mapping[str, Any] = field(default_factory=dict)  # simulation.multiday: days, costs, drift
    # what each limit that alone refused candidates costs: optimize.limits.LimitCost as dicts
    limits_cost: tuple[Mapping[str, Any], ...] = ()
    # consecutive days each candidate ran (tanks carried over); costs are their mean day
    horizon_days: int = 1
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def evaluations(self) -> int:
        return len(self.best_seen)

    def with_gate(self, gate: GateRecord) -> RunRecord:
        return replace(self, gate=gate)

    @property
    def valid_from(self) -> str:
        """The date the rules apply from: the night's, else the run's creation date."""
        return self.night or self.created_at[:10]

    # -- JSON -------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """The content of ``run.json``."""
        d: dict[str, Any] = {
            "network": self.network, "config_hash": self.config_hash,
            "created_at": self.created_at, "software": self.software, "mode": self.mode,
            "acquisition": self.acquisition, "seed": self.seed, "currency": self.currency,
            "scenarios": [{"name": s.name, "weight": s.weight,
                           "patterns": {k: list(v) for k, v in s.patterns.items()}}
                          for s in self.scenarios],
            "objective": self.objective, "evaluations": self.evaluations,
            "best_seen": list(self.best_seen),
            "baseline": result_json(self.baseline), "best": result_json(self.best),
            "savings": asdict(self.savings) if self.savings is not None else None,
            "site": self.site, "config_path": self.config_path, "flow_units": self.flow_units,
            "timezone": self.timezone, "original_cost": self.original_cost,
            "initial_design": self.initial_design, "budget": self.budget,
            "stopped": self.stopped, "resumed_evaluations": self.resumed_evaluations,
            "feasible_evaluations": self.feasible_evaluations,
            "lost_evaluations": self.lost_evaluations, "lost_reason": self.lost_reason,
            "proposal_sources": dict(self.proposal_sources), "optimizer": self.optimizer,
            "execution": dict(self.execution), "coordinates": list(self.coordinates),
            "improved": self.improved, "improved_reason": self.improved_reason,
            "night": self.night, "limits": dict(self.limits), "tariff": dict(self.tariff),
            "delivered_m3": dict(self.delivered_m3), "synthetic_demand": self.synthetic_demand,
            "trend": [dict(t) for t in self.trend], "multiday": dict(self.multiday),
            "limits_cost": [dict(c) for c in self.limits_cost],
            "horizon_days": self.horizon_days,
        }
        if self.gate is not None:
            d["gate"] = asdict(self.gate)
        d.update({k: v for k, v in self.extra.items() if k not in d})
        return d

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=1) + "\n"

    @classmethod
    def from_json(cls, d: Mapping[str, Any], source: str = "run.json") -> RunRecord:
        """Read ``run.json``'s content back.

        Raises
        ------
        InputError
            naming ``source`` and the key, when a required key is missing or malformed.
        """
        missing = [k for k in REQUIRED if k not in d]
        if missing:
            raise InputError(f"{source}: missing key(s) {', '.join(missing)}")
        try:
            known = {f.name for f in fields(cls)} | {"evaluations"}
            g = d.get("gate")
            return cls(
                network=str(d["network"]), config_hash=str(d["config_hash"]),
                created_at=str(d["created_at"]), software=str(d.get("software", "")),
                mode=str(d["mode"]), acquisition=str(d["acquisition"]), seed=int(d["seed"]),
                currency=str(d["currency"]),
                scenarios=tuple(ScenarioRecord(str(s["name"]), float(s.get("weight", 1.0)),
                                               {k: tuple(v) for k, v in (s.get("patterns") or {}).items()})
                                for s in d["scenarios"]),
                objective=str(d.get("objective", "mean")),
                best_seen=tuple(d["best_seen"]),
                baseline=_result_of(d["baseline"]), best=_result_of(d["best"]),
                savings=Savings(**d["savings"]) if d["savings"] is not None else None,
                site=str(d.get("site", "")), config_path=str(d.get("config_path", "")),
                flow_units=str(d.get("flow_units", "")), timezone=str(d.get("timezone", "")),
                original_cost=(None if d.get("original_cost") is None else float(d["original_cost"])),
                initial_design=int(d.get("initial_design", 0)), budget=int(d.get("budget", 0)),
                stopped=str(d.get("stopped", "budget")),
                resumed_evaluations=int(d.get("resumed_evaluations", 0)),
                feasible_evaluations=int(d.get("feasible_evaluations", 0)),
                lost_evaluations=int(d.get("lost_evaluations", 0)),
                lost_reason=str(d.get("lost_reason") or ""),
                proposal_sources={str(k): int(v) for k, v in (d.get("proposal_sources") or {}).items()},
                optimizer=str(d.get("optimizer", "")),
                execution=dict(d.get("execution") or {}),
                coordinates=tuple(d.get("coordinates") or ()),
                gate=GateRecord(bool(g["passed"]), str(g["reason"]), g.get("run_id")) if g else None,
                improved=d.get("improved"), improved_reason=str(d.get("improved_reason") or ""),
                night=str(d.get("night") or ""), limits=dict(d.get("limits") or {}),
                tariff=dict(d.get("tariff") or {}),
                delivered_m3={str(k): float(v) for k, v in (d.get("delivered_m3") or {}).items()},
                synthetic_demand=bool(d.get("synthetic_demand", False)),
                trend=tuple(dict(t) for t in d.get("trend") or ()),
                multiday=dict(d.get("multiday") or {}),
                limits_cost=tuple(dict(c) for c in d.get("limits_cost") or ()),
                horizon_days=int(d.get("horizon_days") or 1),
                extra={k: v for k, v in d.items() if k not in known},
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{source}: malformed run record ({type(exc).__name__}: {exc})") from None


def result_json(r: ResultRecord | None) -> dict[str, Any] | None:
    if r is None:
        return None
    d: dict[str, Any] = {"label": r.label, "cost": r.cost, "energy_cost": r.energy_cost,
                         "storage_value": r.storage_value, "feasible": r.feasible,
                         "energy_kwh": r.energy_kwh, "objective": r.objective,
                         "per_scenario": [dict(s) for s in r.per_scenario]}
    if r.thresholds:
        d["thresholds"] = [asdict(t) for t in r.thresholds]
    if r.exported_inp_cost is not None or r.thresholds:
        d["exported_inp_cost"] = r.exported_inp_cost
    d["trace"] = dict(r.trace) if r.trace is not None else None
    return d


def _result_of(d: Mapping[str, Any] | None) -> ResultRecord | None:
    if d is None:
        return None
    return ResultRecord(
        label=str(d.get("label", "current control")), cost=d.get("cost"),
        feasible=bool(d["feasible"]), energy_kwh=d.get("energy_kwh"),
        objective=str(d.get("objective", "mean")),
        per_scenario=tuple(d.get("per_scenario") or ()),
        thresholds=tuple(ThresholdRecord(**t) for t in d.get("thresholds") or ()),
        exported_inp_cost=d.get("exported_inp_cost"), trace=d.get("trace"),
        energy_cost=d.get("energy_cost", d.get("cost")), storage_value=d.get("storage_value", 0.0))


# -- building a record from results ---------------------------------------------------------
def trace_dict(tr: Trace | None) -> dict[str, Any] | None:
    """A day's time series for the report (s, 0/1, m)."""
    if tr is None:
        return None
    return {
        "times_s": tr.times_s.astype(int).tolist(),
        "pumps": {p: tr.pump_on[:, i].astype(int).tolist() for i, p in enumerate(tr.pump_ids)},
        "pump_kw": {p: np.round(tr.pump_kw[:, i], 4).tolist() for i, p in enumerate(tr.pump_ids)},
        "sensors_m": {s: np.round(tr.sensor_pressure_m[:, i], 4).tolist()
                      for i, s in enumerate(tr.sensor_ids)},
        "tanks_m": {t: np.round(tr.tank_level_m[:, i], 4).tolist() for i, t in enumerate(tr.tank_ids)},
        "min_pressure_m": np.round(tr.min_pressure_m, 4).tolist(),
    }


def savings(baseline: float, best: float | None) -> Savings | None:
    """Saving of ``best`` against ``baseline`` (currency per day, per year of 365 days, %;
    no % where the baseline costs nothing or less: its stored water pays for it)."""
    if best is None or not np.isfinite(baseline):
        return None
    d = baseline - best
    return Savings(round(d, 4), round(d * 365.0, 2),  # no share of a cost that is not positive
                   round(100.0 * d / baseline, 3) if baseline > 0 else None)


def thresholds_of(space: ThresholdSpace, x: np.ndarray | tuple[float, ...]) -> tuple[ThresholdRecord, ...]:
    """The thresholds of decision vector ``x`` (m)."""
    return tuple(ThresholdRecord(t.pump, t.period.name, t.sensor, hhmm(t.period.start_s),
                                 hhmm(t.period.end_s), round(t.on_below_m, 6), round(t.off_above_m, 6),
                                 t.quantity)
                 for t in space.to_set(np.asarray(x, dtype=float)).thresholds)


def result_record(res: EvaluationResult, space: ThresholdSpace,
                  exported_inp_cost: float | None = None) -> ResultRecord:
    """A result as the record keeps it (with the reference day's trace when it was taken)."""
    d = result_dict(res)
    return ResultRecord(
        label=d["label"], cost=d["cost"], feasible=d["feasible"], energy_kwh=d["energy_kwh"],
        objective=d["objective"], per_scenario=tuple(d["per_scenario"]),
        thresholds=thresholds_of(space, res.x) if res.x is not None else (),
        exported_inp_cost=exported_inp_cost,
        trace=trace_dict(res.per_scenario[0].run.trace),
        energy_cost=d["energy_cost"], storage_value=d["storage_value"])


def limits_of(feas: Any, pumps: Iterable[Any] = (), max_drift: float | None = None) -> dict[str, Any]:
    """What "safe" means, from the site's ``[feasibility]`` table (m, starts per day),
    each controlled pump's switching band (``[[pumps]] min_band_m``, m) and the multi-day
    check's drift limit (``[nightly] max_drift_m_per_day``, m/day; None: the default)."""
    return {"service_pressure_m": feas.service_pressure_m, "calibrate": feas.calibrate,
            "pressure_allowance_m": feas.pressure_allowance_m,
            "tank_end_tolerance_m": feas.tank_end_tolerance_m,
            "tank_min_margin_m": feas.tank_min_margin_m,
            "max_starts_per_day": feas.max_starts_per_day,
            "tank_end_reference": getattr(feas, "tank_end_reference", "start"),
            "min_band_m": {p.pump: float(getattr(p, "min_band_m", 0.0)) for p in pumps},
            **({"max_drift_m_per_day": max_drift} if max_drift is not None else {})}


def tariff_of(tariff: Any, start_clock_s: int = 0) -> dict[str, Any]:
    """The site's tariff as the record keeps it: blocks in clock time (``HH:MM``), prices
    per kWh, the demand charge per kW, the grid's CO₂ factor (kg/kWh or None) and the
    clock time of the simulation's start (s), which maps trace times to prices."""
    return {"blocks": [{"start": hhmm(b.start_s), "end": hhmm(b.end_s), "price": b.price}
                       for b in tariff.blocks],
            "demand_charge": tariff.demand_charge,
            "co2_kg_per_kwh": getattr(tariff, "co2_kg_per_kwh", None),
            "start_clock_s": int(start_clock_s)}


def now_utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def software() -> str:
    return f"wdn-control {__version__}"


def read_run(folder: str | Path) -> RunRecord:
    """The run record of a run folder.

    Raises
    ------
    InputError
        when the folder or its run.json is missing, not JSON, or lacks a key.
    """
    folder = Path(folder)
    p = folder / RUN_JSON
    if not folder.is_dir():
        raise InputError(f"{folder}: no such run folder")
    if not p.is_file():
        raise InputError(f"{p}: missing; is {folder} a run folder written by 'optimize'?")
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not valid JSON ({exc})") from None
    if not isinstance(d, dict):
        raise InputError(f"{p}: expected a JSON object")
    return RunRecord.from_json(d, str(p))
