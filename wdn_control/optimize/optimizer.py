"""Ask/tell optimizers: random-forest SMBO (EI, AEI, LCB) and random search.

Both take the same calls: ``ask()`` returns the next point to evaluate, ``tell(trial)``
records what the evaluation found. A failed or infeasible evaluation is data (the
feasibility model learns from it), never an exception. Every random draw of proposal
``i`` comes from a generator seeded with ``(seed, i)``, so that a run resumed from its
log proposes exactly what the uninterrupted run would have.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial.distance import cdist

from wdn_control.optimize.acquisition import Acquisition, acquisition_named
from wdn_control.optimize.feasible_region import FeasibleRegion
from wdn_control.optimize.maximizer import FocusSearch, LocalSearch
from wdn_control.optimize.space import SearchSpace, box_candidates
from wdn_control.optimize.surrogate import ForestSurrogate

log = logging.getLogger("wdn_control.optimize")


@dataclass(frozen=True)
class Trial:
    """One evaluation as the optimizer sees it (cost in currency/day, nan if failed)."""

    x: tuple[float, ...]
    cost: float
    feasible: bool
    phase: str = "smbo"  # "initial" | "warm" | "smbo" | "random"
    reasons: tuple[str, ...] = ()
    wall_s: float = 0.0
    acquisition: float | None = None
    margin: float = float("nan")  # worst check margin, m (< 0 infeasible; nan unknown)
    # the limits it failed, each as (check, subject, margin m, limit m, count): what a
    # limit costs is read from these (optimize/limits.py); empty when feasible or unknown
    failed: tuple[tuple[str, str, float, float, int], ...] = ()


@dataclass(frozen=True)
class Proposal:
    """What ``ask`` returns: the point, its phase, and why (for the log)."""

    x: np.ndarray
    phase: str
    acquisition: float | None = None
    note: str = ""


@dataclass
class _History:
    trials: list[Trial] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X = np.array([t.x for t in self.trials], dtype=float)
        y = np.array([t.cost for t in self.trials], dtype=float)
        f = np.array([t.feasible for t in self.trials], dtype=bool)
        return X, y, f


class Optimizer(Protocol):
    """The ask/tell interface every optimizer of a run offers."""

    name: str
    initial: list[np.ndarray]

    def ask(self) -> Proposal: ...

    def ask_batch(self, q: int) -> list[Proposal]: ...

    def tell(self, trial: Trial) -> None: ...


class _AskTell:
    """History, per-proposal generators and the constant liar shared by the optimizers."""

    name = "?"

    def __init__(self, space: SearchSpace, seed: int, initial: list[np.ndarray] | None = None) -> None:
        self.space, self.seed = space, seed
        self.history = _History()
        self.initial = [np.asarray(x, float) for x in (initial or [])]

    def _rng(self) -> np.random.Generator:
        return np.random.default_rng([self.seed, len(self.history.trials)])

    def ask(self) -> Proposal:  # pragma: no cover - each optimizer has its own
        raise NotImplementedError

    def _design_point(self) -> Proposal | None:
        """The next point of the initial design, while it lasts."""
        n = len(self.history.trials)
        return Proposal(self.initial[n], "initial") if n < len(self.initial) else None

    def _model_settings(self, acquisition: "str | Acquisition", n_trees: int,
                        lcb_beta: float | None, aei_noise: float, focus: FocusSearch) -> None:
        """The settings every model-based optimizer shares (an acquisition given by name
        is resolved once, here)."""
        if isinstance(acquisition, str):
            acquisition = acquisition_named(acquisition, bool(self.space.coord_discrete.any()),
                                            lcb_beta, aei_noise)
        self.acquisition = acquisition
        self.name = acquisition.name
        self.n_trees = n_trees
        self.focus = focus

    def tell(self, trial: Trial) -> None:
        self.history.trials.append(trial)

    def ask_batch(self, q: int) -> list[Proposal]:
        """``q`` proposals to evaluate in parallel (constant liar, CL-min, for SMBO).

        Each proposal is told to the model as if it had cost the best feasible cost seen
        (a lie), so that the next one is drawn elsewhere; the lies are withdrawn before
        returning. Random search simply draws ``q`` points.
        """
        props: list[Proposal] = []
        n = len(self.history.trials)
        feas = [t.cost for t in self.history.trials if t.feasible]
        lie = min(feas) if feas else float("nan")
        try:
            for _ in range(q):
                p = self.ask()
                props.append(p)
                self.history.trials.append(Trial(tuple(p.x), lie, bool(feas), "lie"))
        finally:
            del self.history.trials[n:]
        return props


class RandomSearch(_AskTell):
    """Uniform valid points: the honest baseline, behind the same interface."""

    name = "random"

    def ask(self) -> Proposal:
        if (p := self._design_point()) is not None:
            return p
        return Proposal(self.space.uniform(1, self._rng())[0], "random")


class SMBO(_AskTell):
    """Random-forest SMBO with a learned feasible region (paper §2-§4.2).

    Parameters
    ----------
    space : the search space (discrete grid or relaxed box).
    acquisition : an :class:`~wdn_control.optimize.acquisition.Acquisition`, or its name
        (``ei``, ``aei``, ``lcb``; ``lcb_beta`` and ``aei_noise`` then apply).
    seed : the run's seed.
    initial : the initial design (LHS, plus warm-start points).
    n_trees, lcb_beta, aei_noise, focus, local : the method's knobs. ``local``: candidates
        near the best feasible evaluations, tried when focus search finds no candidate
        that the classifier predicts feasible; off by default (the paper's method).
    """

    def __init__(self, space: SearchSpace, acquisition: str | Acquisition, seed: int,
                 initial: list[np.ndarray], n_trees: int = 100, lcb_beta: float | None = None,
                 aei_noise: float = 1e-6, focus: FocusSearch = FocusSearch(),
                 local: LocalSearch = LocalSearch(points=0)) -> None:
        super().__init__(space, seed, initial)
        self._model_settings(acquisition, n_trees, lcb_beta, aei_noise, focus)
        self.local = local
        self.region = FeasibleRegion(space.space.lower_bounds, space.space.upper_bounds)

    def ask(self) -> Proposal:
        if (p := self._design_point()) is not None:
            return p
        rng = self._rng()
        X, y, feas = self.history.arrays()
        self.region.fit(X, feas)
        seen = _Seen(X)
        if not feas.any():
            note = "no feasible evaluation yet: exploring far from the infeasible ones"
            log.info(note)
            x, v = self.focus.maximize(lambda C: seen.first_new(C, self._novelty(C, X)),
                                       self.space, rng)
            return Proposal(x, "explore", v, note)
        note = ("no infeasible evaluation yet: acquisition maximised over the whole space"
                if self.region.state == "all_feasible" else "")
        if note:
            log.info(note)
        model = ForestSurrogate(self.n_trees, seed=int(rng.integers(2**31 - 1))).fit(X[feas], y[feas])
        ref = self._reference(model, X[feas], y[feas])

        def f(C: np.ndarray) -> np.ndarray:
            mu, sd = model.predict(C)
            return seen.first_new(C, self.acquisition(mu, sd, ref), self.region.score)

        x, v = self.focus.maximize(f, self.space, rng)
        if not np.isfinite(v):
            # in 40-50 dimensions the region predicted feasible is thin and uniform
            # candidates seldom land in it: optionally look near the best feasible ones
            anchors = X[feas][np.argsort(y[feas], kind="stable")]
            x, v = self.local.maximize(f, self.space, anchors, rng)
            if np.isfinite(v):
                note = ("no focus-search candidate predicted feasible: acquisition maximised "
                        "near the best feasible evaluations")
                log.info(note)
                return Proposal(x, "smbo", v, note)
            # nothing predicted feasible and new: the most feasible-looking unseen point
            note = "no candidate predicted feasible: taking the one the classifier trusts most"
            log.info(note)
            x, v = self.focus.maximize(lambda C: seen.first_new(C, self.region.score(C)),
                                       self.space, rng)
            return Proposal(x, "explore", v, note)
        return Proposal(x, "smbo", v, note)

    def _reference(self, model: ForestSurrogate, Xf: np.ndarray, yf: np.ndarray) -> float:
        mu, sd = model.predict(Xf)
        return self.acquisition.reference(mu, sd, yf)

    def _novelty(self, C: np.ndarray, X: np.ndarray) -> np.ndarray:
        return novelty(self.space, C, X)


def novelty(space: SearchSpace, C: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Distance (in the unit box) from each candidate to the nearest evaluated point."""
    lo, hi = space.space.lower_bounds, space.space.upper_bounds
    span = np.where(hi > lo, hi - lo, 1.0)
    return cdist((C - lo) / span, (X - lo) / span).min(axis=1)


class _Seen:
    """Evaluated points, and the candidate filter of the acquisition maximiser.

    A deterministic simulator repeats itself, so an evaluated point is never proposed
    again; and the acquisition is maximised only where the feasibility model predicts
    feasible. Both checks only decide which candidate is the arg-max, so they are applied
    to the candidates in decreasing order of acquisition, a chunk at a time, until the
    first that passes: the rest cannot win and keep their values.
    """

    CHUNK = 64

    def __init__(self, X: np.ndarray) -> None:
        self.keys = {self._key(r) for r in X}

    @staticmethod
    def _key(r: np.ndarray) -> bytes:
        return np.round(r, 9).tobytes()

    def first_new(self, C: np.ndarray, a: np.ndarray, score=None) -> np.ndarray:
        a = np.asarray(a, dtype=float).copy()
        order = np.argsort(-a, kind="stable")
        start, size = 0, self.CHUNK
        while start < len(order):
            idx = order[start:start + size]
            rounded = np.round(C[idx], 9)
            ok = np.array([r.tobytes() not in self.keys for r in rounded])
            if score is not None and ok.any():
                ok[ok] = score(C[idx[ok]]) > 0
            a[idx[~ok]] = -np.inf
            if ok.any():
                return a
            start, size = start + size, 2 * size  # few classifier calls even if most fail
        return a


NEAR_LENGTH = 0.25  # side of the box around the warm start, as a share of each range
NEAR_PERTURB = 2.0  # thresholds each design point near the warm start changes (about)


def initial_design(space: SearchSpace, n: int, seed: int,
                   warm: list[np.ndarray] | None = None, near: float = 0.0) -> list[np.ndarray]:
    """Warm-start points first (repaired onto the space), then ``n`` design points.

    Parameters
    ----------
    near : the share of the ``n`` points drawn around the first warm point (today's
        control) instead of over the whole space: each changes about two thresholds of it
        within a box of a quarter of each range. A utility's feasible region is often thin
        around the one point known to be safe, and points spread over the whole box then
        teach the models little more than where it is not. The two kinds alternate, near
        first; without a warm point, or at 0 (the paper's design, and the site default:
        measured, 0.5 did not pay on the onboarding networks), an ``n``-point LHS.
    """
    pts = [space.repair(np.asarray(w, float)) for w in (warm or [])]
    rng = np.random.default_rng([seed, 10**6])
    n_near = int(round(near * n)) if pts else 0
    lhs = list(space.lhs(n - n_near, rng)) if n - n_near else []
    if not n_near:
        return pts + lhs
    close = list(box_candidates(space, pts[0], NEAR_LENGTH, n_near, NEAR_PERTURB,
                                np.random.default_rng([seed, 10**6 + 1])))
    mixed: list[np.ndarray] = []
    while close or lhs:
        mixed += [close.pop(0)] if close else []
        mixed += [lhs.pop(0)] if lhs else []
    return pts + mixed
