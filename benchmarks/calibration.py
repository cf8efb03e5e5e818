"""Is the margin model's P(feasible) calibrated on evaluations it has not seen?

Per site, a set of real evaluations like a run's: the initial design (Latin hypercube)
and, from today's control (or the best design point), compass moves of one threshold
(optimize/local.py) — the mixture of far and near points a night sees. Five-fold cross
validation: the margin model is fitted on four fifths and predicts P on the fifth, the
model of now (every tree on every point, asinh target) beside the earlier one (bootstrap
samples, margins in metres). Reported: the Brier score, the share of held-out feasible
points with P >= 0.5 (the threshold rule's filter), the share of held-out infeasible
points with P < 0.5, and P against the observed feasible share in five bins; and, fitted
on all points, P at the feasible ones (each >= 0.5 for the model of now).

    python benchmarks/calibration.py [--sites demo,Net6] [--design 60] [--moves 90]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from wdn_control.model.site import load_site
from wdn_control.model.today import today_point
from wdn_control.ops.jobs import make_evaluator
from wdn_control.optimize.constrained import MarginModel
from wdn_control.optimize.local import CompassSearch
from wdn_control.optimize.optimizer import Trial, initial_design
from wdn_control.optimize.space import SearchSpace

ROOT = Path(__file__).resolve().parents[1]


def _site(name: str):
    if name == "demo":
        return load_site(ROOT / "deployments" / "demo" / "site.toml")
    from paper_protocol import onboarded  # a WNTR network through init, unedited

    return load_site(onboarded(name))


def evaluations(name: str, n_design: int, n_moves: int, seed: int = 1):
    site = _site(name)
    with make_evaluator(site) as ev:
        sp = SearchSpace(ev.space, True)
        X, m = [], []
        today = today_point(ev.space, site.info.path)
        opt = CompassSearch(sp, seed)
        for x in ([today] if today is not None else []) + initial_design(sp, n_design, seed):
            r = ev.evaluate(x)
            X.append(x)
            m.append(r.margin)
            opt.tell(Trial(tuple(x), r.cost if r.completed else float("nan"), r.feasible, "initial",
                           margin=r.margin))
        for _ in range(n_moves):
            p = opt.ask()
            r = ev.evaluate(p.x)
            opt.tell(Trial(tuple(p.x), r.cost if r.completed else float("nan"), r.feasible, p.phase,
                           margin=r.margin))
            X.append(p.x)
            m.append(r.margin)
    return np.array(X), np.array(m)


def scores(p: np.ndarray, feas: np.ndarray) -> dict:
    bins = np.linspace(0, 1, 6)
    rel = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = (p >= lo) & ((p < hi) if hi < 1 else (p <= hi))
        if sel.any():
            rel.append({"bin": f"{lo:.1f}-{hi:.1f}", "n": int(sel.sum()), "mean_p": round(float(p[sel].mean()), 3),
                        "feasible_share": round(float(feas[sel].mean()), 3)})
    return {"brier": round(float(np.mean((p - feas) ** 2)), 4),
            "feasible_passing": round(float((p[feas] >= 0.5).mean()), 3) if feas.any() else None,
            "infeasible_refused": round(float((p[~feas] < 0.5).mean()), 3) if (~feas).any() else None,
            "reliability": rel}


def cross_validate(X: np.ndarray, m: np.ndarray, calibrated: bool, folds: int = 5) -> dict:
    rng = np.random.default_rng(0)
    k = rng.permutation(len(m)) % folds
    p = np.empty(len(m))
    for f in range(folds):
        tr, te = k != f, k == f
        p[te] = np.exp(MarginModel(100, f, calibrated).fit(X[tr], m[tr]).log_p_feasible(X[te]))
    out = scores(p, m >= 0)
    at = np.exp(MarginModel(100, 0, calibrated).fit(X, m).log_p_feasible(X[m >= 0]))
    out["p_at_feasible_training_points_min"] = round(float(at.min()), 3) if at.size else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sites", default="demo,Net6")
    ap.add_argument("--design", type=int, default=60)
    ap.add_argument("--moves", type=int, default=90)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "calibration.json")
    a = ap.parse_args()
    rows = []
    for name in a.sites.split(","):
        t0 = time.perf_counter()
        X, m = evaluations(name, a.design, a.moves)
        row = {"site": name, "evaluations": len(m), "feasible": int((m >= 0).sum()),
               "now": cross_validate(X, m, True), "earlier": cross_validate(X, m, False),
               "wall_s": round(time.perf_counter() - t0, 1)}
        rows.append(row)
        for k in ("now", "earlier"):
            r = row[k]
            print(f"{name:6s} {k:8s} n={len(m)} feasible={row['feasible']}  Brier {r['brier']:.3f}  "
                  f"feasible with P>=0.5 {r['feasible_passing']}  infeasible with P<0.5 {r['infeasible_refused']}  "
                  f"min P at feasible training points {r['p_at_feasible_training_points_min']}  "
                  f"bins {[(b['bin'], b['n'], b['mean_p'], b['feasible_share']) for b in r['reliability']]}",
                  flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                 "machine": platform.platform(), "command": "python benchmarks/calibration.py",
                                 "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
