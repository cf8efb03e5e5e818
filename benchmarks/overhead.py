"""Optimizer overhead per iteration, no simulation: one ``ask()`` after 210 evaluations.

The paper's method: an ``ask`` fits the random forest (feasible points), fits the SVM of
the feasible region, and maximises the acquisition by focus search (3 restarts x 5
iterations x 1000 points). The constrained method (its defaults) fits a second forest on
the margins of all points instead of the SVM and filters focus search's candidates by it
(P >= 0.5); with ``--trust-region`` it adds 1000 trust-region candidates, and with
``--rule svm`` the paper's SVM region filters instead of the margin forest. Both methods
are timed side by side, alternating, in one run; with ``--threads 1,2`` each also in one
thread and in two (``optimize.surrogate.THREADS``: the forests' fits and reads), the
proposals checked to be the same.
The space is a Net6-like site with 9, 12 and 13 pumps x day/night (36, 48, 52 dimensions);
costs and verdicts come from a cheap analytic stand-in so that only the optimizer is timed.

    python benchmarks/overhead.py [--reps 5] [--trust-region] [--threads 1,2] [--out benchmarks/results/overhead.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from wdn_control.model.config import DEFAULT_PERIODS, Grid, PumpControl
from wdn_control.model.problem import ThresholdSpace
from wdn_control.optimize import surrogate
from wdn_control.optimize.constrained import ConstrainedSMBO, Feasibility, TrustRegion
from wdn_control.optimize.optimizer import SMBO, Trial
from wdn_control.optimize.space import SearchSpace

ROOT = Path(__file__).resolve().parents[1]


def space_of(n_pumps: int, discrete: bool) -> SearchSpace:
    pumps = tuple(PumpControl(f"P{i}", f"S{i}", DEFAULT_PERIODS, Grid(21.0, 32.0, 0.5),
                              Grid(26.0, 44.0, 0.5)) for i in range(n_pumps))  # the paper's grids
    return SearchSpace(ThresholdSpace(pumps), discrete)


def stand_in(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cost, verdict (half feasible) and margin (m) of an analytic stand-in."""
    tau = X.shape[1] // 2
    gap = X[:, tau:] - X[:, :tau]
    wide = gap.mean(axis=1)
    margin = wide - np.median(wide)
    return (X ** 2).sum(axis=1) / 100 + (1 / gap).sum(axis=1), margin > 0, margin


def bench(n_pumps: int, discrete: bool, acq: str, reps: int, trust: bool = False,
          rule: str = "threshold", threads: tuple[int, ...] = (surrogate.THREADS,)) -> list[dict]:
    sp = space_of(n_pumps, discrete)
    rng = np.random.default_rng(0)
    X = sp.uniform(210, rng)
    y, f, m = stand_in(X)
    runs = [(method, n) for method in ("paper", "constrained") for n in threads]
    times: dict[tuple[str, int], list[float]] = {k: [] for k in runs}
    for r in range(reps):
        proposed: dict[str, np.ndarray] = {}
        for method, n in (runs if r % 2 == 0 else runs[::-1]):
            surrogate.THREADS = n
            opt = (SMBO(sp, acq, seed=r, initial=[]) if method == "paper"
                   else ConstrainedSMBO(sp, acq, seed=r, initial=[],
                                        trust=TrustRegion() if trust else None,
                                        feasibility=Feasibility(rule)))
            for x, c, ok, mg in zip(X, y, f, m):
                opt.tell(Trial(tuple(x), float(c), bool(ok), "initial", margin=float(mg)))
            t0 = time.perf_counter()
            p = opt.ask()
            times[(method, n)].append(time.perf_counter() - t0)
            assert sp.valid(p.x)
            # the threads change the time, never the proposal
            assert np.array_equal(proposed.setdefault(method, p.x), p.x), (method, n)
    return [{"dims": sp.dim, "mode": "discrete" if discrete else "relaxed", "acquisition": acq,
             "method": method, "threads": n, "points": 210, "feasible_points": int(f.sum()),
             "median_s": statistics.median(t), "max_s": max(t), "reps": reps}
            for (method, n), t in times.items()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "overhead.json")
    ap.add_argument("--trust-region", action="store_true", help="the constrained method with its trust region")
    ap.add_argument("--rule", default="threshold", help="the constrained method's feasibility rule")
    ap.add_argument("--threads", default=str(surrogate.THREADS),
                    help="the forests' thread counts to time side by side, e.g. 1,2 (default: the tool's)")
    ap.add_argument("--sizes", default="9,12,13", help="pump counts (x2 thresholds each)")
    args = ap.parse_args()
    threads = tuple(int(n) for n in args.threads.split(","))
    rows = []
    for n in (int(k) for k in args.sizes.split(",")):
        for discrete in (True, False):
            for acq in ("ei", "aei", "lcb"):
                for r in bench(n, discrete, acq, args.reps, args.trust_region, args.rule, threads):
                    rows.append(r)
                    print(f"{r['dims']:3d} dims {r['mode']:8s} {acq:3s} {r['method']:11s} "
                          f"{r['threads']} thread(s): median {r['median_s']:.3f} s, max "
                          f"{r['max_s']:.3f} s", flush=True)
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": platform.platform(),
                                    "command": "python benchmarks/overhead.py"
                                    + (" --trust-region" if args.trust_region else "")
                                    + (f" --rule {args.rule}" if args.rule != "threshold" else "")
                                    + f" --threads {args.threads} --sizes {args.sizes}",
                                    "cores": surrogate.cores(),
                                    "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
