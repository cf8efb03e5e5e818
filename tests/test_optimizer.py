"""The optimizer: c2 always holds, focus search finds known optima, SMBO improves on the
demo and its result is confirmed independently; runs are reproducible and resumable."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import forkcli
import numpy as np
import pytest
from conftest import DEMO, shared_folder
from epanet_reference import epanet_energy_report
from hypothesis import given, settings
from hypothesis import strategies as st

from wdn_control.formats.thresholds_csv import read_thresholds_csv
from wdn_control.model.config import Grid, Period, PumpControl
from wdn_control.model.problem import ThresholdSpace
from wdn_control.optimize.maximizer import FocusSearch, LocalSearch
from wdn_control.optimize.methods import make_optimizer
from wdn_control.optimize.optimizer import SMBO, Trial
from wdn_control.optimize.space import SearchSpace

DAY = (Period("day", 6 * 3600, 23 * 3600), Period("night", 23 * 3600, 6 * 3600))


def toy_space(overlap: bool = True) -> ThresholdSpace:
    """Two pumps, day/night; grids overlap so that c2 binds."""
    lo = Grid(2.0, 6.0, 0.5) if overlap else Grid(2.0, 3.0, 0.5)
    return ThresholdSpace((PumpControl("A", "s1", DAY, lo, Grid(3.0, 7.0, 0.5)),
                           PumpControl("B", "s2", DAY, Grid(10.0, 14.0, 0.25), Grid(11.0, 15.0, 0.25))))


def toy_eval(x: np.ndarray) -> tuple[float, bool]:
    """A cheap objective with a hidden constraint: feasible when gaps are wide enough."""
    tau = len(x) // 2
    gap = x[tau:] - x[:tau]
    return float(np.sum((x - 5.0) ** 2) / 10 + np.sum(1.0 / gap)), bool(np.all(gap > 0.9))


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), discrete=st.booleans(), acq=st.sampled_from(["ei", "aei", "lcb", "random"]))
def test_c2_never_violated(seed, discrete, acq):
    space = SearchSpace(toy_space(), discrete)
    # c2 holds by construction: a small forest proposes as validly as the default one
    opt = make_optimizer(space, acq, seed, 6, focus=FocusSearch(60, 2, 2), n_trees=10) if acq != "random" \
        else make_optimizer(space, acq, seed, 6)
    for _ in range(14):
        p = opt.ask()
        assert space.space.satisfies_c2(p.x), p.x
        assert space.space.in_bounds(p.x)
        if discrete:
            assert space.space.on_grid(p.x)
        cost, feas = toy_eval(p.x)
        opt.tell(Trial(tuple(p.x), cost, feas, p.phase))


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 10_000), discrete=st.booleans())
def test_samples_valid(seed, discrete):
    space = SearchSpace(toy_space(), discrete)
    rng = np.random.default_rng(seed)
    for X in (space.lhs(50, rng), space.uniform(50, rng)):
        assert all(space.valid(x) for x in X)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_focus_search_finds_known_optimum_mixed(seed):
    """Pump A on a 0.5 m grid (discrete levels), pump B continuous: a separable quadratic
    whose optimum is a valid grid point for A."""
    whole = (Period("all", 0, 86400),)
    ts = ThresholdSpace((PumpControl("A", "s1", whole, Grid(2.0, 6.0, 0.5), Grid(3.0, 7.0, 0.5)),
                         PumpControl("B", "s2", (Period("all", 0, 86400),), Grid(10.0, 14.0, 0.25),
                                     Grid(11.0, 15.0, 0.25))))
    space = SearchSpace(ts, (True, False))
    target = np.array([4.0, 12.1, 5.0, 12.8])
    assert space.valid(target)

    def f(X):
        return -np.sum((X - target) ** 2, axis=1)

    x, v = FocusSearch(1000, 5, 3).maximize(f, space, np.random.default_rng(seed))
    d = space.coord_discrete
    np.testing.assert_array_equal(x[d], target[d])
    np.testing.assert_allclose(x[~d], target[~d], atol=0.05)


def test_focus_search_shrinks_numeric_ranges_by_half():
    space = SearchSpace(toy_space(), False)
    r0 = space.full_region()
    best = space.lhs(1, np.random.default_rng(0))[0]
    r1 = FocusSearch._shrink(r0, best, space, np.random.default_rng(0))
    w0, w1 = r0.hi - r0.lo, r1.hi - r1.lo
    assert np.all(w1 <= w0 / 2 + 1e-12)
    assert np.all((r1.lo <= best) & (best <= r1.hi))


def test_lhs_initial_design_is_latin():
    """Each lower threshold's LHS strata are all hit once (here: relaxed, 8 points)."""
    space = SearchSpace(toy_space(overlap=False), discrete=False)
    X = space.lhs(8, np.random.default_rng(0))
    sp = space.space
    u = (X[:, 0] - sp.lower_bounds[0]) / (min(sp.upper_bounds[0], sp.upper_bounds[4] - 0.01) - sp.lower_bounds[0])
    assert sorted(np.floor(u * 8).astype(int)) == list(range(8))


@pytest.mark.slow
def test_smbo_beats_random_on_toy():
    """At the same budget and initial design, EI's best is no worse than random search's
    on average over seeds (a cheap check that the model is used: 30 trees, where the
    product's 100 give the same verdict at twice the time, 18.3 and 19.4 against 21.3)."""
    res = {"ei": [], "random": []}
    for seed in range(4):
        for acq in res:
            space = SearchSpace(toy_space(), True)
            opt = make_optimizer(space, acq, seed, 8, **({} if acq == "random" else
                                                         {"focus": FocusSearch(300, 3, 2), "n_trees": 30}))
            best = np.inf
            for _ in range(40):
                p = opt.ask()
                c, f = toy_eval(p.x)
                opt.tell(Trial(tuple(p.x), c, f, p.phase))
                if f:
                    best = min(best, c)
            res[acq].append(best)
    assert np.mean(res["ei"]) <= np.mean(res["random"])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), discrete=st.booleans())
def test_neighbours_valid_and_near(seed, discrete):
    """Local candidates keep c2, the bounds and the grid, and stay near their anchor."""
    space = SearchSpace(toy_space(), discrete)
    rng = np.random.default_rng(seed)
    anchors = space.lhs(3, rng)
    C = space.neighbours(anchors, 40, rng, scale=0.1, moves=2.0)
    assert C.shape == (120, space.dim)
    assert all(space.valid(x) for x in C)
    moved = np.abs(C - np.repeat(anchors, 40, axis=0))
    if discrete:  # at most two levels of the 0.5 m (A) and 0.25 m (B) grids
        assert np.all(moved[:, [0, 1, 4, 5]] <= 1.0 + 1e-9)
        assert np.all(moved[:, [2, 3, 6, 7]] <= 0.5 + 1e-9)
    assert np.mean((moved > 0).sum(axis=1)) <= 3.0  # about two coordinates of eight
    assert np.mean(moved.max(axis=1) > 0) > 0.5  # most candidates move (c2 keeps some)


def test_looks_near_the_feasible_ones_when_the_region_is_thin():
    """One feasible point among many infeasible ones in 8 dimensions: the SVM predicts
    feasible only close to it, and three uniform candidates miss that region; with local
    search the SMBO then maximises the acquisition near the feasible evaluation, where the
    paper's focus search alone (the default) falls back to the classifier's most trusted
    point."""
    space = SearchSpace(toy_space(), False)
    rng = np.random.default_rng(3)
    centre = space.repair(0.5 * (space.space.lower_bounds + space.space.upper_bounds))
    far = space.lhs(30, rng)
    far = far[np.abs(far - centre).max(axis=1) > 1.0]
    trials = [Trial(tuple(centre), 10.0, True, "initial")]
    trials += [Trial(tuple(x), 20.0, False, "initial") for x in far]
    weak = FocusSearch(points=3, maxit=1, restarts=1)
    props = {}
    for name, knobs in (("local", {"local": LocalSearch(points=400)}), ("paper", {})):
        opt = SMBO(space, "ei", 0, [], focus=weak, **knobs)
        for t in trials:
            opt.tell(t)
        props[name] = opt.ask()
    p = props["local"]
    assert p.phase == "smbo" and "near the best feasible" in p.note, p
    assert space.valid(p.x)
    assert np.abs(p.x - centre).max() < 1.0
    assert opt.region.score(np.atleast_2d(p.x))[0] > 0
    assert props["paper"].phase == "explore"


def test_explores_when_nothing_feasible():
    space = SearchSpace(toy_space(), True)
    opt = SMBO(space, "ei", 0, [], focus=FocusSearch(100, 2, 1))
    x0 = space.lhs(3, np.random.default_rng(0))
    for x in x0:
        opt.tell(Trial(tuple(x), float("nan"), False, "initial"))
    p = opt.ask()
    assert p.phase == "explore" and "no feasible evaluation yet" in p.note
    assert space.valid(p.x)


def _cli(*args, **kw):
    env = {**os.environ, "COLUMNS": "200"}
    return forkcli.run([*args], capture_output=True,
                          text=True, env=env, **kw)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """One `optimize` of the demo through the CLI, run once for every worker."""
    def build(d):
        r = _cli("optimize", "--config", str(DEMO), "--budget", "30", "--seed", "3", "--out",
                 str(d / "r"), timeout=600)
        assert r.returncode == 0, r.stderr

    out = shared_folder(tmp_path_factory, "demo_run", build) / "r"
    return out, json.loads((out / "run.json").read_text())


@pytest.mark.slow
def test_demo_run_improves_and_is_confirmed(demo_run, demo_site):
    out, run = demo_run
    assert run["evaluations"] == 40 and len(run["best_seen"]) == 40
    assert run["best"]["feasible"] and run["baseline"]["feasible"]
    assert run["best"]["cost"] < run["baseline"]["cost"]
    assert run["savings"]["per_day"] == pytest.approx(run["baseline"]["cost"] - run["best"]["cost"], abs=1e-3)
    # best seen is the running minimum of the feasible costs in the log
    log = [json.loads(l) for l in (out / "evaluations.jsonl").read_text().splitlines()]
    assert [r["i"] for r in log] == list(range(40))
    for rec in log:
        assert set(rec) >= {"x", "cost", "feasible", "reasons", "wall_s", "phase"}
        assert rec["feasible"] or rec["reasons"]
    running = np.minimum.accumulate([r["cost"] if r["feasible"] else np.inf for r in log])
    np.testing.assert_allclose([np.inf if v is None else v for v in run["best_seen"]], running)
    # independently: EPANET 2.3's report on the exported INP, and a fresh evaluator on the
    # thresholds read back from the SCADA export
    ref = run["best"]["per_scenario"][0]
    assert epanet_energy_report(out / "rules.inp").total_cost == pytest.approx(ref["energy_cost"], rel=1e-3)
    from wdn_control.ops.jobs import make_evaluator
    with make_evaluator(demo_site) as ev:
        x = read_thresholds_csv(out / "scada.csv", ev.space)
        again = ev.evaluate(x)
        # run.json keeps costs to 1e-6
        assert again.feasible and again.cost == pytest.approx(run["best"]["cost"], abs=1.5e-6)
        assert [s.scenario for s in again.per_scenario] == [s["name"] for s in run["scenarios"]]


@pytest.mark.slow
def test_same_seed_same_run(demo_run, tmp_path):
    out, run = demo_run
    r = _cli("optimize", "--config", str(DEMO), "--budget", "30", "--seed", "3", "--out",
             str(tmp_path / "again"), timeout=600)
    assert r.returncode == 0, r.stderr
    again = json.loads((tmp_path / "again" / "run.json").read_text())
    assert again["best_seen"] == run["best_seen"]
    assert again["best"]["thresholds"] == run["best"]["thresholds"]


@pytest.mark.slow
def test_ctrl_c_keeps_evaluations_and_resume_finishes(tmp_path):
    out = tmp_path / "r"
    env = {**os.environ, "COLUMNS": "200"}
    # as from a terminal, with Python's KeyboardInterrupt handler: forkcli's child sets it
    # (a shell without job control starts background jobs with SIGINT ignored, and Python
    # then installs none)
    p = forkcli.Popen(["optimize", "--config", str(DEMO), "--budget", "200", "--out", str(out)],
                      env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = out / "evaluations.jsonl"
    t0 = time.time()
    while time.time() - t0 < 120:
        if log.exists() and len(log.read_text().splitlines()) >= 14:
            break
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stderr  # interrupted: what was evaluated is kept
    assert "Traceback" not in stderr
    run = json.loads((out / "run.json").read_text())
    n = len(log.read_text().splitlines())
    assert run["stopped"] == "interrupted" and run["evaluations"] == n >= 14
    # resume to a smaller total: the log grows to exactly initial + budget, no index twice
    r = _cli("optimize", "--config", str(DEMO), "--budget", str(n + 5 - 10), "--out", str(out),
             "--resume", timeout=600)
    assert r.returncode == 0, r.stderr
    idx = [json.loads(l)["i"] for l in log.read_text().splitlines()]
    assert idx == list(range(n + 5))
    run2 = json.loads((out / "run.json").read_text())
    assert run2["resumed_evaluations"] == n and run2["evaluations"] == n + 5


@pytest.mark.slow
def test_output_folder_with_a_log_is_not_overwritten(demo_run):
    out, run = demo_run
    before = (out / "evaluations.jsonl").read_text()
    r = _cli("optimize", "--config", str(DEMO), "--budget", "5", "--out", str(out), timeout=300)
    assert r.returncode == 2 and "--resume" in r.stderr and "Traceback" not in r.stderr
    assert (out / "evaluations.jsonl").read_text() == before


def test_thresholds_csv_with_a_comment_line_and_excel_sep_line(tmp_path):
    """A comment line above the header (an unapproved export's warning, a historian's
    note) and Excel's `sep=;` line are skipped; the values are read as written."""
    sp = toy_space()
    x0 = sp.midpoint()
    body = "\n".join(f"{q.pump};{q.period.name};{str(round(x0[j], 2)).replace('.', ',')};"
                     f"{str(round(x0[j + sp.tau], 2)).replace('.', ',')}" for j, q in enumerate(sp.pairs))
    p = tmp_path / "t.csv"
    p.write_text("sep=;\n# exported by hand for a review\npump;period;on_below_m;off_above_m\n" + body + "\n")
    assert read_thresholds_csv(p, sp) == pytest.approx(np.round(x0, 2))


def test_formula_like_ids_round_trip_through_scada_csv(tmp_path):
    """Pump and period ids that a spreadsheet would run (`=`, `+`, `-`, `@`): scada.csv
    writes them with a leading ', and the SCADA reader reads the ids back."""
    from wdn_control.export.scada import scada_csv
    from wdn_control.records.run import ResultRecord, RunRecord, ThresholdRecord

    ids = ["=HYPERLINK(\"x\")", "@Pump-1", "+P", "-P"]
    pumps = tuple(PumpControl(i, "J1", (Period("all", 0, 86400),), Grid(1.0, 5.0, 0.5), Grid(2.0, 6.0, 0.5))
                  for i in ids)
    sp = ThresholdSpace(pumps)
    th = tuple(ThresholdRecord(i, "all", "J1", "00:00", "24:00", 2.0 + k * 0.5, 4.0 + k * 0.5)
               for k, i in enumerate(ids))
    best = ResultRecord("optimised", 10.0, True, 1.0, "mean", (), th)
    run = RunRecord("net.inp", "h", "2026-12-20T00:00:00Z", "", "discrete", "ei", 1, "=EUR", (),
                    "mean", (), replace_label(best, "current"), best, None, site="@site")
    text = scada_csv(run, "m")
    cells = [c for line in text.splitlines()[1:] for c in line.split(",")]
    assert not any(c.startswith(("=", "+", "-", "@")) for c in cells), text
    p = tmp_path / "scada.csv"
    p.write_text(text)
    x = read_thresholds_csv(p, sp)
    assert list(x[:4]) == [2.0, 2.5, 3.0, 3.5] and list(x[4:]) == [4.0, 4.5, 5.0, 5.5]


def replace_label(r, label):
    from dataclasses import replace
    return replace(r, label=label)
