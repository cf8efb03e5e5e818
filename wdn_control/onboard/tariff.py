"""The site's tariff for ``init``: the INP's own ``[ENERGY]`` prices where it holds them, else
an example two-level tariff.

EPANET prices a pump's energy at its own ``PRICE`` and ``PATTERN`` (``[ENERGY] PUMP id
...``) or else at ``GLOBAL PRICE`` times ``GLOBAL PATTERN``; the pattern period in force at
simulation time ``t`` is ``(t + pattern start) // pattern step``, cyclically. A site has one
tariff in clock time, so the INP's prices are taken when they are one daily tariff for
every pump: the same price and pattern for all of them, a pattern that repeats each day,
and edges on whole minutes. Otherwise the example tariff, with the reason.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from wdn_control.model.network import NetworkInfo
from wdn_control.model.tariff import DAY_S, PriceBlock, Tariff

J_PER_KWH = 3.6e6  # WNTR keeps [ENERGY] prices per joule


def example_tariff(info: NetworkInfo) -> Tariff:
    """An example two-level tariff on block edges the pattern step can represent."""
    start = info.pattern_zero_clock_s
    for a, b in ((7, 23), (6, 22), (8, 20), (6, 18), (0, 12)):
        t = Tariff((PriceBlock(0, a * 3600, 0.10), PriceBlock(a * 3600, b * 3600, 0.20),
                    PriceBlock(b * 3600, DAY_S, 0.10))) if a else Tariff(
            (PriceBlock(0, b * 3600, 0.10), PriceBlock(b * 3600, DAY_S, 0.20)))
        if t.representable(info.pattern_step_s, start):
            return t
    return Tariff((PriceBlock(0, DAY_S, 0.15),))


def daily_blocks(price: float, multipliers: Sequence[float], step_s: int,
                 start_clock_s: int) -> tuple[PriceBlock, ...] | None:
    """Clock-time blocks of ``price`` x a price pattern, or None where the pattern is not
    one day repeated (or its edges fall off whole minutes).

    Parameters
    ----------
    price : currency/kWh.
    multipliers : the price pattern (one value: a flat price).
    step_s : the pattern time step, s.
    start_clock_s : the clock time at which pattern period 0 starts (start clock time less
        the pattern start), s.
    """
    m = np.asarray(multipliers, float) if len(multipliers) else np.ones(1)
    if m.size == 1:
        return (PriceBlock(0, DAY_S, float(price * m[0])),)
    if step_s <= 0 or DAY_S % step_s or start_clock_s % 60 or step_s % 60:
        return None
    n = DAY_S // step_s  # periods a day
    if (m.size * step_s) % DAY_S and DAY_S % (m.size * step_s):
        return None  # neither a day repeated nor a whole divisor of one
    per_day = np.resize(m, max(n, m.size))  # one or more days, or the pattern tiled to a day
    days = per_day.reshape(-1, n)
    if not np.all(days == days[0]):
        return None  # the days differ (a weekly price)
    edges = [((start_clock_s + k * step_s) % DAY_S, float(price * days[0][k])) for k in range(n)]
    edges.sort()
    if edges[0][0]:  # the block across midnight: its price from 00:00 too
        edges.insert(0, (0, edges[-1][1]))
    blocks: list[PriceBlock] = []
    for (a, p), (b, _) in zip(edges, edges[1:] + [(DAY_S, 0.0)]):
        if blocks and blocks[-1].price == p:
            blocks[-1] = PriceBlock(blocks[-1].start_s, b, p)
        elif b > a:
            blocks.append(PriceBlock(a, b, p))
    return tuple(blocks)


def inp_tariff(wn, info: NetworkInfo) -> tuple[Tariff | None, str]:
    """The INP's ``[ENERGY]`` prices as the site's tariff (currency/kWh, the INP's demand
    charge per kW), and why; None, and why not, where the INP prices no energy or not
    one daily tariff for every pump.

    Parameters
    ----------
    wn : the network's WNTR model.
    info : its description (pattern step and start, start clock time).
    """
    e = wn.options.energy
    pumps = [wn.get_link(p) for p in wn.pump_name_list]
    priced = {(p.energy_price if p.energy_price is not None else (e.global_price or 0.0),
               p.energy_pattern if p.energy_pattern is not None else e.global_pattern)
              for p in pumps}
    charge = float(e.demand_charge or 0.0)
    if not priced or (all(price == 0 for price, _ in priced) and not charge):
        return None, "the INP prices no energy ([ENERGY] GLOBAL PRICE 0)"
    if len(priced) > 1:
        return None, ("the INP prices its pumps differently ([ENERGY] PUMP ... PRICE/PATTERN): "
                      "a site has one tariff")
    (price, pattern), = priced
    mult: Sequence[float] = ()
    if pattern is not None:
        if pattern not in wn.pattern_name_list:
            return None, f"the INP's price pattern {pattern} is not in [PATTERNS]"
        mult = list(wn.get_pattern(pattern).multipliers)
    kwh = float(price) * J_PER_KWH
    blocks = daily_blocks(kwh, mult, info.pattern_step_s, info.pattern_zero_clock_s)
    if blocks is None:
        return None, (f"the INP's price pattern {pattern} is not one day repeated on whole "
                      "minutes: a site's tariff is one day")
    if not all(np.isfinite(b.price) and b.price >= 0 for b in blocks) or not np.isfinite(charge) \
            or charge < 0:
        return None, "the INP's [ENERGY] prices are negative or not numbers"
    what = (f"GLOBAL PRICE {kwh:g}" if pattern is None else f"price {kwh:g} x pattern {pattern}")
    return Tariff(blocks, charge), f"the INP's own [ENERGY] prices ({what}, currency/kWh)"
