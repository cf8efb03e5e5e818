"""Where a proposal came from, in words: the optimizer's phases counted and named.

Every evaluation keeps the phase of the proposal that chose it (the journal's ``phase``):
the initial design, the cost model's acquisition (``smbo``), the trust region's box
(``trust``), the local fallback where the feasibility model passed nothing or failed its
own data (``fallback``), the search for a first feasible point (``explore``), the compass
search (``local``) or random search (``random``). ``run.json`` counts them, so a run whose
model was never used says so.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping

LABELS = {
    "initial": "initial design",
    "smbo": "cost model",
    "trust": "trust region",
    "fallback": "fallback: local moves",
    "explore": "search for a feasible point",
    "local": "local search",
    "random": "random search",
}
SOURCES = tuple(LABELS)


def count_sources(phases: Iterable[str]) -> dict[str, int]:
    """Each phase's count, in :data:`SOURCES` order (unknown phases last)."""
    c = Counter(phases)
    return {k: c[k] for k in (*SOURCES, *sorted(set(c) - set(SOURCES))) if c[k]}


def describe_sources(counts: Mapping[str, int]) -> str:
    """``cost model 150 (71 %), fallback: local moves 50 (24 %), ...`` beyond the design."""
    rest = {k: v for k, v in counts.items() if k != "initial"}
    n = sum(rest.values())
    if not n:
        return "no proposal beyond the initial design"
    return ", ".join(f"{LABELS.get(k, k)} {v} ({100 * v / n:.0f} %)" for k, v in rest.items())
