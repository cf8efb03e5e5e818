"""Scale-out: speed-up of local processes and Dask over serial, and what batching costs.

1. One robust evaluation of a candidate over 14 scenarios on Net6 (its scenarios split
   across the workers): serial, 2 local processes, a 2-worker Dask LocalCluster.
2. A whole run on Net6 over K scenarios (default 7), 10 + 200 evaluations, EI: serial
   (q = 1) against 2 workers (q = 2), local processes and Dask.
3. Best seen after 10 + 200 evaluations on the demo (Net3, 7 scenarios) with q = 1, 2, 4
   over a few seeds: is batching (constant liar) costing quality?

    python benchmarks/parallel.py [--scenarios 7] [--seeds 3]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from wdn_control.model.site import load_site
from wdn_control.ops.execution import DaskExecutor, ProcessExecutor, SerialExecutor, job_of
from wdn_control.ops.jobs import site_profiles, site_scenarios
from wdn_control.optimize.journal import JsonlJournal
from wdn_control.optimize.loop import best_record, run_loop
from wdn_control.optimize.methods import make_optimizer
from wdn_control.optimize.space import SearchSpace
from wdn_control.scenarios.select import build_scenarios
from wdn_control.simulation.evaluator import Evaluator

ROOT = Path(__file__).resolve().parents[1]
NET6 = ROOT / "deployments" / "net6" / "site.toml"
DEMO = ROOT / "deployments" / "demo" / "site.toml"


def recent(site, k):
    pr, mapping = site_profiles(site)
    return build_scenarios(pr, mapping, site.info.patterns, "recent", 28, k)


def executors(ev, job, workers=2):
    yield "serial", SerialExecutor(ev)
    yield "processes", ProcessExecutor(job, workers)
    yield "dask", DaskExecutor(job, workers)


def robust_eval(reps: int) -> list[dict]:
    site = load_site(NET6)
    sc = recent(site, 14)
    rows = []
    with Evaluator(site.cfg, site.info, sc) as ev:
        ev.baseline()
        sp = ev.space
        rng = np.random.default_rng(0)
        xs = [sp.repair(rng.uniform(sp.lower_bounds, sp.upper_bounds), True) for _ in range(reps + 1)]
        job = job_of(ev)  # what a run gives its workers
        ref = None
        for name, ex in executors(ev, job):
            try:
                ex.evaluate_batch([xs[0]])  # workers open their projects
                ts = []
                for x in xs[1:]:
                    t0 = time.perf_counter()
                    r = ex.evaluate_batch([x])[0]
                    ts.append(time.perf_counter() - t0)
                ref = ref if ref is not None else r.cost
                assert abs(r.cost - ref) < 1e-6 * abs(ref) or not np.isfinite(ref)
            finally:
                ex.close()
            rows.append({"what": "robust evaluation, 14 scenarios", "executor": name,
                         "median_s": statistics.median(ts)})
            print(f"robust eval 14 scenarios, {name:9s}: {statistics.median(ts):.2f} s", flush=True)
    return rows


def whole_run(k: int, budget: int, tmp: Path) -> list[dict]:
    site = load_site(NET6)
    sc = recent(site, k)
    rows = []
    with Evaluator(site.cfg, site.info, sc) as ev:
        ev.baseline()
        job = job_of(ev)  # what a run gives its workers
        for name, ex in executors(ev, job):
            q = 1 if name == "serial" else 2
            space = SearchSpace(ev.space, True)
            opt = make_optimizer(space, "ei", 0, 10)
            log = tmp / f"run-{name}.jsonl"
            try:
                ex.evaluate_batch([space.lhs(1, np.random.default_rng(1))[0]] * ex.workers)  # warm up
                t0 = time.perf_counter()
                out = run_loop(opt, ex, JsonlJournal(log, ev.space.names), 10 + budget, batch_size=q)
                wall = time.perf_counter() - t0
            finally:
                ex.close()
            best = best_record(out.records)
            rows.append({"what": f"whole run, {k} scenarios, 10 + {budget}", "executor": name, "q": q,
                         "wall_s": wall, "best": best.trial.cost if best else None})
            print(f"whole run {name:9s} q={q}: {wall:.0f} s, best {rows[-1]['best']}", flush=True)
    return rows


def batching(seeds: int, budget: int, tmp: Path) -> list[dict]:
    site = load_site(DEMO)
    sc, _, objective = site_scenarios(site)
    rows = []
    with Evaluator(site.cfg, site.info, sc, objective) as ev:
        ev.baseline()
        for q in (1, 2, 4):
            finals = []
            for seed in range(seeds):
                space = SearchSpace(ev.space, True)
                opt = make_optimizer(space, "ei", seed, 10)
                out = run_loop(opt, SerialExecutor(ev), JsonlJournal(tmp / f"q{q}-{seed}.jsonl", ev.space.names), 10 + budget,
                               batch_size=q)
                b = best_record(out.records)
                finals.append(b.trial.cost if b else float("nan"))
            rows.append({"what": "best seen after 10 + 200, demo, 7 scenarios", "q": q,
                         "finals": finals, "mean": float(np.nanmean(finals))})
            print(f"q={q}: best seen {np.round(finals, 2)} mean {np.nanmean(finals):.2f}", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=7)
    ap.add_argument("--budget", type=int, default=200)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--parts", default="robust,run,batch")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "bench_parallel.json")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if "robust" in args.parts:
            rows += robust_eval(args.reps)
        if "run" in args.parts:
            rows += whole_run(args.scenarios, args.budget, Path(tmp))
        if "batch" in args.parts:
            rows += batching(args.seeds, args.budget, Path(tmp))
    old = json.loads(args.out.read_text())["rows"] if args.out.exists() else []
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": platform.platform(),
                                    "command": "python benchmarks/parallel.py", "rows": old + rows}, indent=2))


if __name__ == "__main__":
    main()
