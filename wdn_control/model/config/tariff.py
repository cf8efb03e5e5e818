"""``[tariff]``: the energy prices, per kWh by clock time, and the demand charge."""

from __future__ import annotations

from wdn_control.model.config.keys import Key, keyed
from wdn_control.model.config.reader import TableReader
from wdn_control.model.tariff import DAY_S, PriceBlock, Tariff

# above any tariff in any currency, below what EPANET's energy report can hold (a price
# of 1e308 overflows it: error 252)
MAX_PRICE = 1e6

TARIFF_KEYS = keyed(
    Key("hourly", "list", "24 prices, one per clock hour from 00:00; give this or `blocks`.",
        None, "currency/kWh", 0.0, MAX_PRICE, none="`blocks` gives the prices"),
    Key("blocks", "list", "Price blocks `{start, end, price}` that tile 00:00–24:00; give "
        "this or `hourly`.", None, none="`hourly` gives the prices"),
    Key("demand_charge", "number", "Price of the day's peak pump power.", 0.0, "currency/kW",
        0.0, MAX_PRICE),
    Key("co2_kg_per_kwh", "number", "Grid emission factor, for the report's CO₂ figures.",
        None, "kg/kWh", 0.0, none="no CO₂ figures"),
)
BLOCK_KEYS = keyed(
    Key("start", 'clock time "HH:MM"', "Start of the block, local clock time."),
    Key("end", 'clock time "HH:MM"', "End of the block (24:00 allowed); after `start`: split "
        "a block across midnight into two."),
    Key("price", "number", "Energy price in the block.", unit="currency/kWh", lo=0.0,
        hi=MAX_PRICE),
)


def read_tariff(r: TableReader) -> Tariff:
    """The ``[tariff]`` table, checked: prices cover the day exactly once."""
    r.check_keys()
    dc = r.number("demand_charge")
    co2 = r.number("co2_kg_per_kwh")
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
        br = r.item("blocks", i, b, BLOCK_KEYS)
        br.check_keys()
        s, e = br.clock("start"), br.clock("end", allow_24=True)
        if e <= s:
            raise br.fail("end", f"expected an end after start ({b['start']}); "
                                 "split a block across midnight into two")
        blocks.append(PriceBlock(s, e, br.number("price")))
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
