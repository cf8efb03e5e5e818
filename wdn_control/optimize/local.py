"""Local search on the grid: moves of one threshold at a time around a feasible point.

A utility's network has one point known to be safe, today's control, and the safe region
around it is often thin: most random points fail a check, while most small moves of one
threshold do not. Two parts use that here:

- :func:`coordinate_moves`: every point one threshold away from a centre, by ``s`` grid
  levels (a relaxed coordinate by ``s`` steps of its grid), repaired onto c2. The
  constrained SMBO falls back on them when its feasibility model sees nothing feasible
  (:mod:`wdn_control.optimize.constrained`).
- :class:`CompassSearch` (``[optimizer] method = "local"``, the benchmarks' ``local``
  peer): a compass search from the best feasible point of the initial design (today's
  control where it is one). It polls the moves of step 16, 8, 4, 2, 1 levels in turn,
  takes the first feasible one that is cheaper and polls again around it at the same step;
  a step whose moves are all evaluated without a gain gives way to the next smaller one,
  and after the smallest, moves of two or three thresholds by one or two levels. Its
  state is a function of the history alone: a resumed run proposes what the
  uninterrupted one would have.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from wdn_control.optimize.optimizer import Proposal, Trial, _AskTell, _Seen
from wdn_control.optimize.space import SearchSpace

STEPS = (16, 8, 4, 2, 1)  # grid levels per move, the compass's schedule
IMPROVEMENT = 1e-9  # a relative gain below this is no gain (a cost repeats to the cent)


def _step_m(space: SearchSpace, i: int) -> float:
    """One grid level of coordinate ``i`` (m)."""
    lv = np.asarray(space.space.levels[i], float)
    return float(lv[1] - lv[0]) if lv.size > 1 else float(space.space.upper_bounds[i] - space.space.lower_bounds[i])


def coordinate_moves(space: SearchSpace, center: np.ndarray, step: int,
                     order: Sequence[int] | None = None) -> np.ndarray:
    """The valid points one coordinate away from ``center`` by ``step`` grid levels.

    Rows come coordinate by coordinate (in ``order``, default 0..d-1), down then up; a
    move that c2 would undo or that leaves the grid is dropped, and repair may move the
    partner threshold of a pair by as much as c2 needs.
    """
    center = np.asarray(center, float)
    lo, hi = space.space.lower_bounds, space.space.upper_bounds
    rows = []
    for i in (range(space.dim) if order is None else order):
        for sign in (-1, 1):
            x = center.copy()
            if space.coord_discrete[i]:
                lv = np.asarray(space.space.levels[i], float)
                at = int(np.abs(lv - x[i]).argmin()) + sign * step
                if not 0 <= at < lv.size:
                    continue
                x[i] = lv[at]
            else:
                v = x[i] + sign * step * _step_m(space, i)
                if v < lo[i] - 1e-9 or v > hi[i] + 1e-9:
                    continue
                x[i] = min(max(v, lo[i]), hi[i])
            rows.append(x)
    if not rows:
        return np.empty((0, space.dim))
    X = space.repair_rows(np.array(rows))
    moved = np.abs(X - center[None, :]).max(axis=1) > 1e-9
    return X[moved]


def incumbent(trials: Sequence[Trial]) -> tuple[int, Trial] | None:
    """The cheapest feasible trial (the first of equals) and its index, or None."""
    best = None
    for k, t in enumerate(trials):
        if t.phase != "lie" and t.feasible and (best is None or t.cost < best[1].cost):
            best = (k, t)
    return best


class CompassSearch(_AskTell):
    """Compass search on the grid from the best feasible point (the ``local`` peer).

    Parameters
    ----------
    space : the search space.
    seed : the run's seed (the order coordinates are polled in, the random moves).
    initial : evaluated first; today's control (a warm point) should lead it. Where
        none of it is feasible the search keeps drawing random points until one is.
    steps : the moves' sizes in grid levels, largest first.
    """

    name = "local"

    def __init__(self, space: SearchSpace, seed: int, initial: list[np.ndarray] | None = None,
                 steps: Sequence[int] = STEPS) -> None:
        super().__init__(space, seed, initial)
        most = max(len(lv) for lv in space.space.levels)
        self.steps = tuple(s for s in steps if s < most) or (1,)
        self.order = np.random.default_rng([seed, 7]).permutation(space.dim)

    def _step_index(self, trials: list[Trial]) -> int:
        """Where the schedule stands: the step that found the incumbent (0 for a point of
        the design or a random move)."""
        found = incumbent(trials)
        if found is None:
            return 0
        k, t = found
        prev = incumbent(trials[:k])
        if prev is None:
            return 0
        d = np.abs(np.asarray(t.x) - np.asarray(prev[1].x))
        lv = [_step_m(self.space, i) for i in range(self.space.dim)]
        levels = int(round(max(d[i] / lv[i] for i in range(self.space.dim) if lv[i] > 0)))
        return self.steps.index(levels) if levels in self.steps else 0

    def ask(self) -> Proposal:
        if (p := self._design_point()) is not None:
            return p
        trials = self.history.trials
        X = np.array([t.x for t in trials], float)
        seen = _Seen(X)
        rng = self._rng()
        found = incumbent(trials)
        if found is None:  # nothing feasible yet: random points until one is
            x = self.space.uniform(1, rng)[0]
            return Proposal(x, "local", None, "local search: no feasible point yet, a random one")
        center = np.asarray(found[1].x, float)
        for s in self.steps[self._step_index(trials):]:
            C = coordinate_moves(self.space, center, s, self.order)
            new = [c for c in C if np.round(c, 9).tobytes() not in seen.keys]
            if new:
                return Proposal(new[0], "local", None, f"local search: {s}-level move of one threshold")
        for _ in range(20):  # every single move is known: two or three thresholds at once
            C = self.space.neighbours(center[None, :], 64, rng, moves=2.5)
            new = [c for c in C if np.round(c, 9).tobytes() not in seen.keys]
            if new:
                return Proposal(new[0], "local", None, "local search: a move of a few thresholds")
        x = self.space.uniform(1, rng)[0]
        return Proposal(x, "local", None, "local search: the neighbourhood is exhausted, a random point")
