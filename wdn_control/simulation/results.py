"""Frozen results of a simulated day and of a candidate over a scenario set (SI units)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wdn_control.model.config import Feasibility


@dataclass(frozen=True)
class SimMessage:
    """An EPANET warning or error at a simulation time (s)."""

    time_s: int
    code: int
    text: str


@dataclass(frozen=True)
class PumpStats:
    """One pump over the day: energy (kWh), cost (currency), starts, hours ON, peak kW,
    volume pumped (m³)."""

    pump: str
    energy_kwh: float
    cost: float
    starts: int
    hours_on: float
    peak_kw: float
    volume_m3: float = float("nan")


@dataclass(frozen=True)
class TankStats:
    """One tank over the day; levels in metres above the tank bottom, volumes in m³."""

    tank: str
    start_m: float
    end_m: float
    min_m: float
    max_m: float
    min_limit_m: float
    max_limit_m: float
    start_volume_m3: float = float("nan")
    end_volume_m3: float = float("nan")


@dataclass(frozen=True)
class Trace:
    """Time series at every hydraulic step (``times_s[k]`` is the start of step ``k``)."""

    times_s: np.ndarray
    pump_ids: tuple[str, ...]
    pump_on: np.ndarray  # (steps, pumps) bool
    pump_kw: np.ndarray  # (steps, pumps)
    sensor_ids: tuple[str, ...]
    sensor_pressure_m: np.ndarray  # (steps, sensors)
    tank_ids: tuple[str, ...]
    tank_level_m: np.ndarray  # (steps, tanks)
    min_pressure_m: np.ndarray  # (steps,) lowest pressure at a demand junction
    pump_flow_m3s: np.ndarray | None = None  # (steps, pumps) m³/s, 0 when off
    tank_volume_m3: np.ndarray | None = None  # (steps, tanks) m³


@dataclass(frozen=True)
class DayRun:
    """Raw outcome of one hydraulic run: a day, or ``days`` consecutive days."""

    completed: bool
    error: SimMessage | None
    warnings: tuple[SimMessage, ...]
    energy_cost: float
    demand_cost: float
    pumps: tuple[PumpStats, ...]
    tanks: tuple[TankStats, ...]
    min_pressure_m: float
    min_pressure_node: str
    min_pressure_time_s: int
    junction_min_m: np.ndarray = field(repr=False)
    junction_min_time_s: np.ndarray = field(repr=False)
    n_steps: int
    wall_s: float
    trace: Trace | None = field(default=None, repr=False)
    # the state at 00:00, after the INP's simple controls acted (EPANET applies those
    # before the first solution, rules only after it): pump ON per pump, sensor values (m)
    pumps_on_start: tuple[bool, ...] = ()
    sensors_start_m: tuple[float, ...] = ()
    # consecutive days the run covers, tanks carried over: costs, energy, hours ON and
    # volumes are then per day (the mean day), starts those of the day with the most,
    # tank and pressure extremes over the whole run, a tank's end level at its end
    days: int = 1

    @property
    def cost(self) -> float:
        """Energy cost plus demand charge, currency per day (the mean day of a longer run)."""
        return self.energy_cost + self.demand_cost

    @property
    def energy_kwh(self) -> float:
        return float(sum(p.energy_kwh for p in self.pumps))


@dataclass(frozen=True)
class Violation:
    """A failed feasibility check, with its margin (negative: by how much it failed).

    ``count`` is how many subjects failed the same check (e.g. junctions below their
    floor); ``subject`` is the worst of them.
    """

    check: str
    subject: str
    value: float
    limit: float
    margin: float
    unit: str
    time_s: int | None
    count: int
    message: str


@dataclass(frozen=True)
class Limits:
    """The limits one scenario is checked against (metres).

    ``pressure_floor_m[k]`` is the floor of ``junctions[k]``. Tanks not named in the
    dictionaries keep the plain rules (minimum level plus margin; start less tolerance).
    A tank in ``tank_min_held`` touched its floor under today's control on this day: it
    is held to today's lowest level, which it may reach but not go below.
    ``tolerated`` are the EPANET warnings today's control raised on this day; a
    candidate's warning of the same code within ``window_s`` of one of them is not held
    against it.
    """

    junctions: tuple[str, ...]
    pressure_floor_m: np.ndarray = field(repr=False)
    settings: Feasibility = field(default_factory=Feasibility)
    tank_end_floor_m: dict[str, float] = field(default_factory=dict)
    tank_min_floor_m: dict[str, float] = field(default_factory=dict)
    tank_min_held: frozenset[str] = frozenset()
    tolerated: tuple[SimMessage, ...] = ()
    window_s: float = 0.0
    calibrated: bool = False


@dataclass(frozen=True)
class ScenarioResult:
    """One candidate on one demand scenario, and the limits it was checked against.

    ``storage_value`` is the signed value of the water the tanks end the day short of
    their start (simulation/storage.py; currency, 0 when the site does not price it);
    ``storage`` the prices it was computed with.
    """

    scenario: str
    weight: float
    run: DayRun
    violations: tuple[Violation, ...]
    margin: float = float("nan")  # worst check margin, m (simulation/margins.py)
    limits: Limits | None = field(default=None, repr=False)
    storage_value: float = 0.0
    storage: Any = field(default=None, repr=False)  # simulation.storage.StoragePrices

    @property
    def feasible(self) -> bool:
        return not self.violations

    @property
    def energy_cost(self) -> float:
        """What EPANET's energy report says for the day: energy plus demand charge."""
        return self.run.cost

    @property
    def cost(self) -> float:
        """The storage-fair cost that every comparison uses."""
        return self.run.cost + self.storage_value


@dataclass(frozen=True)
class EvaluationResult:
    """One candidate over a scenario set: the robust objective and the verdict."""

    label: str
    x: tuple[float, ...] | None
    per_scenario: tuple[ScenarioResult, ...]
    objective: str
    wall_s: float

    @property
    def feasible(self) -> bool:
        return all(s.feasible for s in self.per_scenario)

    @property
    def completed(self) -> bool:
        return all(s.run.completed for s in self.per_scenario)

    def _objective(self, costs: list[float]) -> float:
        if not self.completed:
            return float("nan")
        return aggregate(np.array(costs), np.array([s.weight for s in self.per_scenario]), self.objective)

    @property
    def cost(self) -> float:
        """The objective over scenarios of the storage-fair cost (nan when a simulation failed)."""
        return self._objective([s.cost for s in self.per_scenario])

    @property
    def energy_cost(self) -> float:
        """The objective over scenarios of the energy cost alone (no storage value)."""
        return self._objective([s.energy_cost for s in self.per_scenario])

    @property
    def energy_kwh(self) -> float:
        w = np.array([s.weight for s in self.per_scenario])
        e = np.array([s.run.energy_kwh for s in self.per_scenario])
        return float(np.sum(w * e) / np.sum(w))

    @property
    def margin(self) -> float:
        """The worst check margin over the scenarios (m; < 0 when infeasible, nan unknown)."""
        return float(min(s.margin for s in self.per_scenario))

    @property
    def failed(self) -> tuple[tuple[str, str, float, float, int], ...]:
        """Every failed limit over the scenarios, once: ``(check, subject, margin, limit,
        count)`` with the worst margin (m, or starts) of any scenario and its limit, and the
        most subjects that failed the same check on one day (``count``: junctions below
        their floor)."""
        worst: dict[tuple[str, str], tuple[str, str, float, float, int]] = {}
        for s in self.per_scenario:
            for v in s.violations:
                k = (v.check, v.subject)
                old = worst.get(k)
                count = max(v.count, old[4]) if old else v.count
                if old is None or v.margin < old[2]:
                    worst[k] = (v.check, v.subject, float(v.margin), float(v.limit), int(count))
                else:
                    worst[k] = (*old[:4], int(count))
        return tuple(worst.values())

    @property
    def reasons(self) -> tuple[str, ...]:
        """Every violation, prefixed with its scenario when there are several."""
        many = len(self.per_scenario) > 1
        return tuple((f"{s.scenario}: " if many else "") + v.message
                     for s in self.per_scenario for v in s.violations)


def aggregate(costs: np.ndarray, weights: np.ndarray, objective: str) -> float:
    """Robust objective over scenarios.

    Parameters
    ----------
    costs : daily cost per scenario, currency.
    weights : scenario weights (normalised here).
    objective : ``mean`` (weighted mean), ``worst`` (maximum) or ``cvar:ALPHA`` (the
        weighted mean of the worst ``1 - ALPHA`` share of the weight).
    """
    costs = np.asarray(costs, dtype=float)
    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    if objective == "mean":
        return float(np.sum(w * costs))
    if objective == "worst":
        return float(np.max(costs))
    if objective.startswith("cvar:"):
        alpha = float(objective.split(":", 1)[1])
        tail = 1.0 - alpha
        order = np.argsort(-costs)
        acc, total = 0.0, 0.0
        for i in order:
            take = min(w[i], tail - acc)
            if take <= 0:
                break
            total += take * costs[i]
            acc += take
        return float(total / acc)
    raise ValueError(f"unknown objective {objective!r}")
