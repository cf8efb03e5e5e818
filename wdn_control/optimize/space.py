"""The search space of the optimizer: grid (discrete) or box (relaxed), always with c2.

Points are drawn from a *region* -- per coordinate, an interval (relaxed) or a set of
allowed grid levels (discrete) -- through one map from the unit cube: for pair ``j`` the
lower threshold takes quantile ``u[j]`` of its region, and the upper threshold takes
quantile ``u[j + tau]`` of the part of its region that lies at least the pump's band
above the lower one. Every point so drawn satisfies ``on_below + band <= off_above`` (c2)
by construction, and a Latin hypercube in ``u`` stays a Latin hypercube coordinate by
coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from wdn_control.model.problem import GAP_TOL_M, ThresholdSpace


@dataclass(frozen=True)
class Region:
    """Where candidates may be drawn: per coordinate, the allowed grid levels (discrete)
    or, where ``levels[i]`` is None, the interval ``[lo[i], hi[i]]`` (relaxed)."""

    lo: np.ndarray
    hi: np.ndarray
    levels: tuple[np.ndarray | None, ...]


class SearchSpace:
    """Sampling, LHS and repair on a site's thresholds.

    Parameters
    ----------
    space : the site's threshold space.
    discrete : True for the paper's grid (c1), False for the relaxed box; or one flag per
        pair (pump x period) for a mixed space.
    """

    def __init__(self, space: ThresholdSpace, discrete: bool | tuple[bool, ...]) -> None:
        self.space = space
        self.tau = space.tau
        self.dim = space.dim
        flags = (discrete,) * self.tau if isinstance(discrete, bool) else tuple(discrete)
        if len(flags) != self.tau:
            raise ValueError(f"expected {self.tau} discreteness flags, got {len(flags)}")
        self.pair_discrete = flags
        self.coord_discrete = np.array(flags + flags, dtype=bool)
        self.discrete = all(flags)

    def full_region(self) -> Region:
        sp = self.space
        return Region(sp.lower_bounds.copy(), sp.upper_bounds.copy(),
                      tuple(np.array(lv) if d else None
                            for lv, d in zip(sp.levels, self.coord_discrete)))

    # -- the map from the unit cube --------------------------------------------------------
    def from_unit(self, u: np.ndarray, region: Region | None = None) -> np.ndarray:
        """Unit-cube points (n, d) -> valid points (n, d) in ``region`` where possible."""
        region = region or self.full_region()
        u = np.atleast_2d(np.asarray(u, dtype=float))
        tau = self.tau
        x = np.empty_like(u)
        for j in range(tau):
            k, gap = j + tau, self.space.gaps[j]
            if self.pair_discrete[j]:
                lo_lv, hi_lv = region.levels[j], region.levels[k]
                # a lower level needs some upper level at least the band above it
                ok_lo = lo_lv[lo_lv <= hi_lv.max() - gap + GAP_TOL_M]
                if ok_lo.size == 0:  # region of the pair collapsed: use the whole grid
                    lo_lv = np.array(self.space.levels[j])
                    hi_lv = np.array(self.space.levels[k])
                    ok_lo = lo_lv[lo_lv <= hi_lv.max() - gap + GAP_TOL_M]
                a = ok_lo[np.minimum((u[:, j] * ok_lo.size).astype(int), ok_lo.size - 1)]
                x[:, j] = a
                hs = np.sort(hi_lv)
                first = np.searchsorted(hs, a + gap - GAP_TOL_M, side="left")  # first level a band above a
                count = hs.size - first  # >= 1 by the choice of ok_lo
                pick = first + np.minimum((u[:, k] * count).astype(int), count - 1)
                x[:, k] = hs[pick]
            else:
                lo_a, lo_b = region.lo[j], min(region.hi[j], region.hi[k] - gap)
                if lo_b < lo_a:
                    lo_a, lo_b = self.space.lower_bounds[j], min(
                        self.space.upper_bounds[j], self.space.upper_bounds[k] - gap)
                a = lo_a + u[:, j] * (lo_b - lo_a)
                x[:, j] = a
                b_lo = np.maximum(region.lo[k], a + gap)
                b_hi = np.maximum(region.hi[k], b_lo)
                x[:, k] = b_lo + u[:, k] * (b_hi - b_lo)
        return self.space.order_rows(x, self.coord_discrete)

    def lhs(self, n: int, rng: np.random.Generator, region: Region | None = None) -> np.ndarray:
        """``n`` valid points from a Latin hypercube (``scipy.stats.qmc``)."""
        u = qmc.LatinHypercube(d=self.dim, rng=rng).random(n)
        return self.from_unit(u, region)

    def uniform(self, n: int, rng: np.random.Generator, region: Region | None = None) -> np.ndarray:
        """``n`` valid points, independent uniform draws."""
        return self.from_unit(rng.random((n, self.dim)), region)

    def neighbours(self, anchors: np.ndarray, n: int, rng: np.random.Generator,
                   scale: float = 0.1, moves: float = 2.0) -> np.ndarray:
        """``n`` valid points near each anchor (the anchors must be valid).

        Each coordinate moves with probability ``moves / dim`` (at least one per point):
        a relaxed one by a normal step of ``scale`` x its range (m), clipped to the box; a
        discrete one by one or two grid levels. A pair that the move would take out of c2
        keeps the anchor's values.
        """
        A = np.repeat(np.atleast_2d(np.asarray(anchors, dtype=float)), n, axis=0)
        X = A.copy()
        m, d = X.shape
        move = rng.random((m, d)) < min(1.0, moves / d)
        still = ~move.any(axis=1)
        move[np.flatnonzero(still), rng.integers(d, size=int(still.sum()))] = True
        lo, hi = self.space.lower_bounds, self.space.upper_bounds
        for i in range(d):
            rows = np.flatnonzero(move[:, i])
            if rows.size == 0:
                continue
            if self.coord_discrete[i]:
                lv = np.asarray(self.space.levels[i], dtype=float)
                at = np.abs(lv[None, :] - X[rows, i][:, None]).argmin(axis=1)
                step = rng.choice(np.array([-2, -1, 1, 2]), size=rows.size)
                X[rows, i] = lv[np.clip(at + step, 0, lv.size - 1)]
            else:
                step = rng.normal(0.0, scale * (hi[i] - lo[i]), rows.size)
                X[rows, i] = np.clip(X[rows, i] + step, lo[i], hi[i])
        tau = self.tau
        bad = X[:, tau:] - X[:, :tau] < self.space.gaps - GAP_TOL_M
        X[:, :tau] = np.where(bad, A[:, :tau], X[:, :tau])
        X[:, tau:] = np.where(bad, A[:, tau:], X[:, tau:])
        return self.space.order_rows(X, self.coord_discrete)  # a lead moved below its lag takes it along

    def repair(self, x: np.ndarray) -> np.ndarray:
        """Any point of the box -> the nearest valid point (grid where discrete, c2)."""
        return self.repair_rows(np.asarray(x, dtype=float)[None, :])[0]

    def repair_rows(self, X: np.ndarray) -> np.ndarray:
        """:meth:`repair` of every row of ``X`` (n, d) at once."""
        on_grid = self.space.repair_rows(X, discrete=True)
        free = self.space.repair_rows(X, discrete=False)
        return np.where(self.coord_discrete[None, :], on_grid, free)

    def valid(self, x: np.ndarray) -> bool:
        x = np.asarray(x, dtype=float)
        ok = self.space.satisfies_c2(x) and self.space.in_bounds(x)
        grid = all(np.min(np.abs(lv - v)) < 1e-7
                   for lv, v, d in zip(self.space.levels, x, self.coord_discrete) if d)
        return ok and grid


def box(space: SearchSpace, center: np.ndarray, length: float) -> Region:
    """The trust region as a region of the search space (grid levels inside where discrete)."""
    sp = space.space
    half = 0.5 * length * (sp.upper_bounds - sp.lower_bounds)
    lo = np.maximum(sp.lower_bounds, center - half)
    hi = np.minimum(sp.upper_bounds, center + half)
    levels = []
    for i, lv in enumerate(sp.levels):
        if not space.coord_discrete[i]:
            levels.append(None)
            continue
        lv = np.asarray(lv, float)
        at = int(np.abs(lv - center[i]).argmin())
        near = np.zeros(lv.size, bool)
        near[max(0, at - 1):at + 2] = True  # a small box still lets a level move by one
        levels.append(lv[near | ((lv >= lo[i] - 1e-9) & (lv <= hi[i] + 1e-9))])
    return Region(lo, hi, tuple(levels))


def box_candidates(space: SearchSpace, center: np.ndarray, length: float, n: int,
                   perturb: float | tuple[float, ...], rng: np.random.Generator) -> np.ndarray:
    """``n`` valid points in the box: the incumbent with about ``perturb`` coordinates
    redrawn (at least one), then repaired onto the grid and c2. With several values of
    ``perturb``, row ``i`` takes the ``i``-th in turn."""
    X = space.lhs(n, rng, box(space, center, length))
    ps = np.atleast_1d(np.asarray(perturb, float))
    share = np.minimum(1.0, ps[np.arange(n) % ps.size] / space.dim)
    keep = rng.random(X.shape) >= share[:, None]
    none = keep.all(axis=1)
    keep[np.flatnonzero(none), rng.integers(space.dim, size=int(none.sum()))] = False
    X = np.where(keep, center[None, :], X)
    return space.repair_rows(X)
