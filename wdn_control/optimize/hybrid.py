"""Local search first, then the model: the compass from today's control while it finds
moves to make, then the constrained SMBO on everything evaluated (``[optimizer] method =
"local-then-model"``).

A network's safe region around today's control is often thin; the compass walks it at
the cost of one evaluation a move and converges in tens of evaluations on most networks,
while a model spends its design on random points most of which fail. Here the compass
goes first, up to ``cap`` evaluations, for as long as it has an untried move around the
incumbent; after the cap, or when the compass has no move left, the random design points
are evaluated and the constrained SMBO proposes from every trial so far. Before the cap, a
new incumbent the model finds is polled by the compass again. The state is a function of
the history alone: a resumed run proposes what the uninterrupted one would have.
"""

from __future__ import annotations

import numpy as np

from wdn_control.optimize.local import CompassSearch, compass_poll
from wdn_control.optimize.optimizer import Proposal, _AskTell, _Seen
from wdn_control.optimize.space import SearchSpace


class LocalThenModel(_AskTell):
    """Compass search up to ``cap`` evaluations while it has moves, then ``model``.

    Parameters
    ----------
    space, seed : the search space and the run's seed.
    warm : today's control (and the deployed rules): the compass's start, evaluated first.
    design : the random design points, evaluated when the model's turn first comes.
    model : the model-based optimizer (its own design left empty: its history is this one's).
    cap : evaluations (warm points included) after which the model alone proposes.
    """

    def __init__(self, space: SearchSpace, seed: int, warm: list[np.ndarray],
                 design: list[np.ndarray], model: _AskTell, cap: int) -> None:
        super().__init__(space, seed, warm)
        self.compass = CompassSearch(space, seed, warm)
        self.model = model
        self.compass.history = self.model.history = self.history  # one history for all three
        self.design = [np.asarray(x, float) for x in design]
        self.cap = cap
        self.name = f"local, then {model.name}"

    def ask(self) -> Proposal:
        if (p := self._design_point()) is not None:
            return p
        trials = self.history.trials
        seen = _Seen(np.array([t.x for t in trials], float))
        n = sum(t.phase != "lie" for t in trials)
        if n < self.cap and (not any(t.feasible for t in trials if t.phase != "lie") or
                             compass_poll(self.space, trials, self.compass.steps, self.compass.order,
                                          seen) is not None):
            return self.compass.ask()
        for x in self.design:  # the model's design, once, where not evaluated already
            if _Seen._key(x) not in seen.keys:
                return Proposal(x, "initial")
        return self.model.ask()


__all__ = ["LocalThenModel"]
