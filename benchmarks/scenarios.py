"""Robust scenarios: cost of a robust evaluation, and what robustness buys on unseen days.

1. Time of one evaluation over K = 1, 7, 14 scenarios (the last K clean days) on Net3 and
   Net6: the network is opened once, demand patterns change in memory per scenario.
2. Hold-out test on the demo site (Net3): the history is cut at a date; the *robust*
   optimum is learned on 7 representative days of the 28 before the cut (weighted mean
   objective, feasible on all), the *single-day* optimum on the last day before the cut
   alone; both are then evaluated on every held-out day after the cut: cost, and how
   often each is unsafe (infeasible) on a day it did not see.

    python benchmarks/scenarios.py [--budget 100] [--seeds 3]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from wdn_control.model.demand import DemandScenario
from wdn_control.model.site import load_site
from wdn_control.ops.execution import SerialExecutor
from wdn_control.ops.jobs import site_profiles
from wdn_control.optimize.journal import JsonlJournal
from wdn_control.optimize.loop import best_record, run_loop
from wdn_control.optimize.methods import make_optimizer
from wdn_control.optimize.space import SearchSpace
from wdn_control.scenarios.select import build_scenarios, day_patterns
from wdn_control.simulation.evaluator import Evaluator

ROOT = Path(__file__).resolve().parents[1]


def timing(name: str, reps: int) -> list[dict]:
    site = load_site(ROOT / "deployments" / name / "site.toml")
    pr, m = site_profiles(site)
    rows = []
    rng = np.random.default_rng(0)
    for k in (1, 7, 14):
        sc = build_scenarios(pr, m, site.info.patterns, "recent", 28, k)
        with Evaluator(site.cfg, site.info, sc) as ev:
            ev.baseline()
            sp = ev.space
            xs = [sp.repair(rng.uniform(sp.lower_bounds, sp.upper_bounds), True) for _ in range(reps)]
            ts = []
            for x in xs:
                t0 = time.perf_counter()
                ev.evaluate(x)
                ts.append(time.perf_counter() - t0)
        rows.append({"site": name, "scenarios": k, "median_s": statistics.median(ts), "reps": reps})
        print(f"{name:5s} K={k:2d}: {statistics.median(ts) * 1e3:8.1f} ms per robust evaluation", flush=True)
    return rows


def optimum(site, scenarios, budget: int, seed: int, log: Path) -> np.ndarray | None:
    with Evaluator(site.cfg, site.info, scenarios) as ev:
        ev.baseline()
        space = SearchSpace(ev.space, True)
        opt = make_optimizer(space, "ei", seed, 10)
        log.unlink(missing_ok=True)
        out = run_loop(opt, SerialExecutor(ev), JsonlJournal(log, ev.space.names), 10 + budget)
        rec = best_record(out.records)
        return None if rec is None else np.array(rec.trial.x)


def holdout(budget: int, seeds: int, tmp: Path) -> dict:
    site = load_site(ROOT / "deployments" / "demo" / "site.toml")
    pr, m = site_profiles(site)
    n_hold = 14
    upto = len(pr.dates) - n_hold
    train = pr.head(upto)
    robust_set = build_scenarios(train, m, site.info.patterns, "representative", 28, 7)
    last = upto - 1
    single = (DemandScenario(pr.dates[last], 1.0,
                             day_patterns(pr, last, m, site.info.patterns, slice(upto - 28, upto))),)
    window = slice(upto - 28, upto)  # held-out days are scaled with the training window's mean
    held = tuple(DemandScenario(pr.dates[k], 1.0, day_patterns(pr, k, m, site.info.patterns, window))
                 for k in range(upto, len(pr.dates)))
    out = {"train_days": [pr.dates[upto - 28], pr.dates[upto - 1]],
           "held_out_days": [held[0].name, held[-1].name], "budget": budget, "runs": []}
    for seed in range(seeds):
        xr = optimum(site, robust_set, budget, seed, tmp / "r.jsonl")
        xs = optimum(site, single, budget, seed, tmp / "s.jsonl")
        with Evaluator(site.cfg, site.info, held) as ev:
            base = ev.baseline()
            row = {"seed": seed, "baseline_mean_cost": base.cost,
                   "baseline_unsafe_days": sum(not p.feasible for p in base.per_scenario)}
            for name, x in (("robust", xr), ("single_day", xs)):
                if x is None:
                    row[name] = None
                    continue
                r = ev.evaluate(x)
                row[name] = {"mean_cost": float(np.mean([p.cost for p in r.per_scenario])),
                             "unsafe_days": sum(not p.feasible for p in r.per_scenario),
                             "days": len(r.per_scenario)}
        out["runs"].append(row)
        print(json.dumps(row), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", type=int, default=100)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "bench_scenarios.json")
    ap.add_argument("--skip-net6", action="store_true")
    args = ap.parse_args()
    import tempfile

    rows = timing("demo", args.reps * 4)
    if not args.skip_net6:
        rows += timing("net6", args.reps)
    with tempfile.TemporaryDirectory() as tmp:
        ho = holdout(args.budget, args.seeds, Path(tmp))
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": platform.platform(),
                                    "command": "python benchmarks/scenarios.py", "timing": rows,
                                    "holdout": ho}, indent=2))


if __name__ == "__main__":
    main()
