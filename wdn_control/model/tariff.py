"""Time-of-use energy tariff: price per kWh by clock time, optional demand charge.

EPANET applies one price pattern to all pumps, indexed by the pattern time step. The
tariff is therefore expressed as a pattern on the network's pattern step; block edges
that do not fall on that step cannot be represented and are refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DAY_S = 86_400


@dataclass(frozen=True)
class PriceBlock:
    """A clock-time block ``[start_s, end_s)`` at ``price`` currency/kWh."""

    start_s: int
    end_s: int
    price: float


@dataclass(frozen=True)
class Tariff:
    """Energy tariff of a site.

    Attributes
    ----------
    blocks : price blocks covering 00:00-24:00 without gaps or overlaps.
    demand_charge : currency per kW of the day's peak total pump power.
    co2_kg_per_kwh : the grid's emission factor, kg CO2 per kWh (None: not configured).
    """

    blocks: tuple[PriceBlock, ...]
    demand_charge: float = 0.0
    co2_kg_per_kwh: float | None = None

    def price_at(self, clock_s: float) -> float:
        """Price (currency/kWh) in force at a clock time (s after midnight, wraps)."""
        c = clock_s % DAY_S
        for b in self.blocks:
            if b.start_s <= c < b.end_s:
                return b.price
        raise ValueError(f"tariff has no price at {c} s")  # prevented by validation

    def pattern(self, step_s: int, start_clock_s: int = 0) -> np.ndarray:
        """Prices as an EPANET pattern: one value per ``step_s`` over 24 h.

        Parameters
        ----------
        step_s : the network's pattern time step, s.
        start_clock_s : clock time of pattern period 0 (pattern start + start clock), s.
        """
        n = max(1, DAY_S // step_s)
        return np.array([self.price_at(start_clock_s + k * step_s) for k in range(n)])

    def representable(self, step_s: int, start_clock_s: int = 0) -> bool:
        """True when every block edge falls on a pattern period boundary (a flat tariff
        always is: its pattern is one price, whatever the step)."""
        if len({b.price for b in self.blocks}) == 1:
            return True
        if DAY_S % step_s:
            return False
        return all((b.start_s - start_clock_s) % step_s == 0 for b in self.blocks)

    @classmethod
    def hourly(cls, prices: list[float], demand_charge: float = 0.0) -> "Tariff":
        """A tariff from 24 hourly prices."""
        blocks = tuple(PriceBlock(h * 3600, (h + 1) * 3600, float(p)) for h, p in enumerate(prices))
        return cls(blocks, demand_charge)


def price_periods(tariff: "Tariff") -> tuple[tuple[str, int, int], ...]:
    """Control periods whose edges are the tariff's price changes: ``night``, the longest
    run (across midnight too) of the cheapest price, and ``day``, the rest; a flat tariff
    is one whole-day period, ``all``. Returns (name, start_s, end_s) triples, clock
    seconds, a window that ends before it starts running across midnight."""
    prices = {b.price for b in tariff.blocks}
    if len(prices) == 1:
        return (("all", 0, DAY_S),)
    cheap = min(prices)
    # the day as hour-free segments: the cheapest blocks merged, across midnight too
    segs = sorted((b.start_s, b.end_s) for b in tariff.blocks if b.price == cheap)
    runs: list[list[int]] = []
    for a, b in segs:
        if runs and runs[-1][1] == a:
            runs[-1][1] = b
        else:
            runs.append([a, b])
    if len(runs) > 1 and runs[0][0] == 0 and runs[-1][1] == DAY_S:  # one run across midnight
        first = runs.pop(0)
        runs[-1][1] = first[1] + DAY_S
    a, b = max(runs, key=lambda r: (r[1] - r[0], -r[0]))
    start, end = a % DAY_S, b % DAY_S
    return (("day", end, start), ("night", start, end))
