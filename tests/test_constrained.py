"""The constrained optimizer: constrained acquisition, margin model, trust region, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from wdn_control.model.config import DEFAULT_PERIODS, Grid, PumpControl
from wdn_control.model.problem import ThresholdSpace
from wdn_control.optimize.acquisition import expected_improvement
from wdn_control.optimize.constrained import (
    ConstrainedSMBO,
    TrustRegion,
    box_candidates,
    constrained_value,
    log_p_feasible,
    trust_state,
)
from wdn_control.optimize.maximizer import FocusSearch
from wdn_control.optimize.optimizer import Trial
from wdn_control.optimize.space import SearchSpace


def space_of(n_pumps: int = 1, discrete: bool = False, periods=DEFAULT_PERIODS[:1]) -> SearchSpace:
    pumps = tuple(PumpControl(f"P{i}", f"S{i}", periods, Grid(0.0, 10.0, 0.5), Grid(0.0, 10.0, 0.5))
                  for i in range(n_pumps))
    return SearchSpace(ThresholdSpace(pumps), discrete)


def test_constrained_ei_by_hand_prefers_the_likely_feasible_point():
    """Point A has the larger EI but is probably infeasible; B has less EI and is probably
    feasible: EI x P ranks B first, as computed by hand."""
    best = 10.0
    mu, sd = np.array([7.0, 9.0]), np.array([1.0, 1.0])
    ei = expected_improvement(mu, sd, best)
    z = (best - mu) / sd  # by hand: EI = (y* - mu) Phi(z) + sd phi(z)
    assert ei == pytest.approx((best - mu) * norm.cdf(z) + sd * norm.pdf(z))
    assert ei[0] > ei[1]
    mu_m, sd_m = np.array([-1.0, 1.0]), np.array([0.5, 0.5])  # margins, m
    lp = log_p_feasible(mu_m, sd_m)
    assert np.exp(lp) == pytest.approx(norm.cdf(mu_m / sd_m))  # P(A) = 0.023, P(B) = 0.977
    v = constrained_value(ei, lp)
    assert np.exp(v) == pytest.approx(ei * norm.cdf(mu_m / sd_m))
    assert v[1] > v[0]


def test_2d_ask_stays_on_the_feasible_side_of_a_learned_boundary():
    """A 2-D pair (on_below, off_above) whose feasible side is off_above >= 6 m: after a
    dozen evaluations with their margins, the next point is predicted feasible there."""
    sp = space_of()
    rng = np.random.default_rng(0)
    X = sp.uniform(16, rng)
    opt = ConstrainedSMBO(sp, "ei", 3, [], n_trees=50, focus=FocusSearch(200, 2, 1))
    for x in X:
        margin = x[1] - 6.0
        opt.tell(Trial(tuple(x), float(x[0] + 10 - x[1]), bool(margin >= 0), "initial",
                       margin=float(margin)))
    for _ in range(3):
        p = opt.ask()
        assert sp.valid(p.x) and p.x[1] >= 5.5, p.x
        opt.tell(Trial(tuple(p.x), float(p.x[0] + 10 - p.x[1]), bool(p.x[1] >= 6), "smbo",
                       margin=float(p.x[1] - 6)))


def _t(cost: float, feasible: bool = True, x=(1.0, 2.0)) -> Trial:
    return Trial(tuple(x), cost, feasible, "smbo", margin=1.0 if feasible else -1.0)


def test_trust_region_grows_shrinks_and_restarts():
    tr = TrustRegion(length_init=0.8, length_min=0.1, length_max=1.6, success_tol=2, failure_tol=3)
    s = trust_state([_t(10.0)], tr, 2)
    assert s.length == 0.8 and s.best == 10.0 and s.successes == 0  # the first incumbent
    s = trust_state([_t(10.0), _t(9.0), _t(8.0)], tr, 2)  # two successes: doubled
    assert s.length == pytest.approx(1.6) and s.successes == 0
    s = trust_state([_t(10.0), _t(9.0), _t(8.0), _t(7.0), _t(6.0)], tr, 2)
    assert s.length == pytest.approx(1.6)  # capped at length_max
    fails = [_t(10.0)] + [_t(11.0)] * 3  # three failures: halved
    assert trust_state(fails, tr, 2).length == pytest.approx(0.4)
    s = trust_state([_t(10.0)] + [_t(11.0)] * 9, tr, 2)  # 0.8 -> 0.4 -> 0.2 -> 0.1
    assert s.length == pytest.approx(0.1) and s.restarts == 0
    s = trust_state([_t(10.0)] + [_t(11.0, feasible=False)] * 12, tr, 2)  # below min: restart
    assert s.length == pytest.approx(0.8) and s.restarts == 1
    lies = [_t(10.0)] + [Trial((1.0, 2.0), 10.0, True, "lie")] * 12
    assert trust_state(lies, tr, 2).length == 0.8  # a batch's lies are not failures
    assert trust_state([_t(10.0, feasible=False)], tr, 2).center is None  # no incumbent
    assert TrustRegion().tolerance(48) == 12 and TrustRegion().tolerance(8) == 4


def test_perturb_count_shrinks_only_where_few_proposals_are_feasible():
    """With ``perturb_target`` the count is divided by ``perturb_step`` after each proposal
    that leaves fewer than the target of the last ``perturb_window`` feasible, and
    multiplied back otherwise; between one coordinate and ``perturb``. The initial design
    and a batch's lies do not count, and where the share holds nothing changes."""
    tr = TrustRegion(perturb=8.0, perturb_target=0.5, perturb_step=2.0, perturb_window=2)
    bad, good = _t(11.0, feasible=False), _t(11.0)
    n = lambda trials: trust_state(trials, tr, 2).perturb(tr)  # noqa: E731
    assert n([bad, _t(10.0), bad]) == 8.0  # the window is not full yet
    assert n([_t(10.0), bad, bad]) == 4.0
    assert n([_t(10.0)] + [bad] * 4) == 1.0  # 8 / 2^3
    assert n([_t(10.0)] + [bad] * 6) == 1.0  # never below one coordinate
    s = trust_state([_t(10.0)] + [bad] * 5 + [good], tr, 2)  # half feasible: back up
    assert s.scale == 0.25 and s.perturb(tr) == 2.0
    assert n([_t(10.0)] + [bad, bad, good, good, good, good]) == 8.0  # capped at perturb
    assert n([_t(10.0)] + [bad, good] * 5) == 8.0  # the share holds: the count never moves
    design = [Trial((1.0, 2.0), 11.0, False, "initial")] * 4
    assert n([_t(10.0)] + design) == 8.0  # the initial design is not the optimizer's
    lies = [Trial((1.0, 2.0), 10.0, False, "lie")] * 4
    assert n([_t(10.0)] + lies) == 8.0
    pair = TrustRegion(perturb=(20.0, 4.0), perturb_target=0.5, perturb_step=2.0,
                       perturb_window=2)
    assert trust_state([_t(10.0)] + [bad] * 3, pair, 2).perturb(pair) == (5.0, 1.0)
    fixed = TrustRegion(perturb=8.0, perturb_window=2)  # target 0: a fixed count
    assert trust_state([_t(10.0)] + [bad] * 9, fixed, 2).perturb(fixed) == 8.0


@pytest.mark.parametrize("discrete", [True, False])
def test_box_candidates_are_valid_and_near_the_incumbent(discrete):
    sp = space_of(6, discrete, DEFAULT_PERIODS)
    rng = np.random.default_rng(4)
    c = sp.uniform(1, rng)[0]
    C = box_candidates(sp, c, 0.2, 300, 4.0, rng)
    assert all(sp.valid(x) for x in C)
    span = sp.space.upper_bounds - sp.space.lower_bounds
    moved = np.abs(C - c) > 1e-9
    assert moved.any(axis=1).mean() > 0.8  # a redrawn grid level may be the same one
    # coordinates stay within the box but where c2's repair had to move a pair apart
    inside = np.abs(C - c) <= 0.1 * span + 0.5 + 1e-9  # half the box, or one grid level
    assert inside.mean() > 0.97
    assert moved.sum(axis=1).mean() < 0.5 * sp.dim  # a few coordinates per candidate


def test_box_candidates_split_between_several_perturb_values():
    """With ``perturb = (dim, 2)`` the even rows redraw every coordinate and the odd rows
    about two (c2's repair may move a partner too); a single value is the old draw."""
    sp = space_of(6, False, DEFAULT_PERIODS)  # 24 continuous coordinates
    c = sp.uniform(1, np.random.default_rng(4))[0]
    C = box_candidates(sp, c, 0.5, 400, (float(sp.dim), 2.0), np.random.default_rng(5))
    assert all(sp.valid(x) for x in C)
    moved = (np.abs(C - c) > 1e-9).sum(axis=1)
    assert moved[0::2].mean() > 0.9 * sp.dim
    assert 1.0 <= moved[1::2].mean() <= 4.0 and moved[1::2].min() >= 1
    one = box_candidates(sp, c, 0.5, 400, 2.0, np.random.default_rng(5))
    assert np.array_equal(one, box_candidates(sp, c, 0.5, 400, (2.0,), np.random.default_rng(5)))
    assert (np.abs(one - c) > 1e-9).sum(axis=1).mean() <= 4.0


@pytest.mark.parametrize("acq,rule,gamma,target", [
    ("ei", "product", 1.0, 0.0), ("aei", "product", 1.0, 0.0), ("lcb", "product", 1.0, 0.0),
    ("ei", "product", 0.25, 0.0), ("ei", "threshold", 1.0, 0.0), ("ei", "svm", 1.0, 0.0),
    ("ei", "svm", 1.0, 1.0)])  # the box's perturb count moved by every infeasible proposal
def test_same_seed_same_run_and_resume_is_exact(acq, rule, gamma, target):
    from wdn_control.optimize.constrained import Feasibility

    sp = space_of(2, True, DEFAULT_PERIODS)
    tr = TrustRegion(points=100, perturb=4.0 if target else 20.0, perturb_target=target,
                     perturb_window=2)

    def f(x):
        m = float(x[4] - 5.0)  # feasible when one off-threshold is high enough
        if target:  # about a third feasible wherever the search goes
            m = 1.0 if round(float(np.sum(x)) * 10) % 3 == 0 else -1.0
        return float(np.sum((x - 4.0) ** 2)), m >= 0, m

    def run(n, told=()):
        init = sp.lhs(5, np.random.default_rng([7, 10**6]))
        opt = ConstrainedSMBO(sp, acq, 7, list(init), n_trees=20, focus=FocusSearch(100, 2, 1),
                              trust=tr, feasibility=Feasibility(rule, gamma))
        for t in told:
            opt.tell(t)
        out = list(told)
        while len(out) < n:
            p = opt.ask()
            c, ok, m = f(p.x)
            t = Trial(tuple(p.x), c, ok, p.phase, margin=m)
            opt.tell(t)
            out.append(t)
        return out

    a, b = run(14), run(14)
    assert [t.x for t in a] == [t.x for t in b]
    resumed = run(14, told=a[:9])
    assert [t.x for t in resumed] == [t.x for t in a]
    assert len({t.x for t in a}) == len(a)  # never the same point twice
    assert all(math.isfinite(t.cost) for t in a)
    if target:  # the count did move during the run (so the resume above replayed it)
        scales = {trust_state(a[:k], tr, sp.dim).scale for k in range(6, len(a) + 1)}
        assert min(scales) < 1.0, scales


def test_branch_and_bound_finds_the_full_arg_max():
    """Asking the margin model only where it can matter gives the arg-max (and value) of
    EI x P computed everywhere, with evaluated points excluded."""
    from wdn_control.optimize.constrained import best_constrained
    from wdn_control.optimize.optimizer import _Seen

    rng = np.random.default_rng(11)
    for trial in range(20):
        C = rng.random((700, 3))
        a = rng.exponential(1.0, 700) * (rng.random(700) < 0.7)
        w = rng.normal(size=3)
        log_pf = lambda X: norm.logcdf(3 * (X @ w))  # noqa: E731
        seen = _Seen(C[rng.choice(700, 25, replace=False)])
        full = constrained_value(a, log_pf(C))
        full[[np.round(r, 9).tobytes() in seen.keys for r in C]] = -np.inf
        got = best_constrained(C, a, log_pf, seen)
        assert int(np.argmax(got)) == int(np.argmax(full))
        assert got.max() == pytest.approx(full.max())


def test_gamma_and_threshold_by_hand():
    """Three candidates, EI 3, 2, 1 and P 0.3, 0.6, 0.9 (computed by hand):
    EI x P = 0.9, 1.2, 0.9 ranks the second first; EI x P^0.25 = 2.22, 1.76, 0.97 ranks the
    first; the threshold P >= 0.5 keeps the second and third and ranks the second (EI 2)."""
    from wdn_control.optimize.constrained import best_constrained
    from wdn_control.optimize.optimizer import _Seen

    C = np.array([[0.0], [1.0], [2.0]])
    a = np.array([3.0, 2.0, 1.0])
    P = np.array([0.3, 0.6, 0.9])
    log_pf = lambda X: np.log(P[X[:, 0].astype(int)])  # noqa: E731
    seen = _Seen(np.empty((0, 1)))
    v1 = best_constrained(C, a, log_pf, seen, 1.0)
    assert int(np.argmax(v1)) == 1 and np.exp(v1.max()) == pytest.approx(1.2)
    v4 = best_constrained(C, a, log_pf, seen, 0.25)
    assert int(np.argmax(v4)) == 0 and np.exp(v4.max()) == pytest.approx(3 * 0.3 ** 0.25)
    floor = math.log(0.5)
    t = seen.first_new(C, a, lambda X: log_pf(X) - floor)
    assert int(np.argmax(t)) == 1 and t.max() == 2.0
    seen2 = _Seen(C[1:2])  # the second already evaluated: the third is the one left
    assert int(np.argmax(seen2.first_new(C, a, lambda X: log_pf(X) - floor))) == 2


def test_feasibility_settings_are_checked():
    from wdn_control.optimize.constrained import Feasibility

    with pytest.raises(ValueError, match="unknown feasibility rule 'svn'"):
        Feasibility("svn")
    with pytest.raises(ValueError, match="0 < p_min < 1"):
        Feasibility("threshold", p_min=1.0)
    with pytest.raises(ValueError, match="gamma >= 0"):
        Feasibility(gamma=-1.0)


def _boundary_opt(feasibility, n=16, seed=3):
    """The 2-D problem of the boundary test (feasible where off_above >= 6 m), told ``n``
    uniform points with their margins."""
    sp = space_of()
    X = sp.uniform(n, np.random.default_rng(0))
    opt = ConstrainedSMBO(sp, "ei", seed, [], n_trees=50, focus=FocusSearch(200, 2, 1),
                          feasibility=feasibility)
    for x in X:
        margin = x[1] - 6.0
        opt.tell(Trial(tuple(x), float(x[0] + 10 - x[1]), bool(margin >= 0), "initial",
                       margin=float(margin)))
    return sp, opt


@pytest.mark.parametrize("rule", ["threshold", "svm"])
def test_hard_rules_propose_inside_the_predicted_feasible_region(rule):
    from wdn_control.optimize.constrained import Feasibility, MarginModel

    sp, opt = _boundary_opt(Feasibility(rule, p_min=0.5))
    for _ in range(3):
        p = opt.ask()
        assert p.phase == "smbo" and sp.valid(p.x)
        X, _, feas = opt.history.arrays()
        if rule == "svm":
            from wdn_control.optimize.feasible_region import FeasibleRegion

            region = FeasibleRegion(sp.space.lower_bounds, sp.space.upper_bounds).fit(X, feas)
            assert region.score(p.x[None, :])[0] > 0
        else:  # P >= 0.5 under a margin forest fitted as ask fits it
            Xm, m = opt._margins()
            seed = int(opt._rng().integers(2**31 - 1, size=2)[0])
            assert MarginModel(50, seed).fit(Xm, m).log_p_feasible(p.x[None, :])[0] >= math.log(0.5) - 1e-9
        assert p.x[1] >= 5.5, p.x
        opt.tell(Trial(tuple(p.x), float(p.x[0] + 10 - p.x[1]), bool(p.x[1] >= 6), "smbo",
                       margin=float(p.x[1] - 6)))


def test_threshold_with_nothing_likely_enough_moves_around_the_feasible_point():
    """One feasible point with margin 0, every other margin -1 m: P is 0.5 at the feasible
    point and below elsewhere, so no candidate reaches p_min = 0.6 and the model fails its
    own feasible point. The proposal is then a local move around that point (phase
    "fallback"), a new valid point that moves one threshold by a compass step (up to 16
    grid levels) or two by one or two levels; the earlier behaviour ("global") maximised P
    over the whole space."""
    from wdn_control.optimize.constrained import Feasibility

    sp = space_of(discrete=True)
    X = sp.uniform(12, np.random.default_rng(1))
    for fallback in ("local", "global"):
        opt = ConstrainedSMBO(sp, "ei", 5, [], n_trees=30, focus=FocusSearch(200, 2, 1),
                              trust=TrustRegion(points=100),
                              feasibility=Feasibility("threshold", p_min=0.6), fallback=fallback)
        for i, x in enumerate(X):
            opt.tell(Trial(tuple(x), 5.0 + i, i == 0, "initial", margin=0.0 if i == 0 else -1.0))
        p = opt.ask()
        assert sp.valid(p.x) and not any(np.allclose(p.x, x) for x in X)
        if fallback == "local":
            assert p.phase == "fallback" and "best feasible point infeasible" in p.note
            moved = np.abs(p.x - X[0]) / 0.5  # grid levels per threshold
            n = int((moved > 1e-9).sum())
            assert (n == 1 and moved.max() <= 16 + 1e-9) or (n == 2 and moved.max() <= 2 + 1e-9)
        else:
            assert p.phase == "explore" and "most likely feasible" in p.note


def test_margin_model_calls_its_feasible_points_feasible():
    """At an evaluated feasible point every tree predicts that point's own margin, so
    P >= 0.5 there however infeasible its neighbours (with bootstrap samples a third of
    the trees leave it out and follow the neighbours)."""
    from wdn_control.optimize.constrained import MarginModel

    rng = np.random.default_rng(3)
    X = rng.uniform(0, 10, (60, 4))
    m = np.where(np.arange(60) % 7 == 0, rng.uniform(0.0, 0.02, 60), rng.uniform(-5.0, -0.5, 60))
    lp = MarginModel(50, 1).fit(X, m).log_p_feasible(X)
    assert np.all(lp[m >= 0] >= math.log(0.5) - 1e-12)
    assert np.all(lp[m < 0] < math.log(0.5))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_thin_region_the_default_finds_cheaper_points_and_the_old_fallback_does_not(seed):
    """Ten pumps (20 thresholds on 0.1-m grids) whose safe region is every threshold within
    2 m of today's control, cheaper as the ON thresholds rise: a box around today's point
    that the 10 design points miss (each of 20 coordinates must fall in it), today's the
    only known safe point. Within 30 evaluations the default (the local fallback: the
    compass's moves around the best safe point) finds cheaper safe points, most of its
    proposals safe; the earlier global fallback ("most likely feasible" over the whole
    space, the bootstrapped margin forest) finds none. In two dimensions the whole space
    is near today's point and both find the way: the collapse needs dimensions."""
    from wdn_control.optimize.constrained import Feasibility
    from wdn_control.optimize.optimizer import initial_design

    pumps = tuple(PumpControl(f"P{i}", f"S{i}", DEFAULT_PERIODS[:1], Grid(0.0, 6.0, 0.1),
                              Grid(0.5, 9.0, 0.1)) for i in range(10))
    sp = SearchSpace(ThresholdSpace(pumps), True)
    today = np.array([3.0] * 10 + [6.0] * 10)

    def run(fallback: str) -> tuple[float, int]:
        opt = ConstrainedSMBO(sp, "ei", seed, initial_design(sp, 10, seed, [today]), n_trees=50,
                              focus=FocusSearch(300, 3, 2), fallback=fallback,
                              feasibility=Feasibility("threshold", p_min=0.5))
        best, safe = math.inf, 0
        for _ in range(41):
            p = opt.ask()  # told with its phase, as the loop does
            x = p.x
            margin = 2.0 - float(np.abs(x - today).max())
            ok = margin >= -1e-9
            cost = 100.0 - float(x[:10].sum())
            opt.tell(Trial(tuple(x), cost, ok, p.phase, margin=margin))
            if ok:
                best, safe = min(best, cost), safe + 1
        return best, safe

    new, old = run("local"), run("global")
    assert new[0] < 70.0 - 2.0 and new[1] >= 15  # today's is 70.0; 30 proposals after the design
    assert old == (pytest.approx(70.0), 1)


def test_make_optimizer_passes_the_feasibility_rule_to_the_constrained_method_only():
    from wdn_control.optimize.constrained import Feasibility
    from wdn_control.optimize.methods import make_optimizer
    from wdn_control.optimize.optimizer import SMBO

    sp = space_of(2, True, DEFAULT_PERIODS)
    c = make_optimizer(sp, "ei", 1, 4, method="constrained", feasibility=Feasibility("svm"),
                       trust=TrustRegion(points=50))
    assert isinstance(c, ConstrainedSMBO) and c.feasibility.rule == "svm" and c.trust.points == 50
    d = make_optimizer(sp, "ei", 1, 4, method="constrained")
    assert d.feasibility == Feasibility("threshold", p_min=0.5) and d.trust is None
    p = make_optimizer(sp, "ei", 1, 4, method="paper", feasibility=Feasibility("svm"),
                       trust=TrustRegion())
    assert isinstance(p, SMBO)


def test_the_site_config_chooses_the_constrained_rule_and_trust_region():
    """``[optimizer] feasibility_rule``, ``p_min`` and ``trust_region`` reach the optimizer
    a run builds (the paper's method ignores them). The default, ``method = "auto"``, is
    ``local-then-model`` from today's control or up to 20 thresholds, else the constrained
    method; its model is always the margin rule, no trust region and the local fallback,
    whatever the site's own ``feasibility_rule`` and ``trust_region`` say."""
    from dataclasses import replace

    from wdn_control.model.config import OptimizerSettings
    from wdn_control.ops.jobs import _optimizer
    from wdn_control.optimize.constrained import Feasibility

    sp = space_of(2, True, DEFAULT_PERIODS)  # 2 pumps x 2 periods x (on, off): 8 coordinates
    o = replace(OptimizerSettings(), method="constrained", feasibility_rule="svm", p_min=0.3,
                trust_region=True)
    c = _optimizer(sp, o, [])
    assert isinstance(c, ConstrainedSMBO)
    assert c.feasibility == Feasibility("svm", 1.0, 0.3) and c.trust == TrustRegion()
    c = _optimizer(sp, replace(o, trust_perturb_target=0.4), [])
    assert c.trust == TrustRegion(perturb_target=0.4)
    assert OptimizerSettings().method == "auto"
    odd = replace(OptimizerSettings(), feasibility_rule="product", trust_region=True)
    from wdn_control.optimize.hybrid import LocalThenModel

    for pumps, dims in ((2, 8), (5, 20), (6, 24), (12, 48)):
        big = space_of(pumps, True, DEFAULT_PERIODS)
        assert big.dim == dims
        today = [big.space.lower_bounds.copy()]
        for settings in (OptimizerSettings(), odd):
            for warm in ([], today):
                d = _optimizer(big, settings, warm)
                if warm or dims <= 20:  # the compass first, the constrained model beside it
                    assert isinstance(d, LocalThenModel) and d.cap == len(warm) + 10 + 100
                    d = d.model
                assert isinstance(d, ConstrainedSMBO) and d.fallback == "local"
                assert d.feasibility == Feasibility("threshold", 1.0, 0.5) and d.trust is None
    # an explicit method is taken as it is, whatever the size
    assert _optimizer(big, replace(OptimizerSettings(), method="paper"), []).__class__.__name__ == "SMBO"


@pytest.mark.parametrize("rule", ["svm", "threshold"])
def test_box_alone_proposes_inside_the_box_once_a_feasible_point_is_known(rule):
    """``TrustRegion(global_search=False)`` (TuRBO-1): with a feasible incumbent every
    proposal comes from the box around it; before one, focus search explores."""
    from wdn_control.optimize.constrained import Feasibility, box

    sp = space_of(3, True, DEFAULT_PERIODS)
    rng = np.random.default_rng(7)
    X = sp.uniform(12, rng)
    tr = TrustRegion(global_search=False, length_init=0.2, points=200)
    opt = ConstrainedSMBO(sp, "ei", 3, [], n_trees=20, trust=tr, feasibility=Feasibility(rule))
    for x in X:  # a bowl, feasible where the first coordinate is low
        ok = x[0] < 6.0
        opt.tell(Trial(tuple(x), float(((x - 5.0) ** 2).sum()), ok, "initial",
                       margin=6.0 - float(x[0])))
    p = opt.ask()
    state = trust_state(opt.history.trials, tr, sp.dim)
    r = box(sp, state.center, state.length)
    assert "from the box" in p.note
    assert np.all(p.x >= r.lo - 0.5 - 1e-9) and np.all(p.x <= r.hi + 0.5 + 1e-9)  # c2's repair: one level
    mixed = ConstrainedSMBO(sp, "ei", 3, [], n_trees=20, trust=TrustRegion(length_init=0.2, points=200),
                            feasibility=Feasibility(rule))
    for t in opt.history.trials:
        mixed.tell(t)
    assert mixed.ask().note.startswith("trust region")  # the mixed search runs too
    blind = ConstrainedSMBO(sp, "ei", 3, [], n_trees=20, trust=tr, feasibility=Feasibility(rule))
    for t in opt.history.trials:  # nothing feasible yet: no box, focus search explores
        blind.tell(Trial(t.x, t.cost, False, "initial", margin=-1.0))
    q = blind.ask()
    assert q.phase == "explore" and q.note.startswith("no feasible evaluation yet")


def test_design_near_today_alternates_close_points_and_the_whole_space():
    """Half the design near today's control: each near point differs from it in one to a
    few thresholds, each by at most an eighth of the range (a box of a quarter) plus what
    c2 repairs; the others an LHS over the whole space. Without a warm point, or at 0, the paper's
    LHS, unchanged."""
    from wdn_control.optimize.optimizer import initial_design

    pumps = tuple(PumpControl(f"P{i}", f"S{i}", DEFAULT_PERIODS[:1], Grid(0.0, 6.0, 0.1),
                              Grid(0.5, 9.0, 0.1)) for i in range(5))
    sp = SearchSpace(ThresholdSpace(pumps), True)
    today = np.array([3.0] * 5 + [6.0] * 5)
    span = sp.space.upper_bounds - sp.space.lower_bounds
    paper = initial_design(sp, 10, 7, [today])
    assert np.array_equal(np.array(paper), np.array(initial_design(sp, 10, 7, [today], near=0.0)))
    assert np.array_equal(np.array(paper[1:]), np.array(initial_design(sp, 10, 7, None, near=0.5)))
    d = initial_design(sp, 10, 7, [today], near=0.5)
    assert len(d) == 11 and np.array_equal(d[0], today)
    near, far = np.array(d[1::2]), np.array(d[2::2])
    assert len(near) == len(far) == 5
    moved = np.abs(near - today) > 1e-9
    assert moved.any(axis=1).all() and (moved.sum(axis=1) <= 5).all()
    assert (np.abs(near - today) <= 0.125 * span + 0.1 + 1e-9).all()  # one level of rounding
    assert (np.abs(far - today) > 0.125 * span + 0.1).any(axis=1).sum() >= 3  # spread wide
    assert all(sp.valid(x) for x in d)
