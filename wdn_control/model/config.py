"""Site configuration: one TOML file per site, parsed into frozen dataclasses.

Every mistake raises :class:`~wdn_control.errors.ConfigError` naming the file, the key
and what was expected. Ids of pumps and nodes are checked against the network by
:func:`wdn_control.model.network.check_config`, which needs the INP loaded.
"""

from __future__ import annotations

import difflib
import hashlib
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wdn_control.errors import ConfigError
from wdn_control.fileio import path_problem
from wdn_control.model.tariff import DAY_S, PriceBlock, Tariff
from wdn_control.model.units import inp_pressure_unit

ACQUISITIONS = ("ei", "aei", "lcb", "random")
METHODS = ("auto", "constrained", "paper", "local")  # local: compass search (optimize/local.py)
FEASIBILITY_RULES = ("threshold", "product", "svm")  # the constrained method's (optimize/constrained.py)
MODES = ("discrete", "relaxed")
PRESSURE_UNITS = ("m", "bar", "psi")
# bounds on what would exhaust the machine's memory or a night's time
MAX_GRID_LEVELS = 10_000  # levels per threshold grid
MAX_PRICE = 1e6  # currency per kWh (or per kW): above any tariff in any currency, below
# what EPANET's energy report can hold (a price of 1e308 overflows it: error 252)
MAX_EVALUATIONS = 100_000  # initial design, budget: each one 24 h of EPANET per scenario
LIMIT_WHY = {
    "initial_design": "each point is a full simulation of every demand day, and the models "
                      "are refitted on all of them at every step",
    "budget": "each evaluation is a full simulation of every demand day",
}


@dataclass(frozen=True)
class Grid:
    """Threshold values a sensor can be set to, metres of pressure head."""

    min_m: float
    max_m: float
    step_m: float

    def values(self) -> np.ndarray:
        """The grid levels, min to max inclusive."""
        n = int(round((self.max_m - self.min_m) / self.step_m))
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
    # "auto" (the default): the constrained method with its margin rule and its local
    # fallback, no trust region, at every size (ops/jobs.py: resolved_method; the site's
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


@dataclass(frozen=True)
class ExecutionSettings:
    """Where evaluations run (``wdn_control.ops.execution``)."""

    executor: str = "processes"  # "serial" | "processes" | "dask"
    workers: int = 0  # 0: one per CPU core
    scheduler: str | None = None  # Dask scheduler address; None: a LocalCluster
    batch: int = 0  # proposals per iteration; 0: one per worker

    def n_workers(self) -> int:
        import os

        return self.workers or max(1, os.cpu_count() or 1)

    def batch_size(self) -> int:
        """Proposals per iteration: ``batch``, or one per worker (one when serial)."""
        return 1 if self.executor == "serial" and not self.batch else (self.batch or self.n_workers())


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


# --- parsing helpers ----------------------------------------------------------------

_TIME = re.compile(r"^(\d{1,2}):(\d{2})$")


def _nonfinite(v: Any, key: str = "") -> tuple[str, float] | None:
    """The dotted key (``pumps[0].lower.max``) of the first NaN or infinity in a parsed
    TOML document, and the value; None where every number is finite."""
    if isinstance(v, float):
        return None if math.isfinite(v) else (key, v)
    items = (v.items() if isinstance(v, dict) else
             ((f"[{i}]", x) for i, x in enumerate(v)) if isinstance(v, list) else ())
    for k, x in items:
        sub = f"{key}{k}" if k.startswith("[") else (f"{key}.{k}" if key else k)
        if (bad := _nonfinite(x, sub)) is not None:
            return bad
    return None


class _Reader:
    """Typed access to one TOML table, with errors that name file and key."""

    def __init__(self, path: Path, table: dict[str, Any], prefix: str) -> None:
        self.path, self.table, self.prefix = path, table, prefix

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def fail(self, k: str, msg: str) -> ConfigError:
        return ConfigError(self.path, self.key(k), msg)

    def check_keys(self, allowed: set[str]) -> None:
        for k in self.table:
            if k not in allowed:
                raise self.fail(k, f"unknown key `{k}`; {did_you_mean(k, allowed)}")

    def get(self, k: str, kind: type | tuple[type, ...], default: Any = ..., *,
            what: str = "") -> Any:
        if k not in self.table:
            if default is ...:
                raise self.fail(k, f"missing; expected {what or _kind_name(kind)}")
            return default
        v = self.table[k]
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, kind) or (isinstance(v, bool) and kind is not bool):
            raise self.fail(k, f"expected {what or _kind_name(kind)}, got {v!r}")
        return v

    def number(self, k: str, default: Any = ..., *, lo: float | None = None,
               hi: float | None = None, strict_lo: bool = False) -> float:
        v = self.get(k, float, default, what="a number")
        if v is None:
            return v
        if lo is not None and (v < lo or (strict_lo and v == lo)):
            raise self.fail(k, f"expected a number {'>' if strict_lo else '>='} {lo}, got {v}")
        if hi is not None and v > hi:
            raise self.fail(k, f"expected a number <= {hi}, got {v}")
        return float(v)

    def integer(self, k: str, default: Any = ..., *, lo: int | None = None,
                hi: int | None = None) -> int:
        v = self.get(k, int, default, what="an integer")
        if v is not None and lo is not None and v < lo:
            raise self.fail(k, f"expected an integer >= {lo}, got {v}")
        if v is not None and hi is not None and v > hi:
            raise self.fail(k, f"expected an integer <= {hi}, got {v}: {LIMIT_WHY.get(k, '')}".rstrip(": "))
        return v

    def choice(self, k: str, options: tuple[str, ...], default: Any = ...) -> str:
        v = self.get(k, str, default, what=f"one of {', '.join(options)}")
        if v not in options:
            raise self.fail(k, f"expected one of {', '.join(options)}, got {v!r}")
        return v

    def clock(self, k: str, default: Any = ..., *, allow_24: bool = False) -> int:
        v = self.get(k, str, default, what='a clock time "HH:MM"')
        if isinstance(v, int):
            return v
        m = _TIME.match(v)
        if not m:
            raise self.fail(k, f'expected a clock time "HH:MM", got {v!r}')
        h, mi = int(m.group(1)), int(m.group(2))
        if mi > 59 or h > 24 or (h == 24 and (mi or not allow_24)):
            raise self.fail(k, f'expected a clock time "HH:MM" between 00:00 and '
                               f'{"24:00" if allow_24 else "23:59"}, got {v!r}')
        return h * 3600 + mi * 60

    def sub(self, k: str, required: bool = False) -> "_Reader":
        v = self.table.get(k)
        if v is None:
            if required:
                raise self.fail(k, "missing table")
            v = {}
        if not isinstance(v, dict):
            raise self.fail(k, f"expected a table, got {v!r}")
        return _Reader(self.path, v, self.key(k))


def did_you_mean(name: str, valid: set[str], fmt: Any = None) -> str:
    """``did you mean `budget`?`` (difflib's nearest valid name), or the valid names."""
    fmt = fmt or (lambda v: f"`{v}`")
    near = difflib.get_close_matches(name, sorted(valid), n=1, cutoff=0.6)
    if not near:
        near = [v for v in sorted(valid) if v.lower() == name.lower()]
    if near:
        return f"did you mean {fmt(near[0])}?"
    return "expected one of: " + ", ".join(fmt(v) for v in sorted(valid))


def _kind_name(kind: type | tuple[type, ...]) -> str:
    names = {str: "a string", float: "a number", int: "an integer", bool: "true or false",
             list: "a list", dict: "a table"}
    if isinstance(kind, tuple):
        return " or ".join(names.get(k, k.__name__) for k in kind)
    return names.get(kind, kind.__name__)


# --- sections -----------------------------------------------------------------------------

def _tariff(r: _Reader) -> Tariff:
    r.check_keys({"hourly", "blocks", "demand_charge", "co2_kg_per_kwh"})
    dc = r.number("demand_charge", 0.0, lo=0.0, hi=MAX_PRICE)
    co2 = r.number("co2_kg_per_kwh", None, lo=0.0)  # grid emission factor, optional
    if ("hourly" in r.table) == ("blocks" in r.table):
        raise r.fail("hourly", "give exactly one of 'hourly' (24 prices) or 'blocks'")
    if "hourly" in r.table:
        prices = r.get("hourly", list)
        if len(prices) != 24 or not all(isinstance(p, (int, float)) and not isinstance(p, bool)
                                        and 0 <= p <= MAX_PRICE for p in prices):
            raise r.fail("hourly", f"expected 24 non-negative prices per kWh (each at most "
                                   f"{MAX_PRICE:g}), got {prices!r}")
        return Tariff(Tariff.hourly([float(p) for p in prices]).blocks, dc, co2)
    raw = r.get("blocks", list)
    blocks = []
    for i, b in enumerate(raw):
        if not isinstance(b, dict):
            raise r.fail(f"blocks[{i}]", f"expected a table {{start, end, price}}, got {b!r}")
        br = _Reader(r.path, b, r.key(f"blocks[{i}]"))
        br.check_keys({"start", "end", "price"})
        s, e = br.clock("start"), br.clock("end", allow_24=True)
        if e <= s:
            raise br.fail("end", f"expected an end after start ({b['start']}); "
                                 "split a block across midnight into two")
        blocks.append(PriceBlock(s, e, br.number("price", lo=0.0, hi=MAX_PRICE)))
    blocks.sort(key=lambda b: b.start_s)
    edge = 0
    for b in blocks:
        if b.start_s != edge:
            raise r.fail("blocks", f"blocks must cover 00:00-24:00 without gaps or overlaps; "
                                   f"problem at {edge // 3600:02d}:{edge % 3600 // 60:02d}")
        edge = b.end_s
    if edge != DAY_S:
        raise r.fail("blocks", "blocks must end at 24:00")
    return Tariff(tuple(blocks), dc, co2)


def _readable(r: _Reader, k: str, p: Path, what: str) -> Path:
    """The path of key ``k``, resolved, or an error that names the key and the problem."""
    why = path_problem(p)
    if why is not None:
        raise r.fail(k, f"{what} {p}: {why}")
    return p.resolve()


def _grid(r: _Reader, k: str) -> Grid:
    g = r.sub(k, required=True)
    g.check_keys({"min", "max", "step"})
    lo, hi = g.number("min", lo=0.0), g.number("max", lo=0.0)
    step = g.number("step", lo=0.0, strict_lo=True)
    if hi < lo:
        raise g.fail("max", f"empty grid: max {hi} is below min {lo}")
    n = (hi - lo) / step
    if n + 1 > MAX_GRID_LEVELS:  # the grid is held and searched level by level
        raise g.fail("step", f"a step of {step:g} gives {n + 1:.3g} levels between {lo:g} and "
                             f"{hi:g}; at most {MAX_GRID_LEVELS} levels per threshold (a step of "
                             f"at least {(hi - lo) / (MAX_GRID_LEVELS - 1):.3g} m): finer than a "
                             "sensor reads, and the search would hold every level in memory")
    if abs(n - round(n)) > 1e-6:
        raise g.fail("step", f"expected a step that divides max - min ({hi - lo:g}), got {step:g}")
    return Grid(lo, hi, step)


def _pump(r: _Reader) -> PumpControl:
    r.check_keys({"id", "sensor", "periods", "lower", "upper", "bypass", "min_band_m"})
    pid = r.get("id", str)
    sensor = r.get("sensor", str, None)
    if sensor is not None and not sensor.strip():
        raise r.fail("sensor", "empty; leave the key out for the pump's discharge node, or name "
                               "a junction or a tank")
    bypass = r.get("bypass", list, [], what="a list of link ids")
    if not all(isinstance(b, str) for b in bypass):
        raise r.fail("bypass", f"expected a list of link ids (strings), got {bypass!r}")
    lower, upper = _grid(r, "lower"), _grid(r, "upper")
    if lower.min_m >= upper.max_m:
        raise r.fail("lower", f"lower grid ({lower.min_m:g}-{lower.max_m:g} m) lies entirely at "
                              f"or above the upper grid ({upper.min_m:g}-{upper.max_m:g} m): "
                              "no pair with on_below < off_above exists")
    band = r.number("min_band_m", None, lo=0.0)
    if band is None:  # the default, narrowed to what the grids allow
        band = min(BAND_STEPS * max(lower.step_m, upper.step_m), upper.max_m - lower.min_m)
    elif lower.min_m + band > upper.max_m + 1e-9:
        raise r.fail("min_band_m", f"a band of {band:g} m does not fit the grids: the lowest ON "
                                   f"threshold ({lower.min_m:g} m) plus the band exceeds the "
                                   f"highest OFF threshold ({upper.max_m:g} m); expected at most "
                                   f"{upper.max_m - lower.min_m:g}")
    periods = DEFAULT_PERIODS
    if "periods" in r.table:
        raw = r.get("periods", list)
        if not raw:
            raise r.fail("periods", "expected at least one period")
        out = []
        for i, p in enumerate(raw):
            if not isinstance(p, dict):
                raise r.fail(f"periods[{i}]", f"expected a table {{name, start, end}}, got {p!r}")
            pr = _Reader(r.path, p, r.key(f"periods[{i}]"))
            pr.check_keys({"name", "start", "end"})
            name = pr.get("name", str)
            if not re.fullmatch(r"[A-Za-z0-9]+", name):
                raise pr.fail("name", f"expected letters and digits only, got {name!r}")
            out.append(Period(name, pr.clock("start"), pr.clock("end", allow_24=True)))
        _check_periods(r, out)
        periods = tuple(out)
    return PumpControl(pid, sensor, periods, lower, upper, tuple(bypass), round(band, 9))


def _check_periods(r: _Reader, periods: list[Period]) -> None:
    """Periods of one pump must tile the day exactly once."""
    names = [p.name for p in periods]
    if len(set(names)) != len(names):
        raise r.fail("periods", f"period names must be unique, got {names}")
    cover = np.zeros(DAY_S // 60, dtype=int)
    for p in periods:
        minutes = np.arange(DAY_S // 60) * 60
        cover += np.array([p.contains(m) for m in minutes])
    if not np.all(cover == 1):
        bad = int(np.argmax(cover != 1)) * 60
        raise r.fail("periods", "periods must cover the whole day exactly once; "
                                f"{'gap' if cover[bad // 60] == 0 else 'overlap'} at "
                                f"{bad // 3600:02d}:{bad % 3600 // 60:02d}")


def _feasibility(r: _Reader) -> Feasibility:
    r.check_keys({"service_pressure_m", "calibrate", "pressure_allowance_m",
                  "tank_end_tolerance_m", "tank_min_margin_m", "max_starts_per_day",
                  "warning_window_minutes", "tanks", "tank_end_reference"})
    tanks = [TankLimits(tid, t.number("min_margin_m", None, lo=0.0), t.number("end_tolerance_m", None, lo=0.0))
             for tid, t in _per_tank(r, ("min_margin_m", "end_tolerance_m"))]
    return Feasibility(
        service_pressure_m=r.number("service_pressure_m", 20.0, lo=0.0),
        calibrate=r.get("calibrate", bool, True),
        pressure_allowance_m=r.number("pressure_allowance_m", 0.0, lo=0.0),
        tank_end_tolerance_m=r.number("tank_end_tolerance_m", 0.1, lo=0.0),
        tank_min_margin_m=r.number("tank_min_margin_m", 0.0, lo=0.0),
        max_starts_per_day=r.integer("max_starts_per_day", None, lo=1),
        warning_window_minutes=r.number("warning_window_minutes", 60.0, lo=0.0),
        tanks=tuple(tanks),
        tank_end_reference=r.choice("tank_end_reference", ("start", "today"), "start"),
    )


def _per_tank(r: _Reader, keys: tuple[str, ...]) -> list[tuple[str, _Reader]]:
    """The ``tanks.ID`` sub-tables of a table, each checked to hold only ``keys``."""
    tr = r.sub("tanks")
    out = []
    for tid in tr.table:
        t = tr.sub(tid)
        if not t.table:
            raise tr.fail(tid, f"expected a table {{{', '.join(keys)}}}")
        t.check_keys(set(keys))
        out.append((tid, t))
    return out


def _storage(r: _Reader) -> StorageSettings:
    r.check_keys({"value", "price_per_kwh", "tanks"})
    tanks = []
    for tid, t in _per_tank(r, ("pumps", "value_per_m3")):
        pumps = t.get("pumps", list, None, what="a list of pump ids")
        if pumps is not None and (not pumps or not all(isinstance(x, str) for x in pumps)):
            raise t.fail("pumps", f"expected a non-empty list of pump ids (strings), got {pumps!r}")
        tanks.append(TankStorage(tid, tuple(pumps) if pumps is not None else None,
                                 t.number("value_per_m3", None, lo=0.0)))
    return StorageSettings(r.get("value", bool, True), r.number("price_per_kwh", None, lo=0.0),
                           tuple(tanks))


def _optimizer(r: _Reader) -> OptimizerSettings:
    d = OptimizerSettings()
    r.check_keys(set(d.__dataclass_fields__))
    p_min = r.number("p_min", d.p_min, lo=0.0, strict_lo=True)
    if p_min >= 1.0:  # P >= 1 is never predicted
        raise r.fail("p_min", f"expected a number < 1, got {p_min}")
    return OptimizerSettings(
        initial_design=r.integer("initial_design", d.initial_design, lo=2, hi=MAX_EVALUATIONS),
        budget=r.integer("budget", d.budget, lo=0, hi=MAX_EVALUATIONS),
        acquisition=r.choice("acquisition", ACQUISITIONS, d.acquisition),
        seed=r.integer("seed", d.seed, lo=0),
        mode=r.choice("mode", MODES, d.mode),
        lcb_beta=r.number("lcb_beta", d.lcb_beta, lo=0.0),
        aei_noise=r.number("aei_noise", d.aei_noise, lo=0.0),
        n_trees=r.integer("n_trees", d.n_trees, lo=2),
        focus_points=r.integer("focus_points", d.focus_points, lo=1),
        focus_maxit=r.integer("focus_maxit", d.focus_maxit, lo=1),
        focus_restarts=r.integer("focus_restarts", d.focus_restarts, lo=1),
        local_points=r.integer("local_points", d.local_points, lo=0),
        local_anchors=r.integer("local_anchors", d.local_anchors, lo=1),
        method=r.choice("method", METHODS, d.method),
        trust_region=r.get("trust_region", bool, d.trust_region),
        trust_failure_tol=r.integer("trust_failure_tol", d.trust_failure_tol, lo=0),
        trust_perturb_target=r.number("trust_perturb_target", d.trust_perturb_target,
                                      lo=0.0, hi=1.0),
        feasibility_rule=r.choice("feasibility_rule", FEASIBILITY_RULES, d.feasibility_rule),
        p_min=p_min,
        gamma=r.number("gamma", d.gamma, lo=0.0),
    )


def _timezone(r: _Reader, default: str) -> str:
    """The table's ``timezone`` key: an IANA name (``Europe/Rome``) or ``UTC``."""
    from zoneinfo import ZoneInfo

    tz = r.get("timezone", str, default, what="an IANA time zone such as Europe/Rome, or UTC")
    try:
        ZoneInfo(tz)
    except Exception:
        raise r.fail("timezone", f"unknown time zone {tz!r}; expected an IANA name such as "
                                 "Europe/Rome, or UTC") from None
    return tz


def _demand(r: _Reader, base: Path) -> DemandSettings | None:
    if not r.table:
        return None
    d = DemandSettings(Path("."), ())
    r.check_keys({"history", "columns", "timestamp", "timezone", "select", "window_days",
                  "scenarios", "objective", "max_gap_hours", "spike_factor", "delimiter",
                  "decimal", "thousands", "date_format", "dayfirst", "na_values", "synthetic"})
    hist = _readable(r, "history", base / r.get("history", str, what="a path to the history "
                                                   "CSV, relative to this file"), "history file")
    tz = _timezone(r, d.timezone)
    raw = r.get("columns", list, what="a list of {column, patterns} tables")
    cols = []
    for i, c in enumerate(raw):
        if not isinstance(c, dict):
            raise r.fail(f"columns[{i}]", f"expected a table {{column, patterns}}, got {c!r}")
        cr = _Reader(r.path, c, r.key(f"columns[{i}]"))
        cr.check_keys({"column", "patterns"})
        pats = cr.get("patterns", list, what="a list of pattern ids")
        if not pats or not all(isinstance(x, str) for x in pats):
            raise cr.fail("patterns", f"expected a non-empty list of pattern ids, got {pats!r}")
        cols.append(DemandColumn(cr.get("column", str), tuple(pats)))
    if not cols:
        raise r.fail("columns", "expected at least one {column, patterns} table")
    obj = r.get("objective", str, d.objective, what='"mean", "worst" or "cvar:ALPHA"')
    if obj not in ("mean", "worst"):
        try:
            alpha = float(obj.split(":", 1)[1]) if obj.startswith("cvar:") else None
        except ValueError:
            alpha = None
        if alpha is None or not 0.0 <= alpha < 1.0:
            raise r.fail("objective", f'expected "mean", "worst" or "cvar:ALPHA" with 0 <= ALPHA < 1, got {obj!r}')
    fmt = _csv_format(r)
    return DemandSettings(
        **fmt,
        history=hist, columns=tuple(cols), timestamp=r.get("timestamp", str, d.timestamp),
        timezone=tz, select=r.choice("select", ("representative", "recent"), d.select),
        window_days=r.integer("window_days", d.window_days, lo=1),
        scenarios=r.integer("scenarios", d.scenarios, lo=1), objective=obj,
        max_gap_hours=r.number("max_gap_hours", d.max_gap_hours, lo=0.0),
        spike_factor=r.number("spike_factor", d.spike_factor, lo=1.0, strict_lo=True),
        synthetic=r.get("synthetic", bool, False))


DELIMITERS = {",": "comma", ";": "semicolon", "\t": "tab", "|": "vertical bar"}


def _csv_format(r: _Reader) -> dict[str, Any]:
    """How the history CSV is written: separator, decimal mark, thousands, dates, missing."""
    delim = r.get("delimiter", str, None, what='a separator: ",", ";", "\\t" or "|"')
    if delim is not None and delim not in DELIMITERS:
        raise r.fail("delimiter", f'expected one of ",", ";", "\\t" (tab) or "|", got {delim!r}')
    dec = r.get("decimal", str, None, what='"." or ","')
    if dec is not None and dec not in (".", ","):
        raise r.fail("decimal", f'expected "." or ",", got {dec!r}')
    if dec is not None and dec == delim:
        raise r.fail("decimal", f"the decimal mark {dec!r} is also the separator; expected "
                                "different characters")
    th = r.get("thousands", str, None, what='a thousands separator: ".", ",", " ", "\'" or ""')
    if th is not None and th not in (".", ",", " ", "'", ""):
        raise r.fail("thousands", f"expected \".\", \",\", \" \", \"'\" or \"\" (none), got {th!r}")
    if th and th in (dec, delim):
        raise r.fail("thousands", f"the thousands separator {th!r} is also the "
                                  f"{'decimal mark' if th == dec else 'separator'}; expected "
                                  "different characters")
    date_format = r.get("date_format", str, None, what='a strftime format such as "%d/%m/%Y %H:%M"')
    if date_format is not None and "%" not in date_format:
        raise r.fail("date_format", f'expected a strftime format such as "%d/%m/%Y %H:%M", '
                                    f"got {date_format!r}")
    dayfirst = r.get("dayfirst", bool, False)
    if date_format is not None and dayfirst:
        raise r.fail("dayfirst", "give date_format or dayfirst = true, not both "
                                 "(date_format already says where the day is)")
    na = r.get("na_values", list, [], what="a list of strings")
    if not all(isinstance(v, str) for v in na):
        raise r.fail("na_values", f"expected a list of strings (tokens that mean 'no value'), got {na!r}")
    return dict(delimiter=delim, decimal=dec, thousands=th, date_format=date_format,
                dayfirst=dayfirst, na_values=tuple(na))


def _nightly(r: _Reader, base: Path) -> NightlySettings | None:
    if not r.table:
        return None
    d = NightlySettings(Path("."), Path("."), Path("."), Path("."))
    r.check_keys({"store", "outbox", "workdir", "log", "schedule", "timezone", "budget",
                  "deadline_minutes", "gate_margin", "manual_approval", "misfire_grace_s",
                  "warm_best", "max_drift_m_per_day"})

    def path(k: str, default: str) -> Path:
        return (base / r.get(k, str, default, what="a path, relative to this file")).resolve()

    store = path("store", "runs/store.sqlite")
    sched = r.get("schedule", str, d.schedule, what='a crontab line such as "0 2 * * *"')
    if len(sched.split()) != 5:
        raise r.fail("schedule", f'expected a crontab line with 5 fields ("0 2 * * *"), got {sched!r}')
    tz = _timezone(r, d.timezone)
    return NightlySettings(
        store=store, outbox=path("outbox", "runs/outbox"), workdir=path("workdir", "runs/work"),
        log=path("log", "runs/nightly.log"), schedule=sched, timezone=tz,
        budget=r.integer("budget", d.budget, lo=0, hi=MAX_EVALUATIONS),
        deadline_minutes=r.number("deadline_minutes", d.deadline_minutes, lo=0.0, strict_lo=True),
        gate_margin=r.number("gate_margin", d.gate_margin, lo=0.0, hi=1.0),
        manual_approval=r.get("manual_approval", bool, d.manual_approval),
        misfire_grace_s=r.integer("misfire_grace_s", d.misfire_grace_s, lo=1),
        warm_best=r.integer("warm_best", d.warm_best, lo=0),
        max_drift_m_per_day=r.number("max_drift_m_per_day", d.max_drift_m_per_day, lo=0.0))


def _execution(r: _Reader) -> ExecutionSettings:
    d = ExecutionSettings()
    r.check_keys({"executor", "workers", "scheduler", "batch"})
    sched = r.get("scheduler", str, None, what='a Dask scheduler address such as "tcp://host:8786"')
    if sched is not None and not sched.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise r.fail("scheduler", f'expected a Dask scheduler address such as "tcp://host:8786", got {sched!r}')
    return ExecutionSettings(executor=r.choice("executor", ("serial", "processes", "dask"), d.executor),
                             workers=r.integer("workers", d.workers, lo=0), scheduler=sched,
                             batch=r.integer("batch", d.batch, lo=0))


def _check_sections(path: Path, data: dict[str, Any]) -> None:
    """Top-level tables: an unknown one is named, with the nearest valid name."""
    def shown(k: str, v: Any = None) -> str:
        if k == "pumps" or (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
            return f"[[{k}]]"
        return f"[{k}]" if (v is None or isinstance(v, dict)) else f"`{k}`"
    for k, v in data.items():
        if k not in SECTIONS:
            what = "table" if shown(k, v).startswith("[") else "top-level key"
            raise ConfigError(path, "-", f"unknown {what} {shown(k, v)}; "
                                         f"{did_you_mean(k, SECTIONS, shown)}")


SECTIONS = {"site", "tariff", "feasibility", "pumps", "optimizer", "export", "demand", "nightly",
            "execution", "storage", "simulation"}


def load_config(path: str | Path) -> SiteConfig:
    """Read and validate a site TOML file.

    Parameters
    ----------
    path : the site configuration file.

    Raises
    ------
    ConfigError
        on any mistake, naming the file and the key.
    """
    path = Path(path)
    if (why := path_problem(path)) not in (None, "not found"):  # a folder, a loop, no permission
        raise ConfigError(path, "-", f"the site config {why}")
    try:
        raw_bytes = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(path, "-", "file not found") from None
    except OSError as exc:
        raise ConfigError(path, "-", f"cannot read: {exc.strerror}") from None
    if raw_bytes[:2] in (b"\xff\xfe", b"\xfe\xff") or (len(raw_bytes) > 1 and b"\x00" in raw_bytes[:200]):
        raise ConfigError(path, "-", "the file is UTF-16 text (as some Windows editors save "
                                     "it); TOML is UTF-8: save it as UTF-8")
    try:
        text = raw_bytes.decode("utf-8-sig")  # a BOM, as Notepad writes it, is not TOML's
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "-", f"not UTF-8 text (byte {exc.start}: {raw_bytes[exc.start:exc.start + 1]!r}); "
                                     "TOML is UTF-8: save the file as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "-", f"not valid TOML: {exc}") from None
    root = _Reader(path, data, "")
    _check_sections(path, data)
    if (bad := _nonfinite(data)) is not None:  # nan and inf pass every range check
        raise ConfigError(path, bad[0], f"expected a finite number, got {bad[1]!r}")
    if "site" not in data:
        raise ConfigError(path, "site", "missing table; expected [site] with name and network "
                                        "(the INP file, relative to this file)")
    site = root.sub("site", required=True)
    site.check_keys({"name", "network", "currency"})
    name = site.get("name", str)
    net_rel = site.get("network", str, what="a path to the INP file, relative to this file")
    network = _readable(site, "network", path.parent / net_rel, "INP file")
    currency = site.get("currency", str, "EUR")
    tariff = _tariff(root.sub("tariff", required=True))
    feas = _feasibility(root.sub("feasibility"))
    raw_pumps = root.get("pumps", list, what="a list of [[pumps]] tables")
    if not raw_pumps:
        raise root.fail("pumps", "expected at least one [[pumps]] table")
    pumps = []
    for i, p in enumerate(raw_pumps):
        if not isinstance(p, dict):
            raise root.fail(f"pumps[{i}]", "expected a [[pumps]] table")
        pumps.append(_pump(_Reader(path, p, f"pumps[{i}]")))
    ids = [p.pump for p in pumps]
    if len(set(ids)) != len(ids):
        raise root.fail("pumps", f"each pump may be listed once, got {ids}")
    for i, p in enumerate(pumps):
        for b in p.bypass:  # its rules would open and close the same link
            if b in ids:
                raise root.fail(f"pumps[{i}].bypass",
                                f"{b!r} is {'the pump itself' if b == p.pump else 'a controlled pump'}; "
                                "expected the links (pipes, valves) that the pump's rules switch "
                                "the other way, such as a bypass pipe")
    opt = _optimizer(root.sub("optimizer"))
    ex = root.sub("export")
    ex.check_keys({"unit", "scada_pressure_unit"})
    if "unit" in ex.table and "scada_pressure_unit" in ex.table:
        raise ex.fail("scada_pressure_unit", "give one of unit and scada_pressure_unit (its older "
                      "name), not both")
    key = "unit" if "unit" in ex.table or "scada_pressure_unit" not in ex.table else "scada_pressure_unit"
    export = ExportSettings(ex.choice(key, PRESSURE_UNITS, None) if key in ex.table else None)
    demand = _demand(root.sub("demand"), path.parent)
    nightly = _nightly(root.sub("nightly"), path.parent)
    execution = _execution(root.sub("execution"))
    storage = _storage(root.sub("storage"))
    sim = root.sub("simulation")
    sim.check_keys({"pressure_step_s"})
    simulation = SimulationSettings(sim.integer("pressure_step_s", 300, lo=0))
    digest = hashlib.sha256(raw_bytes + network.read_bytes()).hexdigest()[:16]
    return SiteConfig(path.resolve(), name, network, currency, tariff, feas, tuple(pumps),
                      opt, export, digest, demand, nightly, execution, storage, simulation)
