"""``[storage]``: how the water the tanks end the day short of their start is priced."""

from __future__ import annotations

from wdn_control.model.config.keys import Key, keyed
from wdn_control.model.config.reader import TableReader
from wdn_control.model.config.records import StorageSettings, TankStorage

STORAGE_KEYS = keyed(
    Key("value", "true or false", "Compare costs storage-fair: energy plus the value of the "
        "water the tanks end short of their start.", True),
    Key("price_per_kwh", "number", "Price at which missing water is valued.", None,
        "currency/kWh", 0.0, none="the tariff's lowest"),
    Key("tanks", "table", "Per-tank pricing, `[storage.tanks.ID]` (below).", None,
        none="every tank priced from its filling pumps"),
)
STORAGE_TANK_KEYS = keyed(
    Key("pumps", "list", "The pumps that fill the tank (their kWh per m³ under today's "
        "control prices its water).", None, none="found from the network"),
    Key("value_per_m3", "number", "A fixed price of a stored m³ instead.", None,
        "currency/m³", 0.0, none="from the filling pumps"),
)


def read_storage(r: TableReader) -> StorageSettings:
    """The ``[storage]`` table and its ``tanks.ID`` sub-tables."""
    r.check_keys()
    tanks = []
    for tid, t in r.per_tank(STORAGE_TANK_KEYS):
        pumps = t.get("pumps", list, what="a list of pump ids")
        if pumps is not None and (not pumps or not all(isinstance(x, str) for x in pumps)):
            raise t.fail("pumps", f"expected a non-empty list of pump ids (strings), got {pumps!r}")
        tanks.append(TankStorage(tid, tuple(pumps) if pumps is not None else None,
                                 t.number("value_per_m3")))
    return StorageSettings(r.get("value", bool), r.number("price_per_kwh"), tuple(tanks))
