"""Pressure units at the edges (SCADA CSV, user input). Metres of water head inside.

psi uses WNTR's own factor (docs/design.md §5: a hand-typed factor drifts); bar is 10^5 Pa over
the weight of 1 m of water (rho = 1000 kg/m3, g = 9.80665 m/s2), as EPANET assumes.
"""

from __future__ import annotations

from wntr.epanet.util import FlowUnits, HydParam, to_si

_PSI_M = float(to_si(FlowUnits.GPM, 1.0, HydParam.Pressure))
_BAR_M = 1e5 / (1000.0 * 9.80665)
FACTORS_M = {"m": 1.0, "psi": _PSI_M, "bar": _BAR_M}


def to_metres(value: float, unit: str) -> float:
    """A pressure in ``unit`` (m, psi, bar) -> metres of head."""
    return float(value) * FACTORS_M[unit]


def from_metres(value_m: float, unit: str) -> float:
    """Metres of head -> ``unit`` (m, psi, bar)."""
    return float(value_m) / FACTORS_M[unit]
