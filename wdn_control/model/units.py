"""Units at the edges (SCADA CSV, user input, an INP's own units). SI inside: metres of
water head, m³/s, m³.

psi is EPANET's (a foot of water is 0.4333 psi); bar is 10^5 Pa over the weight of 1 m of
water (rho = 1000 kg/m3, g = 9.80665 m/s2), as EPANET assumes. The INP unit factors are
WNTR's own, to the last bit (``tests/test_units.py`` compares every one with
``wntr.epanet.util.to_si``), held here so that reading a config or a simulator's results
does not import WNTR.
"""

from __future__ import annotations

from dataclasses import dataclass

FT_M = 0.3048  # a foot, m: tank levels of US-unit sites
_PSI_M = FT_M / 0.4333  # EPANET's PSIperFT
_BAR_M = 1e5 / (1000.0 * 9.80665)
FACTORS_M = {"m": 1.0, "psi": _PSI_M, "bar": _BAR_M}
US_FLOW_UNITS = ("CFS", "GPM", "MGD", "IMGD", "AFD")


@dataclass(frozen=True)
class InpUnits:
    """An INP's units as SI factors: a value in the INP's unit times the factor is SI."""

    pressure_m: float  # the INP's pressure unit (psi or m) -> m of head
    length_m: float  # its length unit (ft or m) -> m
    flow_m3s: float  # its flow unit -> m³/s
    volume_m3: float  # its volume unit (ft³ or m³) -> m³


_FT3_M3 = 0.028316846592000004  # WNTR's ft³ (0.3048³ as it computes it)
_FLOW_M3S = {"CFS": 0.0283168466, "GPM": 6.30901964e-05, "MGD": 0.043812636388888895,
             "IMGD": 0.05261678240740741, "AFD": 0.014276410185185185, "LPS": 0.001,
             "LPM": 1.6666666666666667e-05, "MLD": 0.011574074074074073,
             "CMH": 0.0002777777777777778, "CMD": 1.1574074074074073e-05, "SI": 1.0}


def inp_units(flow_units: str) -> InpUnits:
    """The SI factors of an INP whose ``[OPTIONS] UNITS`` is ``flow_units`` (``GPM``, ``LPS``...)."""
    if flow_units not in _FLOW_M3S:
        raise ValueError(f"unknown flow unit {flow_units!r}; expected one of {', '.join(_FLOW_M3S)}")
    us = flow_units in US_FLOW_UNITS
    return InpUnits(_PSI_M if us else 1.0, FT_M if us else 1.0, _FLOW_M3S[flow_units],
                    _FT3_M3 if us else 1.0)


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
