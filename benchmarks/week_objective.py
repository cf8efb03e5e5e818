"""The week as the objective: networks whose demand patterns are 168 h, optimised on
their first day alone (``[objective] days = 1``) and on their whole week (the default
for such a network: 7 days, the tanks carried over), every best then judged by the same
7-day check the gate reads; a local search from today's control on the week beside them.

Networks: ``sample_networks/net1_week`` (Net1, a weekly pattern) and Net3 (WNTR's
library copy, 168 h) with its five demand patterns made weekly the same way
(``sample_networks/make_cases.py``: weekdays 0.95-1.10, the weekend 0.80 and 0.70). Each
site is ``init``'s, unedited; today's control translated joins the initial design.

    nice .venv/bin/python benchmarks/week_objective.py              # both, seeds 1 and 2
    nice .venv/bin/python benchmarks/week_objective.py --only Net1_week --budget 40
    .venv/bin/python benchmarks/week_objective.py --table
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import tempfile
import time
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import wntr

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT / "benchmarks" / "results" / "week_objective.jsonl"
NETS = {"Net1_week": (ROOT / "sample_networks" / "net1_week" / "Net1_week.inp", None, 100),
        "Net3_week": (Path(wntr.__file__).resolve().parent / "library" / "networks" / "Net3.inp",
                      ("1", "2", "3", "4", "5"), 60)}
# objective days and [optimizer] method of each variant
VARIANTS = {"day": (1, "auto"), "week": (7, "auto"), "local-week": (7, "local")}


def _make_week():
    spec = importlib.util.spec_from_file_location("make_cases", ROOT / "sample_networks" / "make_cases.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.week_text


def run_network(name: str, seeds: tuple[int, ...], budget: int | None) -> list[dict]:
    from wdn_control.formats.thresholds_csv import read_thresholds_csv
    from wdn_control.model.config import ExecutionSettings, ObjectiveSettings
    from wdn_control.model.problem import ThresholdSpace
    from wdn_control.model.site import load_site
    from wdn_control.onboard.init import init_site
    from wdn_control.ops.jobs import optimize_folder, plan_of

    src, patterns, default_budget = NETS[name]
    budget = budget or default_budget
    rows = []
    with tempfile.TemporaryDirectory(prefix="wdn-week-") as tmp:
        inp = Path(tmp) / f"{name}.inp"
        if patterns is None:
            shutil.copy(src, inp)
        else:
            inp.write_text(_make_week()(src.read_text(), patterns))
        res = init_site(inp, Path(tmp) / "site.toml")
        site = load_site(res.path)
        site = replace(site, cfg=replace(site.cfg, execution=ExecutionSettings("serial")))
        warm = ()
        if res.today_csv is not None:
            warm = (read_thresholds_csv(res.today_csv, ThresholdSpace(site.cfg.pumps)),)
        for var, (days, method) in VARIANTS.items():
            s_site = replace(site, cfg=replace(site.cfg, objective=ObjectiveSettings(days)))
            for seed in seeds:
                t0 = time.perf_counter()
                plan = replace(plan_of(s_site, budget=budget), warm=warm)
                plan = replace(plan, optimizer=replace(plan.optimizer, method=method, seed=seed))
                run = optimize_folder(s_site, Path(tmp) / f"run-{var}-{seed}", plan).run
                md = run.multiday or {}
                row = {"network": name, "variant": var, "days": days, "method": method, "seed": seed,
                       "budget": budget, "evaluations": run.evaluations,
                       "objective_today": run.baseline.cost,
                       "objective_best": run.best.cost if run.best else None,
                       "week_today": md.get("baseline_mean_cost"), "week_best": md.get("best_mean_cost"),
                       "improved": run.improved, "why": run.improved_reason,
                       "wall_s": round(time.perf_counter() - t0, 1)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    return rows


def table(rows: list[dict]) -> str:
    """Per network and variant: the objective's best, the 7-day check of it, passed."""
    out = ["| network | objective | method | seed | today (objective) | best (objective) | "
           "today, 7-day check | best, 7-day check | saving over the week | passes the check |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        wt, wb = r["week_today"], r["week_best"]
        save = f"{100 * (wt - wb) / wt:.2f} %" if wt and wb is not None else "-"
        ok = "yes" if r["improved"] else f"no ({r['why']})"
        obj = "day 1" if r["days"] == 1 else f"{r['days']} days"
        out.append(f"| {r['network']} | {obj} | {r['method']} | {r['seed']} | {r['objective_today']:.2f} | "
                   f"{r['objective_best']:.2f} | {wt:.2f} | {wb:.2f} | {save} | {ok} |"
                   if r["objective_best"] is not None and wb is not None else
                   f"| {r['network']} | {obj} | {r['method']} | {r['seed']} | {r['objective_today']:.2f} | - | "
                   f"- | - | - | {ok} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="*", default=list(NETS))
    ap.add_argument("--seeds", nargs="*", type=int, default=[1, 2])
    ap.add_argument("--budget", type=int, default=None)
    ap.add_argument("--log", type=Path, default=LOG)
    ap.add_argument("--table", action="store_true", help="print the table of the log")
    a = ap.parse_args()
    if not a.table:
        a.log.parent.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        with a.log.open("a") as f:
            for name in a.only:
                for row in run_network(name, tuple(a.seeds), a.budget):
                    f.write(json.dumps({**row, "date": stamp}) + "\n")
    rows = [json.loads(x) for x in a.log.read_text().splitlines() if x.strip()]
    print(table(rows))


if __name__ == "__main__":
    main()
