"""What the report derives from a run's record: the decision, the saving as a range, energy
and cost per tariff period, kWh per m³, CO₂, and the colours it may draw with.

Everything here is arithmetic on ``run.json`` (a :class:`RunRecord`); nothing is simulated.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from wdn_control.records.run import ResultRecord, RunRecord
from wdn_control.simulation.multiday import MAX_DRIFT_M_PER_DAY, drift_refusal

DAY_S = 86_400

# Okabe & Ito's colour-blind-safe palette, limited to the colours with a contrast of at
# least 3:1 against white (WCAG 2 non-text contrast): its orange, sky blue and yellow fall
# below it (2.0-1.2:1) and are not used for lines.
PALETTE = {"black": "#000000", "blue": "#0072B2", "vermillion": "#D55E00",
           "green": "#009E73", "purple": "#CC79A7"}
CURRENT = PALETTE["vermillion"]  # today's (or the deployed) control
OPTIMISED = PALETTE["blue"]  # the learned rules
ON_LINE = PALETTE["green"]
OFF_LINE = PALETTE["black"]
TANK_COLOURS = (PALETTE["blue"], PALETTE["vermillion"], PALETTE["green"], PALETTE["black"],
                PALETTE["purple"])


def contrast_ratio(fg: str, bg: str = "#ffffff") -> float:
    """WCAG 2 contrast ratio of two ``#rrggbb`` colours (1 to 21)."""
    def lum(c: str) -> float:
        rgb = [int(c[i:i + 2], 16) / 255 for i in (1, 3, 5)]
        lin = [v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4 for v in rgb]
        return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]
    a, b = sorted((lum(fg), lum(bg)), reverse=True)
    return (a + 0.05) / (b + 0.05)


# -- the decision ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Decision:
    """The report's first line: deploy or hold, why, from when, how to go back."""

    deploy: bool
    why: str
    valid_from: str
    rollback: str

    @property
    def word(self) -> str:
        return "DEPLOY" if self.deploy else "HOLD"


def decision(run: RunRecord) -> Decision:
    """Deploy when the safety gate passed (a nightly run) or, for a run without a gate, when
    the best rules are safe on every scenario, cheaper than the baseline, and pass the
    multi-day check with the site's drift limit (``run.limits``, else the gate's default)."""
    base, best, gate = run.baseline, run.best, run.gate
    cfg = run.config_path.rsplit("/", 1)[-1] or "site.toml"
    if gate is not None:
        ok = gate.passed
        why = gate.reason
    elif best is None:
        ok, why = False, "no candidate was safe on every demand scenario"
    elif base.cost is not None and best.cost is not None and best.cost >= base.cost:
        ok, why = False, "the best safe candidate is not cheaper than the " + base.label
    elif (refusal := drift_refusal(run.multiday, (run.limits or {}).get("max_drift_m_per_day", MAX_DRIFT_M_PER_DAY),
                                   currency=run.currency, check_cost=base.feasible)) is not None:
        ok, why = False, refusal
    else:
        ok = best is not None and best.feasible
        why = (f"safe on all {len(best.per_scenario)} demand scenarios and cheaper than the "
               f"{base.label}" if ok else "the best candidate is not safe on every scenario")
        if ok and run.multiday:
            why += f", also over {run.multiday.get('days')} consecutive days with the tanks carried over"
    if ok and gate is not None:  # a nightly run: the site has [nightly], rollback runs
        back = (f"to go back, run `wdn-control rollback --config {cfg}` (the previous rules "
                "are re-published as latest) or load the previous scada.csv")
    elif ok:  # a run of `optimize`: nothing was deployed by the tool, so nothing to roll back
        back = ("to go back, load the control that was in force before these rules (the "
                "previous scada.csv, or the network's own controls)")
    else:
        back = f"nothing changes: the {base.label} stay in force"
    return Decision(ok, why, run.valid_from, back)


# -- the saving as a range over the scenarios -----------------------------------------------
@dataclass(frozen=True)
class SavingRange:
    """Saving per day on each scenario and its weighted mean, currency per day, with the
    yearly figures (365 days) of the mean, the lowest and the highest day."""

    per_scenario: tuple[float, ...]
    weights: tuple[float, ...]
    mean_day: float
    low_day: float
    high_day: float

    @property
    def per_year(self) -> float:
        return 365.0 * self.mean_day

    @property
    def low_year(self) -> float:
        return 365.0 * self.low_day

    @property
    def high_year(self) -> float:
        return 365.0 * self.high_day


def saving_range(base: ResultRecord, best: ResultRecord) -> SavingRange | None:
    """The saving of ``best`` against ``base`` on every scenario both completed."""
    pairs = [(float(b["cost"]) - float(o["cost"]), float(b["weight"]))
             for b, o in zip(base.per_scenario, best.per_scenario)
             if b.get("cost") is not None and o.get("cost") is not None]
    if not pairs:
        return None
    s, w = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    mean = float(np.sum(s * w) / np.sum(w)) if np.sum(w) > 0 else float(np.mean(s))
    return SavingRange(tuple(s.tolist()), tuple(w.tolist()), mean, float(s.min()), float(s.max()))


# -- energy and cost per tariff period ------------------------------------------------------
def _secs(hhmm: str) -> int:
    h, m = hhmm.split(":")
    return int(h) * 3600 + int(m) * 60


@dataclass(frozen=True)
class Period:
    """A tariff period: the blocks at one price (e.g. night 00:00-07:00 and 23:00-24:00)."""

    price: float
    spans: tuple[tuple[int, int], ...]  # clock seconds [start, end)

    @property
    def label(self) -> str:
        return ", ".join(f"{s // 3600:02d}:{s % 3600 // 60:02d}–{e // 3600:02d}:{e % 3600 // 60:02d}"
                         for s, e in self.spans)


def periods(tariff: Mapping[str, Any]) -> tuple[Period, ...]:
    """The tariff's periods, one per distinct price, cheapest first."""
    by_price: dict[float, list[tuple[int, int]]] = {}
    for b in tariff.get("blocks") or ():
        by_price.setdefault(float(b["price"]), []).append((_secs(b["start"]), _secs(b["end"])))
    return tuple(Period(p, tuple(sorted(sp))) for p, sp in sorted(by_price.items()))


@dataclass(frozen=True)
class PeriodUse:
    """Energy (kWh) and energy cost (currency) of a day's pumping in one tariff period."""

    period: Period
    kwh: float
    cost: float


def period_breakdown(trace: Mapping[str, Any], tariff: Mapping[str, Any]) -> tuple[PeriodUse, ...]:
    """Energy and cost of a day's trace per tariff period.

    The trace holds each pump's power (kW) after every hydraulic solution; it is held
    until the next one, as the simulator (and EPANET's energy report) counts it. A step
    that crosses a block edge is split at it.

    Parameters
    ----------
    trace : ``times_s`` (s from the simulation's start) and ``pump_kw`` {pump: kW}; a
        trace of several days gives their mean day.
    tariff : the record's tariff (``blocks``, ``start_clock_s``).
    """
    ps = periods(tariff)
    t = np.asarray(trace["times_s"], float)
    kw = (np.sum([np.asarray(v, float) for v in trace["pump_kw"].values()], axis=0)
          if trace["pump_kw"] else np.zeros_like(t))
    start = float(tariff.get("start_clock_s", 0))
    kwh = np.zeros(len(ps))
    if t.size > 1:
        # every step cut at the block edges it crosses (vectorised: a 10-s step gives
        # 8,640 steps a day), then each piece priced by the period at its middle
        edges = np.array(sorted({e for p in ps for sp in p.spans for e in sp}), float)
        first, last = np.floor((start + t[0]) / DAY_S), np.ceil((start + t[-1]) / DAY_S)
        at = (np.arange(first, last + 1)[:, None] * DAY_S + edges[None, :]).ravel() - start
        cuts = np.unique(np.concatenate([t, at[(at > t[0]) & (at < t[-1])]]))
        lo, hi = cuts[:-1], cuts[1:]
        step = np.searchsorted(t, lo, side="right") - 1
        clock = (start + (lo + hi) / 2) % DAY_S
        which = np.full(lo.size, -1)
        for i, p in enumerate(ps):
            for a, b in p.spans:
                which[(which < 0) & (clock >= a) & (clock < b)] = i
        if (which < 0).any():
            raise ValueError(f"the tariff's blocks leave {clock[which < 0][0]:.0f} s of the day unpriced")
        np.add.at(kwh, which, kw[step] * (hi - lo) / 3600.0)
    days = max(1, int(np.ceil(t[-1] / DAY_S))) if t.size else 1
    kwh /= days
    return tuple(PeriodUse(p, float(e), float(e * p.price)) for p, e in zip(ps, kwh))


# -- energy intensity and CO₂ ---------------------------------------------------------------
@dataclass(frozen=True)
class SavingSplit:
    """A day's energy-cost saving split in two (currency): ``energy`` from pumping fewer
    kWh, priced at the baseline's mean price per kWh, and ``timing`` the rest, from when
    the pumps run (negative: the new rules pump in dearer hours)."""

    saving: float
    energy: float
    timing: float
    kwh_before: float
    kwh_after: float


def saving_split(before: Sequence[PeriodUse], after: Sequence[PeriodUse]) -> SavingSplit | None:
    """Where a day's energy-cost saving comes from (None without any pumping before)."""
    kb, ka = sum(u.kwh for u in before), sum(u.kwh for u in after)
    cb, ca = sum(u.cost for u in before), sum(u.cost for u in after)
    if kb <= 0:
        return None
    energy = (kb - ka) * cb / kb
    return SavingSplit(cb - ca, energy, (cb - ca) - energy, kb, ka)


def weighted(values: Sequence[float | None], weights: Sequence[float]) -> float | None:
    """Weighted mean of the values that are known (None when none is)."""
    pairs = [(v, w) for v, w in zip(values, weights) if v is not None]
    if not pairs:
        return None
    sw = sum(w for _, w in pairs)
    return sum(v * w for v, w in pairs) / sw if sw else float(np.mean([v for v, _ in pairs]))


@dataclass(frozen=True)
class TankStorage:
    """One tank's stored water over the day, weighted over the scenarios: the volume it
    ends above its start (m³), the price of a m³ (currency/m³) and the signed value
    (currency; > 0 adds to the cost)."""

    tank: str
    volume_change_m3: float | None
    value_per_m3: float | None
    value: float | None
    pumps: tuple[str, ...]
    how: str


def storage_by_tank(result: ResultRecord) -> tuple[TankStorage, ...]:
    """Per tank, the weighted mean of the scenarios' ``storage`` entries of ``run.json``."""
    ws = [float(s["weight"]) for s in result.per_scenario]
    tanks: dict[str, list[tuple[Mapping[str, Any], float]]] = {}
    for s, w in zip(result.per_scenario, ws):
        for t in s.get("storage") or ():
            tanks.setdefault(t["tank"], []).append((t, w))
    out = []
    for tank, rows in tanks.items():
        w = [x[1] for x in rows]
        first = rows[0][0]
        out.append(TankStorage(tank, weighted([r["volume_change_m3"] for r, _ in rows], w),
                               weighted([r["value_per_m3"] for r, _ in rows], w),
                               weighted([r["value"] for r, _ in rows], w),
                               tuple(first.get("pumps") or ()), str(first.get("how", ""))))
    return tuple(out)


def kwh_per_m3(run: RunRecord, result: ResultRecord) -> float | None:
    """Pump energy per m³ delivered, weighted over the scenarios (kWh/m³)."""
    vals, ws = [], []
    for s in result.per_scenario:
        v = run.delivered_m3.get(s["name"])
        if v and s.get("energy_kwh") is not None:
            vals.append(float(s["energy_kwh"]) / v)
            ws.append(float(s["weight"]))
    return weighted(vals, ws)


def co2_avoided_kg(run: RunRecord) -> float | None:
    """CO₂ avoided per day, kg (weighted energy saving × the grid's factor), or None
    without a configured factor."""
    f = run.tariff.get("co2_kg_per_kwh")
    if f is None or run.best is None or run.baseline.energy_kwh is None or run.best.energy_kwh is None:
        return None
    return (float(run.baseline.energy_kwh) - float(run.best.energy_kwh)) * float(f)


# -- the worst case of the limits -----------------------------------------------------------
@dataclass(frozen=True)
class Tightest:
    """The closest each limit came, over every scenario, for one result."""

    pressure_m: float | None
    pressure_where: str
    tank_end_m: float | None  # the lowest end - start over tanks and scenarios
    tank_end_where: str
    tank_margin_m: float | None  # the lowest (lowest level - minimum level)
    tank_margin_where: str
    starts: int | None
    starts_where: str


def tightest(result: ResultRecord) -> Tightest:
    """The worst case over every scenario of each quantity the limits bound."""
    p = e = m = None
    pw = ew = mw = sw = "-"
    st = None
    for s in result.per_scenario:
        mp = s.get("min_pressure") or {}
        if mp.get("value_m") is not None and (p is None or mp["value_m"] < p):
            p, pw = mp["value_m"], f"junction {mp.get('node')} at {mp.get('time')}, {s['name']}"
        for t in s.get("tanks") or ():
            d = t["end_m"] - t["start_m"]
            if e is None or d < e:
                e, ew = d, f"tank {t['tank']}, {s['name']}"
            g = t["min_m"] - t["min_limit_m"]
            if m is None or g < m:
                m, mw = g, f"tank {t['tank']}, {s['name']}"
        for q in s.get("pumps") or ():
            if st is None or q["starts"] > st:
                st, sw = q["starts"], f"pump {q['pump']}, {s['name']}"
    return Tightest(p, pw, e, ew, m, mw, st, sw)


__all__ = ["PALETTE", "Decision", "decision", "SavingRange", "saving_range", "Period", "periods",
           "PeriodUse", "period_breakdown", "kwh_per_m3", "co2_avoided_kg", "contrast_ratio",
           "Tightest", "tightest", "weighted",
           "TankStorage", "storage_by_tank"]
