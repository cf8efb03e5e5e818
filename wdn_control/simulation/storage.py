"""The storage-fair cost: a day's energy bill plus the value of the water it leaves
the tanks short of (or adds to) their start.

Rules that end the day with emptier tanks have not delivered the same service as rules
that refill them: tomorrow's pumps pay for the difference. Every cost the tool compares
is therefore

    cost = energy_cost + storage_value,
    storage_value = Σ_tanks (V_start − V_end) × value_per_m3,

signed: a tank that ends below its start adds to the cost, one that ends above it is a
credit. A tank's value per m³ is the kWh per m³ its filling pumps achieved under today's
control on the same demand day × the cheapest price they can run at (the water can be
pumped back in the cheapest hours), both stated in ``run.json``. One price per tank and
day serves today's control and every candidate alike, so the comparison is like for
like. Which pumps fill a tank is found from today's run (the pumps whose flow rises and
falls with the tank's inflow, :func:`filling_pumps`) unless the site names them
(``[storage.tanks.ID] pumps``) or fixes the value (``value_per_m3``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wdn_control.model.config import StorageSettings
from wdn_control.simulation.results import DayRun, Trace

CORRELATION_SHARE = 0.5  # a filler's correlation is at least this share of the best one's
MIN_CORRELATION = 0.1  # below it no pump is said to fill the tank: all pumps' mean is used


@dataclass(frozen=True)
class TankPrice:
    """What a m³ missing from one tank at the end of the day costs to pump back.

    ``kwh_per_m3`` is what ``pumps`` achieved together under today's control that day
    (energy over volume pumped; nan where the value is fixed), ``price_per_kwh`` the
    cheapest price (currency/kWh), ``value_per_m3`` their product (currency/m³); ``how``
    says where the pumps or the value came from.
    """

    tank: str
    pumps: tuple[str, ...]
    kwh_per_m3: float
    price_per_kwh: float
    value_per_m3: float
    how: str


@dataclass(frozen=True)
class StoragePrices:
    """The price of stored water of every tank on one demand day."""

    tanks: tuple[TankPrice, ...] = ()

    def changes(self, run: DayRun) -> tuple[tuple[str, float, float], ...]:
        """Per tank: (tank, V_end − V_start in m³, its signed value in currency)."""
        price = {t.tank: t.value_per_m3 for t in self.tanks}
        out = []
        for t in run.tanks:
            dv = t.end_volume_m3 - t.start_volume_m3
            out.append((t.tank, float(dv), float(-dv * price.get(t.tank, 0.0))))
        return tuple(out)

    def value(self, run: DayRun) -> float:
        """The storage value of a day (currency per day; > 0: the tanks end lower than
        they started, so the water is still to be paid for). A run of several days
        spreads its end-minus-start over its days, as its energy cost is. 0 for a
        failed run."""
        if not run.completed:
            return 0.0
        return float(sum(v for _, _, v in self.changes(run))) / run.days


NO_STORAGE = StoragePrices()


def filling_pumps(trace: Trace) -> dict[str, tuple[str, ...]]:
    """The pumps that fill each tank, from one day's time series.

    A pump fills a tank when its flow rises and falls with the tank's inflow: their
    correlation over the hydraulic steps (weighted by step length) is at least
    :data:`CORRELATION_SHARE` of the most correlated pump's, and above
    :data:`MIN_CORRELATION`. A tank no pump correlates with gets no entry.
    """
    if trace.pump_flow_m3s is None or trace.tank_volume_m3 is None:
        return {}
    t = trace.times_s.astype(float)
    dt = np.diff(t)
    ok = dt > 0
    if ok.sum() < 3:
        return {}
    w = dt[ok] / dt[ok].sum()
    inflow = np.diff(trace.tank_volume_m3, axis=0)[ok] / dt[ok][:, None]  # (steps, tanks) m³/s
    q = trace.pump_flow_m3s[:-1][ok]  # the flow held over each step

    def centred(a: np.ndarray) -> np.ndarray:
        return a - w @ a

    qi, fi = centred(q), centred(inflow)
    sq = np.sqrt(w @ (qi * qi))
    sf = np.sqrt(w @ (fi * fi))
    cov = (qi * w[:, None]).T @ fi  # (pumps, tanks)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sq, sf)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    out = {}
    for j, tank in enumerate(trace.tank_ids):
        c = corr[:, j]
        top = float(c.max()) if c.size else 0.0
        if top < MIN_CORRELATION:
            continue
        out[tank] = tuple(p for p, v in zip(trace.pump_ids, c) if v >= CORRELATION_SHARE * top)
    return out


def _kwh_per_m3(run: DayRun, pumps: tuple[str, ...]) -> float:
    st = [p for p in run.pumps if p.pump in pumps]
    vol = sum(p.volume_m3 for p in st)
    return float(sum(p.energy_kwh for p in st) / vol) if vol > 0 else float("nan")


def storage_prices(today: DayRun, settings: StorageSettings, cheapest_per_kwh: float) -> StoragePrices:
    """The price of each tank's stored water on one day, from today's control that day.

    Parameters
    ----------
    today : today's control on this demand day, with its trace (flows and volumes).
    settings : the site's ``[storage]``.
    cheapest_per_kwh : the tariff's lowest price (currency/kWh), used unless
        ``settings.price_per_kwh`` is set.
    """
    if not settings.value or not today.completed or not today.tanks:
        return NO_STORAGE
    price = settings.price_per_kwh if settings.price_per_kwh is not None else cheapest_per_kwh
    found = filling_pumps(today.trace) if today.trace is not None else {}
    everyone = tuple(p.pump for p in today.pumps)
    out = []
    for t in today.tanks:
        cfg = settings.tank(t.tank)
        if cfg.value_per_m3 is not None:
            out.append(TankPrice(t.tank, cfg.pumps or (), float("nan"), price, cfg.value_per_m3,
                                 "fixed by [storage.tanks] value_per_m3"))
            continue
        if cfg.pumps is not None:
            pumps, how = cfg.pumps, "named by [storage.tanks] pumps"
        elif t.tank in found:
            pumps, how = found[t.tank], "found: their flow follows the tank's inflow today"
        else:
            pumps, how = everyone, "no pump's flow follows the tank's inflow: all pumps' mean"
        e = _kwh_per_m3(today, pumps)
        if not np.isfinite(e):  # the named pumps did not run today
            e, how = _kwh_per_m3(today, everyone), how + " (they pumped nothing: all pumps' mean)"
        e = e if np.isfinite(e) else 0.0
        out.append(TankPrice(t.tank, pumps, e, price, e * price, how))
    return StoragePrices(tuple(out))


__all__ = ["TankPrice", "StoragePrices", "NO_STORAGE", "filling_pumps", "storage_prices"]
