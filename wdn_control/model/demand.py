"""Demand scenarios: a day of multipliers per demand pattern, and its weight."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field


@dataclass(frozen=True)
class DemandScenario:
    """A demand day: multipliers per demand pattern id (empty: the INP's own demand)."""

    name: str
    weight: float = 1.0
    patterns: Mapping[str, tuple[float, ...]] = field(default_factory=dict)


REFERENCE = DemandScenario("reference", 1.0, {})
