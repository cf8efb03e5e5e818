"""Pressure units at the edges (SCADA CSV, user input). Metres of water head inside.

psi uses WNTR's own factor (docs/design.md §5: a hand-typed factor drifts); bar is 10^5 Pa over
the weight of 1 m of water (rho = 1000 kg/m3, g = 9.80665 m/s2), as EPANET assumes.
"""

from __future__ import annotations

from wntr.epanet.util import FlowUnits, HydParam, to_si

_PSI_M = float(to_si(FlowUnits.GPM, 1.0, HydParam.Pressure))
_BAR_M = 1e5 / (1000.0 * 9.80665)
FACTORS_M = {"m": 1.0, "psi": _PSI_M, "bar": _BAR_M}
FT_M = 0.3048  # a foot, m: tank levels of US-unit sites
US_FLOW_UNITS = ("CFS", "GPM", "MGD", "IMGD", "AFD")


def inp_pressure_unit(flow_units: str) -> str:
    """The pressure unit EPANET reads an INP's pressures in: psi for US flow units, else m."""
    return "psi" if flow_units in US_FLOW_UNITS else "m"


def level_unit(pressure_unit: str) -> str:
    """The unit a site's tank levels are exported in beside ``pressure_unit``: feet beside
    psi (as a US-unit INP has them), metres otherwise."""
    return "ft" if pressure_unit == "psi" else "m"


def length_to_metres(value: float, unit: str) -> float:
    """A tank level in ``unit`` (m or ft) -> metres."""
    return float(value) * (FT_M if unit == "ft" else 1.0)


def length_from_metres(value_m: float, unit: str) -> float:
    """Metres -> a tank level in ``unit`` (m or ft)."""
    return float(value_m) / (FT_M if unit == "ft" else 1.0)


def to_metres(value: float, unit: str) -> float:
    """A pressure in ``unit`` (m, psi, bar) -> metres of head."""
    return float(value) * FACTORS_M[unit]


def from_metres(value_m: float, unit: str) -> float:
    """Metres of head -> ``unit`` (m, psi, bar)."""
    return float(value_m) / FACTORS_M[unit]
