"""Focus search (mlrMBO ``infillOptFocus``), the paper's acquisition maximiser.

For each of ``restarts`` and each of ``maxit`` iterations: draw ``points`` candidates (a
Latin hypercube over the current region), keep the best; then shrink every numeric range
to best +/- range/4 (half the width, clipped to the bounds) and, for each discrete
coordinate, drop one random level that the best point does not use. Return the best over
all restarts.

Local search draws candidates near the best feasible evaluations (as SMAC's local search
does around its incumbents). The SMBO can use it when no focus-search candidate is
predicted feasible, which is frequent in 40-50 dimensions where the region the classifier
learns is thin; it is off by default (see docs/benchmarks.md for when it helped).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wdn_control.optimize.space import Region, SearchSpace


@dataclass(frozen=True)
class FocusSearch:
    """Settings of the maximiser."""

    points: int = 1000
    maxit: int = 5
    restarts: int = 3

    def maximize(self, f: Callable[[np.ndarray], np.ndarray], space: SearchSpace,
                 rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """The point with the largest ``f`` (``f`` maps (n, d) -> (n,); -inf excludes)."""
        best_x, best_v = None, -np.inf
        for _ in range(self.restarts):
            region = space.full_region()
            for _ in range(self.maxit):
                X = space.lhs(self.points, rng, region)
                v = f(X)
                i = int(np.argmax(v))
                if v[i] > best_v or best_x is None:
                    best_x, best_v = X[i].copy(), float(v[i])
                region = self._shrink(region, X[i], space, rng)
        return best_x, best_v

    @staticmethod
    def _shrink(region: Region, best: np.ndarray, space: SearchSpace,
                rng: np.random.Generator) -> Region:
        width = region.hi - region.lo
        lo = np.maximum(space.space.lower_bounds, best - width / 4)
        hi = np.minimum(space.space.upper_bounds, best + width / 4)
        levels = []
        for i, (lv, b) in enumerate(zip(region.levels, best)):
            if lv is None:  # numeric: keep the halved range
                levels.append(None)
                continue
            lo[i], hi[i] = region.lo[i], region.hi[i]
            others = np.flatnonzero(np.abs(lv - b) > 1e-9)
            if lv.size > 1 and others.size:
                lv = np.delete(lv, rng.choice(others))
            levels.append(lv)
        return Region(lo, hi, tuple(levels))


@dataclass(frozen=True)
class LocalSearch:
    """Candidates near anchors (the best feasible evaluations), ``points`` in all.

    ``scale`` is the normal step of a relaxed coordinate as a share of its range; about
    ``moves`` coordinates change per candidate (see ``SearchSpace.neighbours``).
    ``points = 0`` turns it off (the paper's focus search alone).
    """

    anchors: int = 5
    points: int = 1000
    scale: float = 0.1
    moves: float = 2.0

    def maximize(self, f: Callable[[np.ndarray], np.ndarray], space: SearchSpace,
                 anchors: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray | None, float]:
        """The best candidate and its value; (None, -inf) without anchors or points."""
        anchors = np.atleast_2d(np.asarray(anchors, dtype=float))[: self.anchors]
        if self.points <= 0 or anchors.size == 0:
            return None, -np.inf
        C = space.neighbours(anchors, max(1, self.points // len(anchors)), rng,
                             self.scale, self.moves)
        v = f(C)
        i = int(np.argmax(v))
        return C[i].copy(), float(v[i])
