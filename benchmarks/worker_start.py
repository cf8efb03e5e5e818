"""How long a pool of local workers takes to come up, by start method and by what the
workers are given.

A pool is started and given one batch (one candidate per worker); the time until its
results are in is the pool's start-up plus one evaluation each. Then the pool is torn down
and a new one started, as the executor does when a worker hung or died. Three ways are
timed side by side, alternating, on the demo site (Net3, 7 scenarios, 2 workers):

- ``spawn, reads the INP``: each worker a fresh interpreter given the config's path; it
  reads the site (TOML and INP, through WNTR) and writes its own INP texts;
- ``spawn, given the texts``: each worker a fresh interpreter given the run's parsed config
  and INP texts (:func:`~wdn_control.ops.execution.job_of`): it imports numpy and EPANET;
- ``fork server, given the texts`` (what a run does): workers forked from a fork server
  that imported that once; its own start is in the first pool's time (``first``).

One warm batch on a running pool is timed too: the evaluations alone.

    python benchmarks/worker_start.py [--reps 3] [--out benchmarks/results/worker_start.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import statistics
import time
from datetime import date
from pathlib import Path

import numpy as np

from wdn_control.model.site import load_site
from wdn_control.ops.execution import Job, ProcessExecutor, job_of, worker_context

ROOT = Path(__file__).resolve().parents[1]


def timed_batch(px: ProcessExecutor, xs: list[np.ndarray]) -> float:
    t = time.perf_counter()
    px.evaluate_batch(xs)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "worker_start.json"))
    a = ap.parse_args()
    # here, not at the top: every worker re-runs this script's top (multiprocessing does)
    from wdn_control.ops.jobs import make_evaluator

    site = load_site(ROOT / "deployments" / "demo" / "site.toml")
    ev = make_evaluator(site)
    given = job_of(ev)  # what a run gives its workers
    reads = Job(str(site.cfg.path), ev.scenarios, ev.objective)  # the path only
    rng = np.random.default_rng(0)

    def fresh() -> list[np.ndarray]:  # new candidates for every batch: nothing cached
        return [ev.space.repair(rng.uniform(ev.space.lower_bounds, ev.space.upper_bounds), True)
                for _ in range(a.workers)]

    ways = {"spawn, reads the INP": (mp.get_context("spawn"), reads),
            "spawn, given the texts": (mp.get_context("spawn"), given),
            "fork server, given the texts": (worker_context(), given)}
    times: dict[str, dict[str, list[float]]] = {k: {"first": [], "new pool": [], "warm batch": []}
                                                for k in ways}
    for rep in range(a.reps):
        for name, (ctx, job) in ways.items():
            px = ProcessExecutor(job, a.workers, context=ctx)
            try:
                key = "first" if rep == 0 else "new pool"
                times[name][key].append(timed_batch(px, fresh()))
                times[name]["warm batch"].append(timed_batch(px, fresh()))
                px._teardown()  # what a hung or dead worker costs: a new pool
                times[name]["new pool"].append(timed_batch(px, fresh()))
            finally:
                px.close()
    ev.close()
    out = {"date": date.today().isoformat(), "machine": platform.processor() or platform.machine(),
           "cpus": mp.cpu_count(), "workers": a.workers, "reps": a.reps, "site": "demo (Net3)",
           "seconds": times,
           "median": {k: {w: statistics.median(v) for w, v in d.items() if v} for k, d in times.items()}}
    Path(a.out).write_text(json.dumps(out, indent=1))
    print(f"{'way':30s} {'first pool':>11s} {'new pool':>9s} {'warm batch':>11s}  (s, median)")
    for k, d in out["median"].items():
        print(f"{k:30s} {d['first']:11.2f} {d['new pool']:9.2f} {d['warm batch']:11.2f}")


if __name__ == "__main__":
    main()
