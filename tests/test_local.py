"""Local search: the moves by hand, the compass search on a known function, its resume,
and where every proposal came from, counted in ``run.json``."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from wdn_control.model.config import DEFAULT_PERIODS, Grid, PumpControl
from wdn_control.model.problem import ThresholdSpace
from wdn_control.optimize.local import CompassSearch, coordinate_moves
from wdn_control.optimize.optimizer import Trial
from wdn_control.optimize.sources import count_sources, describe_sources
from wdn_control.optimize.space import SearchSpace


def _space(n_pumps: int = 1, band: float = 0.0) -> SearchSpace:
    pumps = tuple(PumpControl(f"P{i}", f"S{i}", DEFAULT_PERIODS[:1], Grid(0.0, 3.0, 0.5),
                              Grid(0.5, 4.0, 0.5), min_band_m=band) for i in range(n_pumps))
    return SearchSpace(ThresholdSpace(pumps), True)


def test_coordinate_moves_by_hand():
    """(1.0, 2.0) on 0.5-m grids, ON 0-3 m and OFF 0.5-4 m: one level down and up in each
    threshold; at two levels ON 2.0 would reach OFF 2.0 and OFF 1.0 would reach ON 1.0,
    so c2 repairs OFF to the first level above ON (2.5 and 1.5)."""
    sp = _space()
    got = coordinate_moves(sp, np.array([1.0, 2.0]), 1).tolist()
    assert got == [[0.5, 2.0], [1.5, 2.0], [1.0, 1.5], [1.0, 2.5]]
    got = coordinate_moves(sp, np.array([1.0, 2.0]), 2).tolist()
    assert got == [[0.0, 2.0], [2.0, 2.5], [1.0, 1.5], [1.0, 3.0]]
    assert coordinate_moves(sp, np.array([1.0, 2.0]), 9).tolist() == []


def _bowl(x: np.ndarray) -> tuple[float, bool, float]:
    """Cost (x - (2.5, 3.5))^2 summed; safe where every OFF threshold is at least 1.5."""
    target = np.array([2.5, 2.5, 3.5, 3.5])
    margin = float(min(x[2:]) - 1.5)
    return float(((x - target) ** 2).sum()), margin >= 0, margin


def _run(opt, n: int) -> list[Trial]:
    for _ in range(n):
        p = opt.ask()
        c, ok, m = _bowl(p.x)
        opt.tell(Trial(tuple(p.x), c, ok, p.phase, margin=m))
    return opt.history.trials


def test_compass_search_reaches_the_optimum_from_todays_point_and_resumes_exactly():
    sp = _space(2)
    today = np.array([0.5, 1.0, 2.0, 2.5])
    trials = _run(CompassSearch(sp, 3, [today]), 60)
    best = min(t.cost for t in trials if t.feasible)
    assert best == pytest.approx(0.0)  # (2.5, 2.5, 3.5, 3.5) is on the grid
    assert {t.phase for t in trials[1:]} == {"local"}
    assert all(sp.valid(np.array(t.x)) for t in trials)
    assert len({t.x for t in trials}) == len(trials)  # never the same point twice
    # a resumed search told the first 25 proposes what the uninterrupted one did next
    again = CompassSearch(sp, 3, [today])
    for t in trials[:25]:
        again.tell(t)
    assert tuple(again.ask().x) == trials[25].x


def _bowl_and_idle_pump(x: np.ndarray) -> tuple[float, bool, float]:
    """A bowl on pumps 0 and 1 centred off the grid (so that no two of its points tie, as
    two different switchings of a network do not); pump 2's thresholds switch nothing
    (a pump that never starts): its moves leave the cost where it was."""
    target = np.array([2.3, 2.3, 3.3, 3.3])
    margin = float(min(x[2:4]) - 1.5)
    return float(((x[:4] - target) ** 2).sum()), margin >= 0, margin


def test_inert_moves_by_hand():
    """From (1, 2): a move of ON down that leaves the cost is inert, a move of OFF up that
    changes it is not; from the new incumbent, ON down's latest move (changed) wins."""
    from wdn_control.optimize.local import inert_moves

    sp = _space()
    t = [Trial((1.0, 2.0), 5.0, True, "initial"), Trial((0.5, 2.0), 5.0, True, "local"),
         Trial((1.0, 2.5), 4.0, True, "local"), Trial((1.0, 3.0), 4.0, True, "local"),
         Trial((1.0, 3.5), 9.0, False, "local")]
    assert inert_moves(sp, t[:3]) == {(0, -1)}
    assert inert_moves(sp, t[:4]) == {(0, -1), (1, 1)}  # OFF up again, from (1, 2.5): inert
    assert inert_moves(sp, t) == {(0, -1)}  # and by two steps from there: infeasible
    lie = [*t[:2], Trial((1.5, 2.0), 5.0, True, "lie")]
    assert inert_moves(sp, lie) == {(0, -1)}  # a batch's lie is no evaluation


def test_inert_thresholds_are_polled_last_and_none_is_left_out():
    """With a pump whose thresholds switch nothing, the default's compass (inert moves
    after every other move) reaches the best point the ``local`` peer reaches, in fewer
    evaluations (the peer polls the idle pump's moves in its order); both end with every
    move of one threshold around their best evaluated, none left out."""
    from wdn_control.optimize.local import compass_poll
    from wdn_control.optimize.optimizer import _Seen

    sp = _space(3)
    today = np.array([0.5, 1.0, 2.0, 2.5, 1.0, 2.0])

    def run(opt, n=120):
        for _ in range(n):
            p = opt.ask()
            c, ok, m = _bowl_and_idle_pump(p.x)
            opt.tell(Trial(tuple(p.x), c, ok, p.phase, margin=m))
        return opt.history.trials

    def first_best(trials):
        best = min(t.cost for t in trials if t.feasible)
        return best, next(i for i, t in enumerate(trials) if t.feasible and t.cost == best)

    for seed in (1, 2, 3):
        plain = CompassSearch(sp, seed, [today])
        ordered = CompassSearch(sp, seed, [today], inert_last=True)
        a, b = run(plain), run(ordered)
        (best_a, at_a), (best_b, at_b) = first_best(a), first_best(b)
        assert best_b <= best_a and at_b < at_a, (seed, best_a, at_a, best_b, at_b)
        for opt, trials in ((plain, a), (ordered, b)):
            assert compass_poll(sp, trials, opt.steps, opt.order, _Seen(np.array([t.x for t in trials]))) is None
            assert len({t.x for t in trials}) == len(trials)  # never twice
        # its order is read from the history alone: told any prefix, a new one proposes
        # what the uninterrupted one did next
        for k in (7, 30, 61):
            again = CompassSearch(sp, seed, [today], inert_last=True)
            for t in b[:k]:
                again.tell(t)
            assert tuple(again.ask().x) == b[k].x, (seed, k)


def test_sources_are_counted_and_named():
    c = count_sources(["initial"] * 11 + ["smbo"] * 3 + ["fallback"] * 1)
    assert c == {"initial": 11, "smbo": 3, "fallback": 1}
    assert describe_sources(c) == "cost model 3 (75 %), fallback: local moves 1 (25 %)"
    assert describe_sources({"initial": 4}) == "no proposal beyond the initial design"


@pytest.mark.slow
@pytest.mark.parametrize("method", ["local", "auto"])
def test_run_json_counts_where_proposals_came_from(demo_site, tmp_path, method):
    """A short demo run: every evaluation's source is counted in run.json, the counts add
    up to the evaluations, and the local search spends no evaluation on random points."""
    from wdn_control.ops.jobs import optimize_folder, plan_of

    plan = plan_of(demo_site, budget=4, seed=1)
    plan = replace(plan, optimizer=replace(plan.optimizer, method=method, initial_design=5))
    out = tmp_path / method
    optimize_folder(demo_site, out, plan)
    run = json.loads((out / "run.json").read_text())
    src = run["proposal_sources"]
    assert sum(src.values()) == run["evaluations"] == 5 + 4
    if method == "local":
        # no today's point on the demo (pump 10 runs on a clock): the design, then moves
        assert run["optimizer"] == "local" and src == {"initial": 5, "local": 4}
    else:
        # the default on 8 thresholds: the compass from the design's best first
        assert run["optimizer"] == "local, then constrained (threshold rule)"
        assert src == {"initial": 5, "local": 4}
    rows = [json.loads(ln) for ln in (out / "evaluations.jsonl").read_text().splitlines()]
    assert count_sources(r["phase"] for r in rows) == src


def test_local_then_model_is_the_compass_until_its_moves_run_out_then_takes_turns():
    """``local-then-model`` on the bowl: while the compass has a move of one threshold left
    around its incumbent, it proposes the compass's own (the same seed, the same moves), so
    its best there is local search's; once none is left (at the bowl's optimum) the rest
    of the design is evaluated, then the model and the compass's moves of two or three
    thresholds take turns, every point new, and a resumed run proposes what the
    uninterrupted one did."""
    from wdn_control.optimize.local import compass_poll
    from wdn_control.optimize.methods import make_optimizer
    from wdn_control.optimize.optimizer import _Seen

    sp = _space(2)
    today = np.array([0.5, 1.0, 2.0, 2.5])

    def hybrid():
        return make_optimizer(sp, "ei", 3, 4, [today], method="local-then-model", cap=12, n_trees=10)

    compass = CompassSearch(sp, 3, [today], inert_last=True)  # the default's compass
    local = _run(compass, 60)
    trials = _run(hybrid(), 60)
    k = next(i for i, t in enumerate(trials) if i and t.phase == "initial")  # the hand-over
    assert k > 12  # the cap does not stop a compass that still has moves
    assert [t.x for t in trials[:k]] == [t.x for t in local[:k]]  # the compass, move for move
    assert {t.phase for t in trials[1:k]} == {"local"}
    seen = _Seen(np.array([t.x for t in trials[:k]]))
    assert compass_poll(sp, trials[:k], compass.steps, compass.order, seen) is None  # none left
    assert min(t.cost for t in trials[:k] if t.feasible) == pytest.approx(0.0)
    after = [t.phase for t in trials[k:]]
    assert after[:4] == ["initial"] * 4 and set(after[4:]) <= {"smbo", "fallback", "local"}
    assert {"smbo", "fallback"} & set(after[4:]) and "local" in after[4:]  # both take turns
    assert len({t.x for t in trials}) == len(trials)
    again = hybrid()
    for t in trials[:k + 7]:
        again.tell(t)
    assert tuple(again.ask().x) == trials[k + 7].x
