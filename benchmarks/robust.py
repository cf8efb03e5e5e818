"""The robust case: a site with several demand scenarios, the optimizer's methods side by
side (``--methods``), a few seeds, a short budget (what a nightly run can afford).

Each run is ``wdn-control optimize`` on the site as configured (its scenarios, its warm
start from today's control, its feasibility limits), with only ``[optimizer] method``
(and, for ``svm-tr``, ``feasibility_rule`` and ``trust_region``; with
``--perturb-target``, ``trust_perturb_target``) and ``seed`` changed
and the evaluations run serially (one core per run; ``--parallel`` keeps the site's
executor and its batches, as a night runs). Recorded per run: the first feasible
evaluation, the first feasible one cheaper than today's control, the final best cost
after the budget, the feasible count and the wall time.

    python benchmarks/robust.py [--site deployments/net6/site.toml | --network NAME] [--seeds 3]
        [--budget 60] [--methods paper,constrained,svm-tr] [--perturb-target X] [--parallel]
        [--results FILE]
    python benchmarks/robust.py --table benchmarks/results/robust_net6.jsonl

Results are appended run by run, so an interrupted benchmark resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# what each name in --methods changes in the site's [optimizer] table
VARIANTS = {"auto": {"method": "auto"},
            "paper": {"method": "paper"},
            "constrained": {"method": "constrained"},
            "svm-tr": {"method": "constrained", "feasibility_rule": "svm", "trust_region": True},
            "local": {"method": "local"},
            "hybrid": {"method": "local-then-model"},
            # the default before 2026-12-23: the constrained method alone at every size
            "constrained-auto": {"method": "constrained", "feasibility_rule": "threshold", "trust_region": False},
            "auto-wide": {"method": "auto", "design_near_today": 0.0}}  # the design over the whole space


def one(site_path: Path, method: str, seed: int, budget: int, parallel: bool = False,
        perturb_target: float | None = None) -> dict:
    from wdn_control.model.config import ExecutionSettings
    from wdn_control.model.site import load_site
    from wdn_control.ops.jobs import optimize_folder, plan_of

    site = load_site(site_path)
    execution = site.cfg.execution if parallel else ExecutionSettings("serial")
    change = dict(VARIANTS[method])
    if perturb_target is not None:
        change["trust_perturb_target"] = perturb_target
    site = replace(site, cfg=replace(site.cfg, execution=execution,
                                     optimizer=replace(site.cfg.optimizer, **change)))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="wdn-robust-") as tmp:
        run = optimize_folder(site, Path(tmp) / "run", plan_of(site, budget=budget, seed=seed)).run
    base = run.baseline.cost
    # the running best after each evaluation: None until the first feasible one
    first = next((i + 1 for i, b in enumerate(run.best_seen) if b is not None), None)
    cheaper = next((i + 1 for i, b in enumerate(run.best_seen) if b is not None and b < base), None)
    return {"site": site.cfg.name, "method": method, "seed": seed, "budget": budget,
            "scenarios": len(run.scenarios),
            "baseline": base, "baseline_feasible": run.baseline.feasible,
            "executor": site.cfg.execution.executor,
            "evaluations": run.evaluations, "feasible": run.feasible_evaluations,
            "first_feasible": first, "first_cheaper": cheaper,
            "best": run.best.cost if run.best else None, "improved": bool(run.improved),
            "wall_s": round(time.perf_counter() - t0, 1),
            **({} if perturb_target is None else {"perturb_target": perturb_target})}


def table(rows: list[dict]) -> str:
    out = ["| method | seed | today EUR/day | first feasible (evaluation) | first cheaper than today | "
           "best after the budget EUR/day | saving | feasible | wall |",
           "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in sorted(rows, key=lambda r: (r["method"], r["seed"])):
        best = r["best"]
        save = ("-" if best is None else "none" if best >= r["baseline"]
                else f"{100 * (1 - best / r['baseline']):.1f} %")
        out.append(f"| {r['method']} | {r['seed']} | {r['baseline']:.2f} | {r['first_feasible'] or '-'} | "
                   f"{r['first_cheaper'] or 'none'} | {'-' if best is None else f'{best:.2f}'} | {save} | "
                   f"{r['feasible']} / {r['evaluations']} | {r['wall_s']:.0f} s |")
    for m in sorted({r["method"] for r in rows}):
        b = [r["best"] if r["best"] is not None else math.inf for r in rows if r["method"] == m]
        out.append(f"| **{m}, mean** | | | | | {statistics.mean(b):.2f} | | | |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--site", type=Path, default=ROOT / "deployments" / "net6" / "site.toml")
    ap.add_argument("--network", default=None,
                    help="instead of --site: a network WNTR ships, onboarded by init into a temporary folder")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 1 .. N")
    ap.add_argument("--budget", type=int, default=60, help="evaluations after the initial design")
    ap.add_argument("--methods", default="paper,constrained",
                    help=f"comma-separated, of {', '.join(VARIANTS)} (svm-tr: the constrained method "
                         "with the paper's SVM region and the trust region, what auto is above "
                         "20 thresholds)")
    ap.add_argument("--parallel", action="store_true",
                    help="keep the site's [execution] (batches of proposals, as a night runs) instead of serial")
    ap.add_argument("--perturb-target", type=float, default=None,
                    help="with constrained or svm-tr: [optimizer] trust_perturb_target (default: the site's)")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results" / "robust_net6.jsonl")
    ap.add_argument("--table", type=Path, default=None, help="print the table of these results and stop")
    args = ap.parse_args()
    if args.table:
        print(table([json.loads(s) for s in args.table.read_text().splitlines() if s.strip()]))
        return
    if args.network:
        from paper_protocol import onboarded

        args.site = onboarded(args.network)
    methods = args.methods.split(",")
    if unknown := [m for m in methods if m not in VARIANTS]:
        raise SystemExit(f"--methods: unknown {', '.join(unknown)}; expected some of {', '.join(VARIANTS)}")
    done = set()
    if args.results.exists():
        done = {(d["method"], d["seed"]) for d in map(json.loads, args.results.read_text().splitlines())}
    print(json.dumps({"machine": platform.platform(), "date": time.strftime("%Y-%m-%d")}), flush=True)
    for seed in range(1, args.seeds + 1):
        for m in methods:
            if (m, seed) in done:
                continue
            r = one(args.site, m, seed, args.budget, args.parallel, args.perturb_target)
            with open(args.results, "a") as fh:
                fh.write(json.dumps(r) + "\n")
            print(f"{m:12s} seed {seed}: first feasible {r['first_feasible']}, first cheaper "
                  f"{r['first_cheaper']}, best {r['best']}, {r['wall_s']} s", flush=True)


if __name__ == "__main__":
    main()
