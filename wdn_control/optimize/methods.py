"""The optimizer of a run, by name: the paper's SMBO, the constraint-aware SMBO, a compass
search from the best feasible point, or random search, all from the same initial design."""

from __future__ import annotations

from typing import Any

import numpy as np

from wdn_control.optimize.constrained import ConstrainedSMBO, Feasibility, TrustRegion
from wdn_control.optimize.hybrid import LocalThenModel
from wdn_control.optimize.local import CompassSearch
from wdn_control.optimize.optimizer import SMBO, Optimizer, RandomSearch, initial_design
from wdn_control.optimize.space import SearchSpace


def make_optimizer(space: SearchSpace, acquisition: str, seed: int, n_initial: int,
                   warm: list[np.ndarray] | None = None, method: str = "paper",
                   near: float = 0.0, cap: int | None = None, **knobs: Any) -> Optimizer:
    """The optimizer of a run.

    Parameters
    ----------
    space, seed : the search space and the run's seed.
    acquisition : ``ei``, ``aei``, ``lcb``, or ``random`` (random search, any method).
    n_initial : points of the initial design; ``warm`` points come first.
    near : the share of the design drawn near the first warm point, for the constrained
        method (:func:`~wdn_control.optimize.optimizer.initial_design`); the paper's method,
        random search and the local one ignore it.
    method : ``constrained`` (:class:`ConstrainedSMBO`), ``paper`` (:class:`SMBO`),
        ``local`` (:class:`CompassSearch`: the warm points alone where there are any, the
        initial design otherwise) or ``local-then-model`` (:class:`LocalThenModel`: that
        compass up to ``cap`` evaluations, then the rest of the design and the constrained
        SMBO).
    knobs : the method's settings (``n_trees``, ``lcb_beta``, ``aei_noise``, ``focus``, and
        ``local`` for the paper's method or ``trust`` and ``feasibility`` for the
        constrained one).
    """
    init = initial_design(space, n_initial, seed, warm,
                          near if method == "constrained" and acquisition != "random" else 0.0)
    if method == "local":  # from today's control: no evaluation is spent on random points
        return CompassSearch(space, seed, init[:len(warm)] if warm else init)
    if method == "local-then-model" and acquisition != "random":
        knobs.pop("local", None)
        start, rest = (init[:len(warm)], init[len(warm):]) if warm else (init, [])
        return LocalThenModel(space, seed, start, rest, ConstrainedSMBO(space, acquisition, seed, [], **knobs),
                              cap if cap is not None else len(init))
    if acquisition == "random":
        return RandomSearch(space, seed, init)
    if method == "constrained":
        knobs.pop("local", None)
        return ConstrainedSMBO(space, acquisition, seed, init, **knobs)
    if method == "paper":
        knobs.pop("trust", None)
        knobs.pop("feasibility", None)
        return SMBO(space, acquisition, seed, init, **knobs)
    raise ValueError(f"unknown method {method!r}; expected constrained, paper, local or local-then-model")


__all__ = ["make_optimizer", "Feasibility", "TrustRegion"]
