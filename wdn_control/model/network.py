"""The network layer: read an INP with WNTR, describe it, and check a site config against it.

WNTR is the model and the INP reader/writer; EPANET 2.3 is asked first whether the file
is valid, because its messages name the offending line.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from wdn_control import epanet
from wdn_control.errors import ConfigError, NetworkError
from wdn_control.fileio import path_problem
from wdn_control.model.config import PumpControl, SiteConfig
from wdn_control.model.inpcompat import inp_text, non_finite, read_network
from wdn_control.model.tariff import DAY_S
from wdn_control.model.units import US_FLOW_UNITS

if TYPE_CHECKING:  # WNTR is imported where a model is read: a pool worker never reads one
    import wntr

US_UNITS = {"CFS", "GPM", "MGD", "IMGD", "AFD"}


@dataclass(frozen=True)
class PumpInfo:
    """A pump of the network."""

    id: str
    suction: str
    discharge: str
    initial_status: str
    speed_pattern: str | None = None  # the INP's speed pattern of the pump, if any
    run_speed: float = 1.0  # the speed setting threshold control runs it at (speed_range())
    speed_min: float = 1.0  # the speed pattern's lowest value (run_speed without one)

    @property
    def run_speed_constant(self) -> bool:
        """Whether the speed pattern (if any) holds one speed all day."""
        return self.speed_min == self.run_speed


def speed_range(wn: wntr.network.WaterNetworkModel, pid: str) -> tuple[float, float]:
    """The speed setting a pump runs at when threshold control switches it ON (its run
    speed), and its speed pattern's lowest value.

    EPANET sets a pump with a speed pattern to the pattern's value at every hydraulic
    step, and so re-opens it after every rule that stopped it: threshold control drops
    the pattern and runs the pump at one speed, the pattern's own where it is constant,
    else its highest (never less capacity than the schedule gave). The pattern's values
    are the speed itself (the [PUMPS] SPEED is only where it starts). Without a pattern:
    1 and 1, what EPANET's OPEN gives, as today's controls do.
    """
    name = wn.get_link(pid).speed_pattern_name
    if not name:
        return 1.0, 1.0
    vals = [float(v) for v in wn.get_pattern(name).multipliers] or [1.0]
    return max(0.0, max(vals)), max(0.0, min(vals))


@dataclass(frozen=True)
class TankInfo:
    """A tank; levels in metres above its bottom."""

    id: str
    elevation_m: float
    init_level_m: float
    min_level_m: float
    max_level_m: float


@dataclass(frozen=True)
class ControlInfo:
    """One control or rule of the INP, as text, with the links it acts on."""

    name: str
    text: str
    targets: tuple[str, ...]
    kind: str  # "control" | "rule"


@dataclass(frozen=True)
class NetworkInfo:
    """What the tool needs to know of a network."""

    path: Path
    flow_units: str
    us_units: bool
    duration_s: int
    hydraulic_step_s: int
    pattern_step_s: int
    pattern_start_s: int
    start_clock_s: int
    pumps: tuple[PumpInfo, ...]
    tanks: tuple[TankInfo, ...]
    junctions: tuple[str, ...]
    links: tuple[str, ...]
    patterns: dict[str, float]  # pattern id -> mean multiplier
    demand_junctions: tuple[str, ...]
    controls: tuple[ControlInfo, ...]
    # per demand pattern a demand junction uses: how long it runs before it repeats (s)
    demand_pattern_s: dict[str, int] = field(default_factory=dict)
    rule_step_s: int = 0  # how often EPANET checks [RULES] (s; 0 unknown)

    @property
    def pattern_zero_clock_s(self) -> int:
        """Clock time (s after midnight) of pattern period 0: where a price pattern starts."""
        return (self.start_clock_s - self.pattern_start_s) % DAY_S

    @property
    def pressure_unit(self) -> str:
        return "psi" if self.us_units else "m"

    def pump(self, pump_id: str) -> PumpInfo:
        for p in self.pumps:
            if p.id == pump_id:
                return p
        raise KeyError(pump_id)


def _epanet_check(path: Path) -> None:
    """Open the file in EPANET 2.3; raise NetworkError with its messages and line numbers."""
    with tempfile.TemporaryDirectory(prefix="wdn-check-") as tmp:
        rpt = Path(tmp) / "check.rpt"
        try:
            proj = epanet.Project(path, report=rpt)
        except epanet.EpanetError as exc:
            text = rpt.read_text(errors="replace") if rpt.exists() else ""
            raise NetworkError(_describe_epanet_errors(path, text, exc)) from None
        try:
            if proj.count(epanet.NODECOUNT) == 0:
                raise NetworkError(f"{path}: no network found (no junctions, tanks or "
                                   "reservoirs): is this an EPANET INP file?")
            flow, pressure = proj.flow_units(), proj.pressure_units()
        finally:
            proj.close()
        if (why := _pressure_units_problem(path, flow, pressure)) is not None:
            raise NetworkError(why)


def _pressure_units_problem(path: Path, flow: str, pressure: str) -> str | None:
    """Why an INP whose ``[OPTIONS] PRESSURE`` is not its flow units' own is refused, or
    None. EPANET reads a junction's pressure, a PRV's or PSV's setting and a pressure
    control's value in that unit (kPa, bar, feet, or metres beside US flow units); the
    tool reads and writes pressures in psi beside US flow units and metres beside SI
    ones, as WNTR does, so on such a file every pressure it checked or exported would be
    off by the ratio of the two units."""
    own = "PSI" if flow in US_FLOW_UNITS else "METERS"
    if pressure == own:
        return None
    where, section = "", ""
    for n, line in enumerate(inp_text(path).splitlines(), 1):
        tok = line.split(";", 1)[0].split()
        if tok and tok[0].startswith("["):
            section = tok[0].split("]")[0].upper() + "]"
        elif section == "[OPTIONS]" and len(tok) >= 2 and tok[0].upper() == "PRESSURE":
            where = f"line {n}: {' '.join(tok)} in [OPTIONS]: "
    name = {"PSI": "psi", "KPA": "kPa", "METERS": "metres", "BAR": "bar", "FEET": "feet"}
    return (f"{path}: {where}EPANET reads this file's pressures in {name.get(pressure, pressure)}; "
            f"the tool reads and writes them in {name[own]}, the pressure unit of {flow} files, "
            f"so it expects PRESSURE {own} (or no PRESSURE line). Convert the file's pressure "
            "values (PRV and PSV settings, pressure controls and rules, pressure-driven "
            f"demand) to {name[own]} and write PRESSURE {own}")


def _describe_epanet_errors(path: Path, report: str, exc: epanet.EpanetError) -> str:
    lines = path.read_text(errors="replace").splitlines()
    msgs = []
    blocks = re.findall(r"(Error \d+:[^\n]*)\n((?:[ \t]+\S[^\n]*\n?)?)", report)
    for head, echo in blocks:
        if head.startswith("Error 200"):
            continue
        where = ""
        echo = echo.strip()
        if echo:
            want = echo.split(";")[0].split()
            for n, src in enumerate(lines, 1):
                if want and src.split(";")[0].split() == want:
                    where = f"line {n}: "
                    break
        msgs.append(f"{where}{head.rstrip(':')}" + (f" -> {echo}" if echo else ""))
    if not msgs:
        msgs.append(str(exc))
    shown = msgs[:5] + ([f"... and {len(msgs) - 5} more"] if len(msgs) > 5 else [])
    head = f"{path}: EPANET cannot read this INP file:\n  "
    raw = path.read_bytes()
    if raw and not raw.endswith(b"\n") and not raw.rstrip().upper().endswith(b"[END]"):
        section = next((ln.strip().split("]")[0] + "]" for ln in reversed(lines)
                        if ln.strip().startswith("[")), "no section")
        head = (f"{path}: the file ends early: its last line ({len(lines)}, in {section}) stops "
                "mid-line, with no line break and no [END]: was it cut off while being copied? "
                "EPANET then reports:\n  ")
    return head + "\n  ".join(shown)


def load_model(path: str | Path) -> wntr.network.WaterNetworkModel:
    """Read an INP file into a WNTR model.

    Raises
    ------
    NetworkError
        naming the file, and the line where EPANET tells it, when the file is missing,
        truncated or malformed.
    """
    path = Path(path)
    if (why := path_problem(path)) is not None:
        raise NetworkError(f"{path}: INP file {why}")
    if (bad := non_finite(path)) is not None:
        raise NetworkError(f"{path}: {bad}")
    _epanet_check(path)
    try:
        return read_network(path)
    except NetworkError:
        raise
    except Exception as exc:  # WNTR raises many types for one bad file
        why = (_pump_line_problem(path) or _tank_line_problem(path)
               or f"WNTR cannot read this INP file: {_wntr_cause(path, exc)}")
        raise NetworkError(f"{path}: {why}") from None


def _wntr_cause(path: Path, exc: BaseException) -> str:
    """What WNTR found, said with its line: WNTR's reader wraps the error it met (e.g.
    "(Error 213) invalid option value '0:00:00:00'") in a bare "Error 200"; the line is
    the first one, outside comments, that holds the value the error quotes."""
    inner = exc.__cause__ or exc.__context__
    what = str(inner) if inner is not None and str(inner) else str(exc)
    lines = inp_text(path).splitlines()
    for value in re.findall(r"'([^']+)'", what):
        if value == str(path) or len(value) > 200:
            continue
        section = ""
        for n, line in enumerate(lines, 1):
            s = line.strip()
            if s.startswith("["):
                section = s.split("]")[0].upper() + "]"
                continue
            if value in line.split(";", 1)[0].split():
                expected = ("; expected a time: decimal hours, H:MM or H:MM:SS, or a number and "
                            "SEC, MIN, HOURS or DAYS" if section == "[TIMES]" else "")
                return (f"line {n}: {what} in {section or 'no section'} -> "
                        f"{' '.join(s.split(';')[0].split())}{expected}")
    return what


def _section_lines(path: Path, section: str) -> Iterator[tuple[int, list[str]]]:
    """The INP's data lines of ``section`` (``[PUMPS]``): line number, tokens before any
    comment."""
    here = ""
    for n, line in enumerate(inp_text(path).splitlines(), 1):
        s = line.strip()
        if s.startswith("["):
            here = s.split("]")[0].upper() + "]"
        elif here == section and (tok := line.split(";", 1)[0].split()):
            yield n, tok


def _pump_line_problem(path: Path) -> str | None:
    """The first ``[PUMPS]`` line with neither a HEAD curve nor a POWER (which WNTR reports
    only as "Error 200"), said with its line."""
    for n, tok in _section_lines(path, "[PUMPS]"):
        if "HEAD" not in (up := [t.upper() for t in tok]) and "POWER" not in up:
            return (f"line {n}: [PUMPS] pump {tok[0]} has neither a HEAD curve nor a "
                    "POWER; expected `HEAD curve-id` or `POWER kW` after its two nodes")
    return None


def _tank_line_problem(path: Path) -> str | None:
    """The first ``[TANKS]`` line whose levels are out of order (minimum above maximum,
    or the initial level outside them), which WNTR reports with no line or tank."""
    for n, tok in _section_lines(path, "[TANKS]"):
        try:
            init, lo, hi = (float(t) for t in tok[2:5]) if len(tok) >= 5 else (0.0, 0.0, 0.0)
        except ValueError:
            continue
        if lo > hi:
            return (f"line {n}: [TANKS] tank {tok[0]}: minimum level {tok[3]} above its maximum "
                    f"{tok[4]}; expected minimum <= maximum")
        if not lo <= init <= hi:
            return (f"line {n}: [TANKS] tank {tok[0]}: initial level {tok[2]} outside its minimum "
                    f"{tok[3]} to maximum {tok[4]}; expected a level between them")
    return None


_FLOAT = re.compile(r"(?<![\w.])-?\d+\.\d{7,}(?:[eE][-+]?\d+)?(?![\w.])")


def tidy_numbers(text: str) -> str:
    """A control's text as WNTR prints it, with binary-float noise cut to 6 significant
    digits (``5.821680000000001`` -> ``5.82168``); ids and short numbers untouched."""
    return _FLOAT.sub(lambda m: f"{float(m.group(0)):.6g}", text)


def describe(wn: wntr.network.WaterNetworkModel, path: str | Path) -> NetworkInfo:
    """Summarise a loaded model (SI units)."""
    import wntr

    pumps = tuple(
        PumpInfo(p, wn.get_link(p).start_node_name, wn.get_link(p).end_node_name,
                 str(wn.get_link(p).initial_status), wn.get_link(p).speed_pattern_name or None,
                 *speed_range(wn, p))
        for p in wn.pump_name_list)
    tanks = tuple(
        TankInfo(t, wn.get_node(t).elevation, wn.get_node(t).init_level,
                 wn.get_node(t).min_level, wn.get_node(t).max_level)
        for t in wn.tank_name_list)
    demand = tuple(j for j in wn.junction_name_list
                   if any(d.base_value > 0 for d in wn.get_node(j).demand_timeseries_list))
    controls = []
    for name, ctl in wn.controls():
        targets = tuple(sorted({a.target()[0].name for a in control_actions(ctl)}))
        # a WNTR Control is a subclass of its Rule: the simple control is the narrower type
        kind = "control" if isinstance(ctl, wntr.network.controls.Control) else "rule"
        controls.append(ControlInfo(name, tidy_numbers(str(ctl)), targets, kind))
    t = wn.options.time
    return NetworkInfo(
        path=Path(path), flow_units=wn.options.hydraulic.inpfile_units.upper(),
        us_units=wn.options.hydraulic.inpfile_units.upper() in US_UNITS,
        duration_s=int(t.duration), hydraulic_step_s=int(t.hydraulic_timestep),
        pattern_step_s=int(t.pattern_timestep), pattern_start_s=int(t.pattern_start),
        start_clock_s=int(t.start_clocktime), rule_step_s=int(t.rule_timestep or 0),
        pumps=pumps, tanks=tanks,
        junctions=tuple(wn.junction_name_list), links=tuple(wn.link_name_list),
        patterns={p: _mean(wn.get_pattern(p).multipliers) for p in wn.pattern_name_list},
        demand_junctions=demand,
        controls=tuple(controls),
        demand_pattern_s={pid: len(wn.get_pattern(pid).multipliers) * int(t.pattern_timestep)
                          for pid in sorted({d.pattern_name for j in demand
                                             for d in wn.get_node(j).demand_timeseries_list
                                             if d.pattern_name})})


def _mean(values) -> float:
    # plain sum / n, not statistics.fmean: the last bit feeds every scenario's multipliers,
    # and a run's trajectory follows it
    return float(sum(values) / max(len(values), 1))


def control_actions(ctl: object) -> list:
    """The THEN and ELSE actions of a WNTR control or rule."""
    return list(getattr(ctl, "_then_actions", []) or []) + list(getattr(ctl, "_else_actions", []) or [])


def check_config(cfg: SiteConfig, info: NetworkInfo) -> SiteConfig:
    """Check the config's ids against the network and fill in default sensors.

    Returns
    -------
    SiteConfig
        the same config with every pump's ``sensor`` set.
    """
    from dataclasses import replace

    nodes = set(info.junctions)
    tanks = {t.id: t for t in info.tanks}
    pump_ids = {p.id for p in info.pumps}
    out: list[PumpControl] = []
    for i, pc in enumerate(cfg.pumps):
        if pc.pump not in pump_ids:
            what = (f"{pc.pump!r} is a link of the network, not a pump" if pc.pump in info.links else
                    f"{pc.pump!r} is a node of the network, not a pump" if pc.pump in nodes or pc.pump in tanks
                    else f"unknown pump {pc.pump!r} in {info.path.name}")
            raise ConfigError(cfg.path, f"pumps[{i}].id",
                              f"{what}; pumps are: {', '.join(sorted(pump_ids)) or 'none'}")
        sensor = pc.sensor or info.pump(pc.pump).discharge
        if sensor not in nodes and sensor not in tanks:
            raise ConfigError(cfg.path, f"pumps[{i}].sensor",
                              f"unknown junction {sensor!r} in {info.path.name}, and no tank "
                              "of that name; a sensor must be a junction (its pressure) or a "
                              "tank (its level)")
        if sensor in tanks:
            top = tanks[sensor].max_level_m
            for k, g in (("lower", pc.lower), ("upper", pc.upper)):
                if g.min_m > top + 1e-9:
                    raise ConfigError(cfg.path, f"pumps[{i}].{k}",
                                      f"grid starts at {g.min_m:g} m, above the top level of "
                                      f"tank {sensor} ({top:.3f} m): thresholds on a tank are "
                                      "its level, metres above its bottom")
        for b in pc.bypass:
            if b not in info.links:
                raise ConfigError(cfg.path, f"pumps[{i}].bypass",
                                  f"unknown link {b!r} in {info.path.name}")
        out.append(replace(pc, sensor=sensor, sensor_is_tank=sensor in tanks))
    sensor_of = {pc.pump: pc.sensor for pc in out}
    for i, pc in enumerate(out):
        if pc.lag_of is not None and sensor_of.get(pc.lag_of) != pc.sensor:
            raise ConfigError(cfg.path, f"pumps[{i}].lag_of",
                              f"pump {pc.pump!r} reads {pc.sensor!r} and its lead {pc.lag_of!r} "
                              f"reads {sensor_of.get(pc.lag_of)!r}; a lead/lag station's pumps "
                              "switch on one sensor: expected the same sensor")
    for t in cfg.feasibility.tanks:
        if t.tank not in tanks:
            raise ConfigError(cfg.path, f"feasibility.tanks.{t.tank}",
                              f"unknown tank {t.tank!r} in {info.path.name}; tanks are: "
                              f"{', '.join(sorted(tanks)) or 'none'}")
    pump_ids = {p.id for p in info.pumps}
    for t in cfg.storage.tanks:
        if t.tank not in tanks:
            raise ConfigError(cfg.path, f"storage.tanks.{t.tank}",
                              f"unknown tank {t.tank!r} in {info.path.name}; tanks are: "
                              f"{', '.join(sorted(tanks)) or 'none'}")
        for pid in t.pumps or ():
            if pid not in pump_ids:
                raise ConfigError(cfg.path, f"storage.tanks.{t.tank}.pumps",
                                  f"unknown pump {pid!r} in {info.path.name}; pumps are: "
                                  f"{', '.join(sorted(pump_ids))}")
    if cfg.demand is not None:
        for i, c in enumerate(cfg.demand.columns):
            for pid in c.patterns:
                if pid not in info.patterns:
                    raise ConfigError(cfg.path, f"demand.columns[{i}].patterns",
                                      f"unknown pattern {pid!r} in {info.path.name}; patterns "
                                      f"are: {', '.join(sorted(info.patterns))}")
    if not cfg.tariff.representable(info.pattern_step_s, info.pattern_zero_clock_s):
        raise ConfigError(cfg.path, "tariff",
                          f"price changes must fall on the network's pattern step "
                          f"({info.pattern_step_s} s) to be written as an EPANET price pattern")
    return replace(cfg, pumps=tuple(out))
