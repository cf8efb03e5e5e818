"""Optimizer overhead per iteration, no simulation: one ``ask()`` after 210 evaluations.

An ``ask`` fits the random forest (feasible points), fits the SVM of the feasible region,
and maximises the acquisition by focus search (3 restarts x 5 iterations x 1000 points).
The space is a Net6-like site with 9, 12 and 13 pumps x day/night (36, 48, 52 dimensions);
costs and verdicts come from a cheap analytic stand-in so that only the optimizer is timed.

    python benchmarks/overhead.py [--reps 5]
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
from wdn_control.optimize.optimizer import SMBO, Trial
from wdn_control.optimize.space import SearchSpace

ROOT = Path(__file__).resolve().parents[1]


def space_of(n_pumps: int, discrete: bool) -> SearchSpace:
    pumps = tuple(PumpControl(f"P{i}", f"S{i}", DEFAULT_PERIODS, Grid(21.0, 32.0, 0.5),
                              Grid(26.0, 44.0, 0.5)) for i in range(n_pumps))  # the paper's grids
    return SearchSpace(ThresholdSpace(pumps), discrete)


def stand_in(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tau = X.shape[1] // 2
    gap = X[:, tau:] - X[:, :tau]
    wide = gap.mean(axis=1)
    return (X ** 2).sum(axis=1) / 100 + (1 / gap).sum(axis=1), wide > np.median(wide)  # half feasible


def bench(n_pumps: int, discrete: bool, acq: str, reps: int) -> dict:
    sp = space_of(n_pumps, discrete)
    rng = np.random.default_rng(0)
    X = sp.uniform(210, rng)
    y, f = stand_in(X)
    times = []
    for r in range(reps):
        opt = SMBO(sp, acq, seed=r, initial=[])
        for x, c, ok in zip(X, y, f):
            opt.tell(Trial(tuple(x), float(c), bool(ok), "initial"))
        t0 = time.perf_counter()
        p = opt.ask()
        times.append(time.perf_counter() - t0)
        assert sp.valid(p.x)
    return {"dims": sp.dim, "mode": "discrete" if discrete else "relaxed", "acquisition": acq,
            "points": 210, "feasible_points": int(f.sum()), "median_s": statistics.median(times),
            "max_s": max(times), "reps": reps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench_overhead.json")
    args = ap.parse_args()
    rows = []
    for n in (9, 12, 13):
        for discrete in (True, False):
            for acq in ("ei", "aei", "lcb"):
                rows.append(bench(n, discrete, acq, args.reps))
                r = rows[-1]
                print(f"{r['dims']:3d} dims {r['mode']:8s} {acq:3s}: median {r['median_s']:.3f} s, "
                      f"max {r['max_s']:.3f} s", flush=True)
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": platform.platform(),
                                    "command": "python benchmarks/overhead.py", "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
