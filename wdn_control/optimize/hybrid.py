"""Local search first, then the model beside it: the compass from today's control while it
has moves to make, then the constrained SMBO and the compass's wider moves in turn
(``[optimizer] method = "local-then-model"``).

A network's safe region around today's control is often thin; the compass walks it at
the cost of one evaluation a move, while a model spends its design on random points most
of which fail. Here:

- while the compass has an untried move of one threshold around the incumbent, it
  proposes: local search's moves, but a move that left the cost where it was last time
  (a threshold that switches nothing there) after every other move, of every step
  (:func:`~wdn_control.optimize.local.inert_moves`). None is left out, but the budget
  goes to the moves that change a switch first, and another order can end in another
  local optimum (docs/onboarding_methods.md measures both). A new incumbent the model
  finds later is polled the same way;
- when none is left, the random design points are evaluated once, and from there on the
  constrained SMBO (from every trial so far) and the compass's moves of two or three
  thresholds take turns, by the parity of the trials so far: on some networks those
  moves find what the model does not, on others the model jumps to a basin no move of a
  few thresholds reaches;
- with no feasible point yet, the compass draws random points up to ``cap`` evaluations,
  the design and the model after it.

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
    """Compass search while it has moves of one threshold, then ``model`` and the compass's
    wider moves in turn.

    Parameters
    ----------
    space, seed : the search space and the run's seed.
    warm : today's control (and the deployed rules): the compass's start, evaluated first.
    design : the random design points, evaluated when the model's turn first comes.
    model : the model-based optimizer (its own design left empty: its history is this one's).
    cap : evaluations (warm points included) after which, with no feasible point yet, the
        design and the model take over from the compass's random points.
    """

    def __init__(self, space: SearchSpace, seed: int, warm: list[np.ndarray],
                 design: list[np.ndarray], model: _AskTell, cap: int) -> None:
        super().__init__(space, seed, warm)
        self.compass = CompassSearch(space, seed, warm, inert_last=True)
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
        if polled or (n < self.cap and not feasible):
            return self.compass.ask()
        for x in self.design:  # the model's design, once, where not evaluated already
            if _Seen._key(x) not in seen.keys:
                return Proposal(x, "initial")
        if feasible and len(trials) % 2:
            return self.compass.ask()  # a move of two or three thresholds
        return self.model.ask()


__all__ = ["LocalThenModel"]
