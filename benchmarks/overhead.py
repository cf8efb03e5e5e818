"""Optimizer overhead per iteration, no simulation: one ``ask()`` after 210 evaluations.

The paper's method: an ``ask`` fits the random forest (feasible points), fits the SVM of
the feasible region, and maximises the acquisition by focus search (3 restarts x 5
iterations x 1000 points). The constrained method (its defaults) fits a second forest on
the margins of all points instead of the SVM and filters focus search's candidates by it
(P >= 0.5); with ``--trust-region`` it adds 1000 trust-region candidates, and with
``--rule svm`` the paper's SVM region filters instead of the margin forest. Both methods
are timed side by side, alternating, in one run.
The space is a Net6-like site with 9, 12 and 13 pumps x day/night (36, 48, 52 dimensions);
costs and verdicts come from a cheap analytic stand-in so that only the optimizer is timed.

    python benchmarks/overhead.py [--reps 5] [--trust-region] [--pumps 9,12,13] [--acquisitions ei,aei,lcb]
                                  [--out benchmarks/results/overhead.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from wdn_control.model.config import DEFAULT_PERIODS, Grid, PumpControl
from wdn_control.model.problem import ThresholdSpace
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
          rule: str = "threshold") -> list[dict]:
    sp = space_of(n_pumps, discrete)
    rng = np.random.default_rng(0)
    X = sp.uniform(210, rng)
    y, f, m = stand_in(X)
    times: dict[str, list[float]] = {"paper": [], "constrained": []}
    for r in range(reps):
        order = ("paper", "constrained") if r % 2 == 0 else ("constrained", "paper")
        for method in order:
            opt = (SMBO(sp, acq, seed=r, initial=[]) if method == "paper"
                   else ConstrainedSMBO(sp, acq, seed=r, initial=[],
                                        trust=TrustRegion() if trust else None,
                                        feasibility=Feasibility(rule)))
            for x, c, ok, mg in zip(X, y, f, m):
                opt.tell(Trial(tuple(x), float(c), bool(ok), "initial", margin=float(mg)))
            t0 = time.perf_counter()
            p = opt.ask()
            times[method].append(time.perf_counter() - t0)
            assert sp.valid(p.x)
    return [{"dims": sp.dim, "mode": "discrete" if discrete else "relaxed", "acquisition": acq,
             "method": method, "points": 210, "feasible_points": int(f.sum()),
             "median_s": statistics.median(t), "max_s": max(t), "reps": reps}
            for method, t in times.items()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "overhead.json")
    ap.add_argument("--trust-region", action="store_true", help="the constrained method with its trust region")
    ap.add_argument("--rule", default="threshold", help="the constrained method's feasibility rule")
    ap.add_argument("--pumps", default="9,12,13", help="pump counts, comma-separated (twice the thresholds)")
    ap.add_argument("--acquisitions", default="ei,aei,lcb", help="acquisitions, comma-separated")
    args = ap.parse_args()
    rows = []
    for n in (int(v) for v in args.pumps.split(",")):
        for discrete in (True, False):
            for acq in args.acquisitions.split(","):
                for r in bench(n, discrete, acq, args.reps, args.trust_region, args.rule):
                    rows.append(r)
                    print(f"{r['dims']:3d} dims {r['mode']:8s} {acq:3s} {r['method']:11s}: median "
                          f"{r['median_s']:.3f} s, max {r['max_s']:.3f} s", flush=True)
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": platform.platform(),
                                    "command": shlex.join(["python", "benchmarks/overhead.py", *sys.argv[1:]]),
                                    "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
