"""Local search first, then the model beside it: the compass from today's control while it
finds moves to make, then the constrained SMBO and the compass's wider moves in turn
(``[optimizer] method = "local-then-model"``).

A network's safe region around today's control is often thin; the compass walks it at
the cost of one evaluation a move and converges in tens of evaluations on most networks,
while a model spends its design on random points most of which fail. Here the compass
goes first, up to ``cap`` evaluations, for as long as it has an untried move of one
threshold around the incumbent. Then the random design points are evaluated once, and
from there on the constrained SMBO (from every trial so far) and the compass take turns,
by the parity of the trials so far. The compass's turn is a move of one threshold around
the incumbent while there is one (a new incumbent the model finds is polled as the compass
polls its own), else a move of two or three: on some networks those moves find what the
model does not, on others the model jumps where no move of a few thresholds reaches.

The state is a function of the history alone: a resumed run proposes what the
uninterrupted one would have, and a batch's proposals (told to each other as lies) share
out the turns.
"""

from __future__ import annotations

import numpy as np

from wdn_control.optimize.local import CompassSearch, compass_poll
from wdn_control.optimize.optimizer import Proposal, _AskTell, _Seen
from wdn_control.optimize.space import SearchSpace


class LocalThenModel(_AskTell):
    """Compass search up to ``cap`` evaluations while it has moves, then ``model`` and the
    compass in turn.

    Parameters
    ----------
    space, seed : the search space and the run's seed.
    warm : today's control (and the deployed rules): the compass's start, evaluated first.
    design : the random design points, evaluated when the model's turn first comes.
    model : the model-based optimizer (its own design left empty: its history is this one's).
    cap : evaluations (warm points included) after which the compass no longer has every turn.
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
        feasible = any(t.feasible for t in trials if t.phase != "lie")
        polled = compass_poll(self.space, trials, self.compass.steps, self.compass.order, seen) is not None
        if n < self.cap and (not feasible or polled):
            return self.compass.ask()
        for x in self.design:  # the model's design, once, where not evaluated already
            if _Seen._key(x) not in seen.keys:
                return Proposal(x, "initial")
        if feasible and len(trials) % 2:
            return self.compass.ask()  # a move of one threshold, else of two or three
        return self.model.ask()


__all__ = ["LocalThenModel"]
