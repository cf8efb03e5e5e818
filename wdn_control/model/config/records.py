"""The site configuration's records: one frozen dataclass per table, SI units (metres,
seconds) inside. :mod:`wdn_control.model.config.load` builds them from the TOML file; the
keys each table accepts, with their units, defaults and bounds, are documented beside
their checks (one module per table) and gathered in ``docs/configuration.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wdn_control.model.tariff import DAY_S, Tariff
from wdn_control.model.units import inp_pressure_unit


@dataclass(frozen=True)
class Grid:
    """Threshold values a sensor can be set to, metres of pressure head."""

    min_m: float
    max_m: float
    step_m: float

    def values(self) -> np.ndarray:
        """The grid levels, min to max inclusive."""
        n = round((self.max_m - self.min_m) / self.step_m)
        return np.round(self.min_m + self.step_m * np.arange(n + 1), 9)


@dataclass(frozen=True)
class Period:
    """A clock-time window ``[start_s, end_s)``; wraps midnight when start > end."""

    name: str
    start_s: int
    end_s: int

    @property
    def wraps(self) -> bool:
        return self.start_s > self.end_s

    @property
    def whole_day(self) -> bool:
        return self.start_s == self.end_s or (self.start_s == 0 and self.end_s == DAY_S)

    def contains(self, clock_s: float) -> bool:
        c = clock_s % DAY_S
        if self.whole_day:
            return True
        if self.wraps:
            return c >= self.start_s or c < self.end_s
        return self.start_s <= c < self.end_s


DEFAULT_PERIODS = (Period("day", 6 * 3600, 23 * 3600), Period("night", 23 * 3600, 6 * 3600))


@dataclass(frozen=True)
class PumpControl:
    """One controlled pump: its sensor, its periods and its threshold grids.

    ``sensor`` is None in the file when the default (the pump's discharge node) is
    wanted; :func:`wdn_control.model.network.check_config` fills it in. A sensor is a
    junction (thresholds on its pressure head) or a tank (thresholds on its level).
    """

    pump: str
    sensor: str | None
    periods: tuple[Period, ...]
    lower: Grid
    upper: Grid
    bypass: tuple[str, ...] = ()  # links closed while the pump runs, opened when it stops
    min_band_m: float = 0.0  # least off_above - on_below (m): a band sensor noise cannot cross
    # set by check_config: the sensor is a tank, whose "pressure" is its level (m above
    # its bottom; rules read TANK id LEVEL)
    sensor_is_tank: bool = False
    # what "opened" means for a bypass that is a throttle control valve: its loss
    # coefficient as today's rules set it (dimensionless); None: fully open
    bypass_open_setting: float | None = None
    # the lead pump of this pump's station (same sensor): in every period this pump's ON
    # and OFF thresholds stay at or below the lead's (it starts after the lead as the
    # level falls and stops before it as the level rises); None: no order
    lag_of: str | None = None


@dataclass(frozen=True)
class TankLimits:
    """One tank's own limits (``[feasibility.tanks.ID]``), metres; None: the site's."""

    tank: str
    min_margin_m: float | None = None
    end_tolerance_m: float | None = None


# Default switching band: this many steps of the pump's coarser grid (0.5 m on 0.1-m grids).
BAND_STEPS = 5


@dataclass(frozen=True)
class Feasibility:
    """What "safe" means at this site (docs/design.md §2, c3)."""

    service_pressure_m: float = 20.0
    calibrate: bool = True  # floors relative to the current control (feasibility.py)
    pressure_allowance_m: float = 0.0
    tank_end_tolerance_m: float = 0.1
    tank_min_margin_m: float = 0.0
    max_starts_per_day: int | None = None
    # an EPANET warning today's control raises on the same day within this many minutes
    # (same code) does not count against a candidate
    warning_window_minutes: float = 60.0
    tanks: tuple[TankLimits, ...] = ()
    # "start": a tank ends no lower than min(start, today's end) - tolerance (the stored
    # water's value settles the rest, [storage]); "today": no lower than today's control
    # ends it, less the tolerance
    tank_end_reference: str = "start"

    def tank_margin_m(self, tank: str) -> float:
        """Margin above a tank's minimum level (m)."""
        t = next((x for x in self.tanks if x.tank == tank), None)
        return self.tank_min_margin_m if t is None or t.min_margin_m is None else t.min_margin_m

    def tank_tolerance_m(self, tank: str) -> float:
        """How far below its start (or today's end) a tank may end the day (m)."""
        t = next((x for x in self.tanks if x.tank == tank), None)
        return (self.tank_end_tolerance_m if t is None or t.end_tolerance_m is None
                else t.end_tolerance_m)


@dataclass(frozen=True)
class TankStorage:
    """How one tank's stored water is priced (``[storage.tanks.ID]``); None: found."""

    tank: str
    pumps: tuple[str, ...] | None = None  # the pumps that fill it
    value_per_m3: float | None = None  # a fixed price of a stored m³, currency/m³


@dataclass(frozen=True)
class StorageSettings:
    """The storage-fair cost (``[storage]``, simulation/storage.py).

    With ``value = true`` every cost compared (candidate, today's control, the gate) is
    the energy cost plus the value of the water the tanks end the day short of their
    start: volume × the kWh per m³ that the tank's filling pumps achieve under today's
    control that day × the cheapest price they can run at (``price_per_kwh``; default
    the tariff's lowest).
    """

    value: bool = True
    price_per_kwh: float | None = None
    tanks: tuple[TankStorage, ...] = ()

    def tank(self, tank: str) -> TankStorage:
        return next((t for t in self.tanks if t.tank == tank), TankStorage(tank))


@dataclass(frozen=True)
class OptimizerSettings:
    """Settings of the SMBO loop (paper §4.2; mlrMBO defaults where the paper is silent)."""

    initial_design: int = 10
    # the share of the initial design drawn near today's control (the constrained method,
    # when today's control is a point of the space; optimize/optimizer.py: initial_design).
    # 0, the whole space: at 0.5 the robust Net6 case gained 4 EUR/day on the mean, but the
    # onboarding networks lost (Net1 both seeds, ky4 and ky10 one each; docs/benchmarks.md)
    design_near_today: float = 0.0
    budget: int = 200
    acquisition: str = "ei"
    seed: int = 1
    mode: str = "discrete"
    lcb_beta: float | None = None  # None: 2 on the grid, 1 relaxed (mlrMBO)
    aei_noise: float = 1e-6
    n_trees: int = 100
    focus_points: int = 1000
    focus_maxit: int = 5
    focus_restarts: int = 3
    local_points: int = 0  # 0: the paper's focus search alone
    local_anchors: int = 5
    # "auto" (the default): "local-then-model" from today's control or up to 20
    # thresholds, else the constrained method; either way its model is the margin rule with
    # its local fallback, no trust region (ops/jobs.py: resolved_method; the site's
    # feasibility_rule, trust_region and trust_perturb_target apply only with method =
    # "constrained"); "local": compass search from today's control;
    # "paper": forest + SVM region + focus search, as published;
    # "constrained": the constraint-aware SMBO of optimize/constrained.py
    method: str = "auto"
    trust_region: bool = False  # the constrained method's trust region
    trust_failure_tol: int = 0  # 0: max(4, ceil(dim / 4))
    # the trust region's candidates change fewer coordinates while fewer than this share
    # of the last 10 proposals were feasible (0: a fixed count)
    trust_perturb_target: float = 0.0
    # how the constrained method's feasibility enters the acquisition: from a forest on
    # the check margins, among P >= p_min ("threshold") or a x P^gamma ("product"), or
    # the paper's SVM region ("svm")
    feasibility_rule: str = "threshold"
    p_min: float = 0.5
    gamma: float = 1.0


@dataclass(frozen=True)
class SimulationSettings:
    """How the evaluator runs EPANET."""

    # the longest hydraulic step (s) while a threshold reads a junction's pressure: EPANET
    # recomputes a pressure only at a solution (a tank's level it times exactly); 0: the
    # INP's own step (docs/design.md, "Switching")
    pressure_step_s: int = 300


@dataclass(frozen=True)
class ObjectiveSettings:
    """The horizon a candidate is evaluated over: ``days`` consecutive days, the tanks
    carried from one day to the next (the multi-day check's own run). ``None``: as many
    days as the INP's longest demand pattern not replaced by the history covers (whole
    days, at most :data:`MAX_HORIZON_DAYS`), one for daily patterns."""

    days: int | None = None


MAX_HORIZON_DAYS = 7  # the multi-day check's days: an objective longer than the check is not checked


@dataclass(frozen=True)
class ExportSettings:
    """How exports speak to the plant: one pressure unit for every export (m, bar, psi;
    tank levels in ft beside psi, else m). ``None``: the INP's own (psi for US units)."""

    unit: str | None = None

    def unit_for(self, flow_units: str) -> str:
        """The site's export unit for an INP with these flow units."""
        return self.unit or inp_pressure_unit(flow_units)


@dataclass(frozen=True)
class DemandColumn:
    """A historian flow column and the network demand patterns it drives."""

    column: str
    patterns: tuple[str, ...]


@dataclass(frozen=True)
class DemandSettings:
    """Where the demand history is and how scenarios are drawn from it."""

    history: Path
    columns: tuple[DemandColumn, ...]
    timestamp: str = "timestamp"
    timezone: str = "UTC"
    select: str = "representative"  # | "recent"
    window_days: int = 28
    scenarios: int = 7
    objective: str = "mean"  # | "worst" | "cvar:ALPHA"
    max_gap_hours: float = 2.0
    spike_factor: float = 4.0
    delimiter: str | None = None  # None: detected from the header line
    decimal: str | None = None  # None: detected from the values ("." or ",")
    thousands: str | None = None  # None: detected ("1.234,5" or "1,234.5")
    date_format: str | None = None  # strftime; None: ISO 8601 (or dayfirst)
    dayfirst: bool = False
    na_values: tuple[str, ...] = ()  # missing-value tokens beyond the built-in ones
    synthetic: bool = False  # the history is generated, not measured (the report says so)
    max_age_days: float = 3.0  # a night whose newest clean day is older says so
    hold_age_days: float = 14.0  # ... and is held when it is older than this


@dataclass(frozen=True)
class ExecutionSettings:
    """Where evaluations run (``wdn_control.ops.execution``)."""

    executor: str = "processes"  # "serial" | "processes" | "dask"
    workers: int = 0  # 0: one per CPU core
    scheduler: str | None = None  # Dask scheduler address; None: a LocalCluster
    batch: int = 0  # proposals per iteration; 0: one per worker
    evaluation_timeout_s: float = 600.0  # a worker's time for one evaluation before it is killed

    def n_workers(self) -> int:
        import os

        return self.workers or max(1, os.cpu_count() or 1)

    def batch_size(self) -> int:
        """Proposals per iteration: ``batch``, or one per worker (one when serial)."""
        return 1 if self.executor == "serial" and not self.batch else (self.batch or self.n_workers())


@dataclass(frozen=True)
class NightWindow:
    """The hours a night may run, local clock time (s after midnight); an end at or before
    the start is on the next day."""

    start_s: int
    end_s: int

    def text(self) -> str:
        def hm(s: int) -> str:
            return f"{s // 3600:02d}:{s % 3600 // 60:02d}"
        return f"{hm(self.start_s)}-{hm(self.end_s)}"


@dataclass(frozen=True)
class NightlySettings:
    """The nightly job: where it keeps its store and publishes, when and how long it runs."""

    store: Path
    outbox: Path
    workdir: Path
    log: Path
    schedule: str = "0 2 * * *"
    timezone: str = "UTC"
    budget: int = 60
    deadline_minutes: float = 60.0
    gate_margin: float = 0.01  # fraction of the baseline cost
    manual_approval: bool = False
    misfire_grace_s: int = 3600
    warm_best: int = 3
    max_drift_m_per_day: float = 0.1  # the gate: how fast a tank may fall over the multi-day check
    window: NightWindow | None = None  # None: the night ends at its deadline alone


@dataclass(frozen=True)
class SiteConfig:
    """A parsed, validated site configuration."""

    path: Path
    name: str
    network: Path
    currency: str
    tariff: Tariff
    feasibility: Feasibility
    pumps: tuple[PumpControl, ...]
    optimizer: OptimizerSettings = field(default_factory=OptimizerSettings)
    export: ExportSettings = field(default_factory=ExportSettings)
    config_hash: str = ""
    demand: DemandSettings | None = None
    nightly: NightlySettings | None = None
    execution: ExecutionSettings = field(default_factory=ExecutionSettings)
    storage: StorageSettings = field(default_factory=StorageSettings)
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    objective: ObjectiveSettings = field(default_factory=ObjectiveSettings)
