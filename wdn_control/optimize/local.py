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
  uninterrupted one would have. The default's compass (``inert_last``) polls the moves
  that switched nothing last time after all others (:func:`inert_moves`).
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


def step_index(space: SearchSpace, trials: Sequence[Trial], steps: Sequence[int]) -> int:
    """Where the compass's schedule stands: the step of the move that found the incumbent
    (0 for a point of the design, a model's proposal or a move of several thresholds)."""
    found = incumbent(trials)
    if found is None:
        return 0
    k, t = found
    prev = incumbent(trials[:k])
    if prev is None:
        return 0
    d = np.abs(np.asarray(t.x) - np.asarray(prev[1].x))
    lv = np.array([_step_m(space, i) for i in range(space.dim)])
    moved = d > 1e-9
    if moved.sum() != 1:
        return 0
    levels = int(round(float(d[moved][0] / lv[moved][0])))
    return list(steps).index(levels) if levels in steps else 0


def _levels(space: SearchSpace) -> np.ndarray:
    return np.array([_step_m(space, i) for i in range(space.dim)])


def _move_of(delta: np.ndarray, levels: np.ndarray) -> tuple[int, int] | None:
    """The threshold a move moves and which way: the coordinate it moves furthest in grid
    levels (repair may move its partner too), and the sign; None for no move."""
    d = np.asarray(delta, float) / levels
    i = int(np.abs(d).argmax())
    return None if abs(d[i]) < 1e-9 else (i, 1 if d[i] > 0 else -1)


def inert_moves(space: SearchSpace, trials: Sequence[Trial]) -> set[tuple[int, int]]:
    """The thresholds and directions (coordinate, sign) whose last move, from the incumbent
    of its time and by any step, left the cost where it was (to :data:`IMPROVEMENT`).

    Such a move changed no switch of any pump: its threshold is never crossed there (a
    pump that runs all day, or one whose tank never reaches the band). Made again, by a
    smaller step or from a later incumbent, it is most likely inert again.
    """
    levels = _levels(space)
    inert: dict[tuple[int, int], bool] = {}
    best: Trial | None = None
    for t in trials:
        if t.phase == "lie":
            continue
        if best is not None and (m := _move_of(np.subtract(t.x, best.x), levels)) is not None:
            inert[m] = bool(t.feasible and abs(t.cost - best.cost) <= IMPROVEMENT * max(abs(best.cost), 1e-12))
        if t.feasible and (best is None or t.cost < best.cost):
            best = t
    return {m for m, same in inert.items() if same}


def compass_poll(space: SearchSpace, trials: Sequence[Trial], steps: Sequence[int],
                 order: Sequence[int], seen: _Seen,
                 inert: set[tuple[int, int]] | None = None) -> tuple[int, np.ndarray] | None:
    """The compass's untried moves now: around the incumbent, at the step in play (the one
    that found it, or the next smaller once every move at it is known). Returns the step
    and the moves, or None where every single move at every step is known.

    With ``inert`` (:func:`inert_moves`), the moves in it come after every other move of
    every step, each step's in their own order; none is left out.
    """
    found = incumbent(trials)
    if found is None:
        return None
    center = np.asarray(found[1].x, float)
    later: list[tuple[int, np.ndarray]] = []
    levels = _levels(space) if inert else None  # only the inert moves' reading needs them
    for s in list(steps)[step_index(space, trials, steps):]:
        C = coordinate_moves(space, center, s, order)
        new = np.array([c for c in C if np.round(c, 9).tobytes() not in seen.keys])
        if inert and len(new):
            last = np.array([_move_of(c - center, levels) in inert for c in new])
            if last.any():
                later.append((s, new[last]))
            new = new[~last]
        if len(new):
            return s, new
    return later[0] if later else None


class CompassSearch(_AskTell):
    """Compass search on the grid from the best feasible point (the ``local`` peer).

    Parameters
    ----------
    space : the search space.
    seed : the run's seed (the order coordinates are polled in, the random moves).
    initial : evaluated first; today's control (a warm point) should lead it. Where
        none of it is feasible the search keeps drawing random points until one is.
    steps : the moves' sizes in grid levels, largest first.
    inert_last : poll the moves that were inert last time they were made
        (:func:`inert_moves`) after every other move of every step (the default's
        compass; the ``local`` peer polls in its fixed order).
    """

    name = "local"

    def __init__(self, space: SearchSpace, seed: int, initial: list[np.ndarray] | None = None,
                 steps: Sequence[int] = STEPS, inert_last: bool = False) -> None:
        super().__init__(space, seed, initial)
        self.inert_last = inert_last
        most = max(len(lv) for lv in space.space.levels)
        self.steps = tuple(s for s in steps if s < most) or (1,)
        self.order = np.random.default_rng([seed, 7]).permutation(space.dim)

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
        poll = compass_poll(self.space, trials, self.steps, self.order, seen,
                            inert_moves(self.space, trials) if self.inert_last else None)
        if poll is not None:
            s, new = poll
            return Proposal(new[0], "local", None, f"local search: {s}-level move of one threshold")
        for _ in range(20):  # every single move is known: two or three thresholds at once
            C = self.space.neighbours(center[None, :], 64, rng, moves=2.5)
            new = [c for c in C if np.round(c, 9).tobytes() not in seen.keys]
            if new:
                return Proposal(new[0], "local", None, "local search: a move of a few thresholds")
        x = self.space.uniform(1, rng)[0]
        return Proposal(x, "local", None, "local search: the neighbourhood is exhausted, a random point")
