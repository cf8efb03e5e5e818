"""Constraint-aware RF-SMBO: a forest learns the margins of the feasibility checks.

The paper's method learns feasibility as yes/no (an SVM) and only ever maximises the
acquisition where the classifier says "feasible". Here every evaluation teaches *how far*
it was from feasible: a random forest is fitted on the worst check margin of all completed
evaluations (metres, < 0 infeasible; :mod:`wdn_control.simulation.margins`), and

    P(feasible | x) = Phi(mu_m(x) / sigma_m(x))

from the trees' mean and spread. Until a feasible point is known the next point maximises
``P``. How ``P`` enters the acquisition ``a`` (EI, AEI, or for LCB the improvement of the
bound over the incumbent, ``max(0, y* - (mu - beta sigma))``) is a :class:`Feasibility`
rule:

- ``threshold`` (the default): ``a`` among the candidates with ``P >= p_min``, else the
  most likely feasible candidate. At ``p_min = 0.5`` this is "the margin forest predicts a
  margin >= 0": the paper's hard feasible region, learned from margins instead of labels.
- ``product``: ``a P^gamma`` (``gamma = 1``: constrained EI, Gardner et al. 2014; Gelbart
  et al. 2014), compared in logs so that a region far from feasible still ranks. On Net3
  it stayed on the safe side (about 95 % of its evaluations feasible) and stalled in 3 of
  10 designs (docs/benchmarks.md).
- ``svm``: the paper's SVM region as the filter, no margin model (the trust region's
  ablation).

Candidates come from focus search over the whole space (the paper's maximiser) and,
optionally, a trust region (TuRBO, Eriksson et al. 2019) around the best feasible
evaluation: a box of side ``length`` x each coordinate's range, in which each candidate
changes about ``perturb`` coordinates of the incumbent; the best value wins. The box
doubles after ``success_tol`` improvements in a row, halves after ``failure_tol``
evaluations without one, and restarts at ``length_init`` when it falls below
``length_min``. Where few of the optimizer's proposals are feasible (fewer than
``perturb_target`` of the last ``perturb_window``), each candidate changes fewer
coordinates, down to one, and the count grows back as soon as the share recovers; where
most are feasible it never moves. Its state is a function of the history alone, so a
resumed run proposes what the uninterrupted one would have. With the margin rules it did
not help: on Net3 it took about half the proposals, a fifth of those cost exactly what the
incumbent cost (the cost is piecewise constant: a threshold moved by a grid level often
changes no switch), and the runs reached the best cost later and stalled more often. With
the ``svm`` rule and ``perturb_target = 0.25`` it is the site default above 20 thresholds
(``method = "auto"``): on Net6 and Net6_plus it has the lowest mean and median final cost
of every method. Up to 20 thresholds the default is the ``threshold`` rule without it
(docs/benchmarks.md).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from wdn_control.optimize.acquisition import (
    Acquisition,
    LowerConfidenceBound,
)
from wdn_control.optimize.feasible_region import FeasibleRegion
from wdn_control.optimize.local import STEPS, compass_poll
from wdn_control.optimize.maximizer import FocusSearch
from wdn_control.optimize.optimizer import Proposal, Trial, _AskTell, _Seen, novelty
from wdn_control.optimize.space import SearchSpace, box, box_candidates  # noqa: F401 (box: here before)
from wdn_control.optimize.surrogate import ForestSurrogate

log = logging.getLogger(__name__)

SIGMA_MIN_M = 1e-3  # trees that agree exactly still leave this much doubt, m
# the margin forest learns asinh(margin / MARGIN_SCALE_M): the sign is the verdict's, small
# margins keep their resolution, and a failed day's -5 m weighs as about -4.6, not 50
# times a 0.1-m shortfall, in the trees' means
MARGIN_SCALE_M = 0.1
# where the feasibility model fails its own data, or passes no candidate: the compass
# search's untried moves of one threshold around the incumbent at the step in play (16 to
# 1 grid levels, optimize/local.py), the one the models value most; once every single
# move is known, FALLBACK_POINTS moves of two or so thresholds by one or two levels
FALLBACK_POINTS = 256


@dataclass(frozen=True)
class TrustRegion:
    """Settings of the trust region (TuRBO's defaults where they fit a 200-evaluation run).

    ``failure_tol`` 0 means ``max(4, ceil(dim / 4))``: TuRBO's ``dim`` would leave a
    48-dimensional box unchanged for a quarter of the budget.
    """

    length_init: float = 0.8
    length_min: float = 0.5 ** 7
    length_max: float = 1.6
    success_tol: int = 3
    failure_tol: int = 0
    # coordinates changed per candidate (TuRBO: min(1, 20/d) each); several values split
    # the candidates between them in turn (benchmarks/paper_protocol.py --perturb 20,4)
    perturb: float | tuple[float, ...] = 20.0
    # where a thin feasible region makes most redraws infeasible, fewer coordinates change:
    # after each proposal, when fewer than ``perturb_target`` of the last ``perturb_window``
    # proposals were feasible the count is divided by ``perturb_step``, otherwise it is
    # multiplied by it back up to ``perturb`` (at least one coordinate; 0: a fixed count).
    # Where most proposals are feasible nothing changes.
    perturb_target: float = 0.0
    perturb_step: float = 1.2
    perturb_window: int = 10
    points: int = 1000  # candidates drawn in the box per ask
    improvement: float = 1e-3  # a relative gain below this is not a success
    global_search: bool = True  # focus search over the whole space beside the box (False: TuRBO-1)

    def tolerance(self, dim: int) -> int:
        return self.failure_tol or max(4, math.ceil(dim / 4))


@dataclass(frozen=True)
class TrustState:
    """Where the box is: its centre (the incumbent), side length, and its counters."""

    center: np.ndarray | None
    best: float
    length: float
    successes: int
    failures: int
    restarts: int
    scale: float = 1.0  # the share of ``perturb`` the box's candidates change now

    def perturb(self, tr: TrustRegion) -> float | tuple[float, ...]:
        """The coordinates each candidate changes now (``tr.perturb`` scaled, at least 1)."""
        if isinstance(tr.perturb, tuple):
            return tuple(max(1.0, p * self.scale) for p in tr.perturb)
        return max(1.0, tr.perturb * self.scale)


def trust_state(trials: list[Trial], tr: TrustRegion, dim: int) -> TrustState:
    """The trust region after ``trials`` (lies of a batch excluded), folded in order."""
    center, best = None, math.inf
    length, succ, fail, restarts = tr.length_init, 0, 0, 0
    tol = tr.tolerance(dim)
    lowest = 1.0 / max(np.max(tr.perturb), 1.0)  # the scale at which one coordinate changes
    scale, recent = 1.0, []
    for t in trials:
        if t.phase == "lie":
            continue
        if center is None:  # the box starts at the first feasible point
            if t.feasible:
                center, best = np.asarray(t.x, float), t.cost
            continue
        if tr.perturb_target > 0 and t.phase != "initial":  # the optimizer's own proposals
            recent = (recent + [t.feasible])[-tr.perturb_window:]
            thin = (len(recent) == tr.perturb_window
                    and sum(recent) < tr.perturb_target * tr.perturb_window)
            scale = (max(lowest, scale / tr.perturb_step) if thin
                     else min(1.0, scale * tr.perturb_step))
        better = t.feasible and t.cost < best - tr.improvement * abs(best)
        if t.feasible and t.cost < best:
            center, best = np.asarray(t.x, float), t.cost
        if better:
            succ, fail = succ + 1, 0
        else:
            succ, fail = 0, fail + 1
        if succ >= tr.success_tol:
            length, succ = min(2.0 * length, tr.length_max), 0
        elif fail >= tol:
            length, fail = length / 2.0, 0
            if length < tr.length_min:
                length, restarts = tr.length_init, restarts + 1
    return TrustState(center, best, length, succ, fail, restarts, scale)


def log_p_feasible(mu_m: np.ndarray, sigma_m: np.ndarray, sigma_min: float = SIGMA_MIN_M) -> np.ndarray:
    """log P(margin >= 0) for a margin ~ N(mu_m, sigma_m) (m, or the model's scale); the
    floor on sigma keeps agreeing trees from claiming certainty."""
    return norm.logcdf(np.asarray(mu_m, float) / np.maximum(np.asarray(sigma_m, float), sigma_min))


def constrained_value(a: np.ndarray, log_p: np.ndarray) -> np.ndarray:
    """``log(a x P)``: the acquisition ``a`` (>= 0) weighted by the probability of
    feasibility, in logs so that a region far from feasible still ranks."""
    return np.log(np.maximum(np.asarray(a, float), 1e-300)) + np.asarray(log_p, float)


def best_constrained(C: np.ndarray, a: np.ndarray, log_pf, seen: _Seen,
                     gamma: float = 1.0) -> np.ndarray:
    """``log a + gamma log P`` where it can decide the arg-max, ``-inf`` elsewhere.

    Since ``P <= 1`` and ``gamma >= 0``, ``log a`` bounds ``log(a P^gamma)`` from above:
    candidates are visited in
    decreasing ``a``, a chunk at a time, and the margin forest is asked only until the best
    new candidate's value beats the next bound. The arg-max (and its value) is that of the
    full computation; evaluated points are excluded as everywhere else.
    """
    la = np.log(np.maximum(np.asarray(a, float), 1e-300))
    out = np.full(len(C), -np.inf)
    order = np.argsort(-la, kind="stable")
    best, start, size = -np.inf, 0, _Seen.CHUNK
    while start < len(order) and la[order[start]] > best:
        idx = order[start:start + size]
        new = np.array([np.round(r, 9).tobytes() not in seen.keys for r in C[idx]])
        if new.any():
            idx = idx[new]
            v = la[idx] + gamma * log_pf(C[idx])
            out[idx] = v
            best = max(best, float(v.max()))
        start, size = start + size, 2 * size
    return out


RULES = ("product", "threshold", "svm")


@dataclass(frozen=True)
class Feasibility:
    """How feasibility enters the acquisition ``a`` (EI, AEI or LCB's improvement).

    ``rule``:

    - ``"product"``: ``a P^gamma`` with ``P`` from the margin forest; ``gamma = 1`` is
      constrained EI, ``gamma < 1`` discounts less where the optimum sits on the
      boundary (``P`` about 0.5 there).
    - ``"threshold"``: ``a`` among the candidates with ``P >= p_min``; when none is, the
      candidate with the largest ``P``.
    - ``"svm"``: the paper's SVM region as that filter, no margin model (with the trust
      region: the trust region's share of the method alone).
    """

    rule: str = "product"
    gamma: float = 1.0
    p_min: float = 0.5

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"unknown feasibility rule {self.rule!r}; expected one of {', '.join(RULES)}")
        if not (self.gamma >= 0.0 and 0.0 < self.p_min < 1.0):
            raise ValueError(f"need gamma >= 0 and 0 < p_min < 1, got {self.gamma}, {self.p_min}")


class MarginModel:
    """A random forest on the worst check margin of every completed evaluation (as many
    trees as the cost forest: with half as many, the first two Net3 designs of the
    paper's protocol ended at 218.98 and 300.09 EUR/day; with as many, design 0 reached
    205.33, the best any method found).

    Its trees see every evaluation (no bootstrap), so at an evaluated point each predicts
    that point's margin: a feasible point is predicted feasible (P >= 0.5) whatever its
    neighbours. With bootstrap samples a third of the trees left it out and predicted
    its infeasible neighbours: on an 11-pump network today's own point got P = 0.26-0.31
    and no proposal of 200 passed P >= 0.5. The target is ``asinh(margin / 0.1 m)``.
    """

    def __init__(self, n_trees: int, seed: int, calibrated: bool = True) -> None:
        # calibrated=False: the earlier model (bootstrap samples, margins in metres), kept
        # to compare with (ConstrainedSMBO's fallback="global")
        self.calibrated = calibrated
        self.scale = MARGIN_SCALE_M if calibrated else 1.0
        self.forest = ForestSurrogate(n_trees, seed=seed, bootstrap=not calibrated)

    def fit(self, X: np.ndarray, margin: np.ndarray) -> "MarginModel":
        m = np.asarray(margin, float)
        self.forest.fit(X, np.arcsinh(m / self.scale) if self.calibrated else m)
        return self

    def log_p_feasible(self, C: np.ndarray) -> np.ndarray:
        """log P(margin >= 0) at each candidate (log: far outside it still ranks)."""
        return log_p_feasible(*self.forest.predict(C), sigma_min=SIGMA_MIN_M / self.scale)


class ConstrainedSMBO(_AskTell):
    """RF-SMBO with a learned margin model (``[optimizer] method = "constrained"``).

    Parameters
    ----------
    space : the search space (discrete grid or relaxed box).
    acquisition : an acquisition object or its name (``ei``, ``aei``, ``lcb``).
    seed : the run's seed.
    initial : the initial design (LHS, plus warm-start points such as today's control).
    n_trees, lcb_beta, aei_noise, focus : as for :class:`~wdn_control.optimize.optimizer.SMBO`.
    trust : the trust region's settings; ``None`` (the default) searches with focus search alone.
    feasibility : how the probability of feasibility weighs the acquisition.
    fallback : where the feasibility model passes no candidate, or calls the best feasible
        point infeasible: ``local`` (the default: a move of one or two thresholds around
        that point, :meth:`_fallback`) or ``global`` (the earlier behaviour, kept for
        comparison: the most likely feasible point of the whole space, no check of the
        model against the incumbent, and the earlier margin model, on bootstrap samples).
    """

    def __init__(self, space: SearchSpace, acquisition: str | Acquisition, seed: int,
                 initial: list[np.ndarray], n_trees: int = 100, lcb_beta: float | None = None,
                 aei_noise: float = 1e-6, focus: FocusSearch = FocusSearch(),
                 trust: TrustRegion | None = None,
                 feasibility: Feasibility = Feasibility("threshold", p_min=0.5),
                 fallback: str = "local") -> None:
        super().__init__(space, seed, initial)
        self._model_settings(acquisition, n_trees, lcb_beta, aei_noise, focus)
        self.trust = trust
        self.feasibility = feasibility
        if fallback not in ("local", "global"):
            raise ValueError(f"unknown fallback {fallback!r}; expected local or global")
        self.fallback = fallback

    def _margins(self) -> tuple[np.ndarray, np.ndarray]:
        """Points and margins the margin model learns from (lies and unknowns left out)."""
        rows = [(t.x, t.margin) for t in self.history.trials
                if t.phase != "lie" and math.isfinite(t.margin)]
        if not rows:
            return np.empty((0, self.space.dim)), np.empty(0)
        return np.array([r[0] for r in rows], float), np.array([r[1] for r in rows], float)

    def ask(self) -> Proposal:
        if (p := self._design_point()) is not None:
            return p
        rng = self._rng()
        X, y, feas = self.history.arrays()
        seen = _Seen(X)
        rule = self.feasibility.rule
        seeds = rng.integers(2**31 - 1, size=2)
        if rule == "svm":
            region = FeasibleRegion(self.space.space.lower_bounds,
                                    self.space.space.upper_bounds).fit(X, feas)
            log_pf = None
        else:
            Xm, m = self._margins()
            # until an infeasible point is seen, every point counts as feasible (log P = 0)
            log_pf = (MarginModel(self.n_trees, int(seeds[0]), self.fallback == "local")
                      .fit(Xm, m).log_p_feasible
                      if len(m) and (m < 0).any() else (lambda C: np.zeros(len(C))))
        if not feas.any():
            if log_pf is None:
                note = "no feasible evaluation yet: exploring far from the infeasible ones"
                f = lambda C: seen.first_new(C, novelty(self.space, C, X))  # noqa: E731
            else:
                note = "no feasible evaluation yet: maximising the probability of feasibility"
                f = lambda C: seen.first_new(C, log_pf(C))  # noqa: E731
            log.info(note)
            x, v = self._maximize(f, rng, None)
            return Proposal(x, "explore", v, note)
        model = ForestSurrogate(self.n_trees, seed=int(seeds[1])).fit(X[feas], y[feas])
        mu_f, sd_f = model.predict(X[feas])
        ref = self.acquisition.reference(mu_f, sd_f, y[feas])
        best = float(y[feas].min())
        x_best = X[feas][int(np.argmin(y[feas]))]
        lcb = isinstance(self.acquisition, LowerConfidenceBound)
        floor = math.log(self.feasibility.p_min) - 1e-12
        if rule == "svm":
            score = region.score
        else:  # the threshold rule's filter; for the product rule, only the incumbent's check
            score = lambda C: log_pf(C) - floor  # noqa: E731
        gamma = self.feasibility.gamma

        def acq(C: np.ndarray) -> np.ndarray:
            mu, sd = model.predict(C)
            if lcb:  # the bound's improvement over the incumbent, >= 0 like EI's
                return np.maximum(0.0, best - (mu - self.acquisition.beta * sd))
            return self.acquisition(mu, sd, ref)

        def f(C: np.ndarray) -> np.ndarray:
            a = acq(C)
            if rule == "product":
                return best_constrained(C, a, log_pf, seen, gamma)
            return seen.first_new(C, a, score)

        local = self.fallback == "local"
        if local and score(x_best[None, :])[0] <= 0:  # the model calls a feasible evaluation infeasible
            return self._fallback(x_best, acq, log_pf, seen, rng,
                                  "fallback: the feasibility model calls the best feasible point infeasible")
        state = trust_state(self.history.trials, self.trust, self.space.dim) if self.trust else None
        x, v = self._maximize(f, rng, state)
        note = ("" if state is None else f"trust region {state.length:.3g}"
                + ("" if state.scale == 1.0 else f", {state.scale:.2g} of its perturb")
                + (", from the box" if self._from_box else ", from focus search"))
        if not np.isfinite(v) and local:  # a hard rule with no candidate passing it
            return self._fallback(x_best, acq, log_pf, seen, rng,
                                  "fallback: no candidate predicted feasible")
        if not np.isfinite(v):
            note = "no candidate predicted feasible: taking the most likely feasible one"
            log.info(note)
            g = score if log_pf is None else log_pf
            x, v = self._maximize(lambda C: seen.first_new(C, g(C)), rng, state)
            return Proposal(x, "explore", v, note)
        return Proposal(x, "trust" if self._from_box else "smbo", v, note)

    def _fallback(self, center: np.ndarray, acq, log_pf, seen: _Seen, rng: np.random.Generator,
                  why: str) -> Proposal:
        """Where the feasibility model is wrong about its own data or passes nothing: the
        compass search's next poll around the best feasible point (its untried moves of
        one threshold at the step in play: :func:`~wdn_control.optimize.local.compass_poll`),
        the move the cost model values most (its acquisition, times the margin model's P
        where there is one: its ranking still counts where its level does not); where
        every single move is known, moves of two or so thresholds.
        """
        sp = self.space
        poll = compass_poll(sp, self.history.trials, STEPS, range(sp.dim), seen)
        C = poll[1] if poll is not None else sp.neighbours(center[None, :], FALLBACK_POINTS, rng, moves=2.0)
        rank = np.log(np.maximum(acq(C), 1e-300))
        if log_pf is not None:
            rank = rank + log_pf(C)
        v = seen.first_new(C, rank)
        i = int(np.argmax(v))
        if not np.isfinite(v[i]):  # every move near it is known: the best unknown point
            x, val = self.focus.maximize(lambda D: seen.first_new(D, acq(D)), sp, rng)
            log.info("%s; every move near the incumbent is known", why)
            return Proposal(x, "fallback", val, why + "; every move near the best point is known")
        log.info(why)
        return Proposal(C[i].copy(), "fallback", float(v[i]), why + ": a local move")

    def _maximize(self, f, rng: np.random.Generator, state: TrustState | None) -> tuple[np.ndarray, float]:
        """The best of focus search (global) and the trust region's candidates (which of
        the two won is left in ``_from_box`` for the proposal's note)."""
        self._from_box = False
        boxed = state is not None and state.center is not None
        if boxed and not self.trust.global_search:  # the box alone, once it has a centre
            x, v = None, -np.inf
        else:
            x, v = self.focus.maximize(f, self.space, rng)
        if boxed:
            C = box_candidates(self.space, state.center, state.length, self.trust.points,
                               state.perturb(self.trust), rng)
            a = f(C)
            i = int(np.argmax(a))
            if a[i] > v or x is None:
                x, v = C[i].copy(), float(a[i])
                self._from_box = True
        return x, v
