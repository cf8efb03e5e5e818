"""Onboarding benchmark: ``init`` -> ``check`` -> ``evaluate`` -> ``optimize`` on every
network of WNTR's library and test networks that has pumps and tanks.

For each network: what ``init`` chose (its default ``--sensors auto``: the node today's
control reads, a tank allowed; ``--sensors junction`` for the junction beside it), what
``check`` reported, today's cost under init's example tariff, the best cost after ``optimize``
(10 + budget evaluations, serial, seed 1), the saving, the share of feasible
evaluations and the wall time. One network at a time; results go to a JSON-lines file
(one line per network, so a stopped run continues) and the Markdown table is written
from it.

    nice .venv/bin/python benchmarks/onboarding.py                  # all, budget 200
    nice .venv/bin/python benchmarks/onboarding.py --only Net1 --budget 20
    .venv/bin/python benchmarks/onboarding.py --table               # table from the log
    nice .venv/bin/python benchmarks/onboarding.py --sensors junction \
        --log benchmarks/results/onboarding_junction.jsonl --doc docs/onboarding_junction.md
    nice .venv/bin/python benchmarks/onboarding.py --hard --methods default,local,paper \
        --seeds 1,2 --log FILE --doc FILE   # also the hard cases
    nice .venv/bin/python benchmarks/onboarding.py --inp my_network.inp --only my_network \
        --methods default,local,paper --seeds 1,2 --log FILE --doc FILE   # a network of yours

``--hard`` adds cases built for it: the weekly, lead/lag, no-control, rules, timer and clock-rule variants of Net1
(``sample_networks/make_cases.py``) and, for :data:`NO_CONTROLS`, WNTR's network with its
``[CONTROLS]`` and ``[RULES]`` emptied (written to a temporary folder), where every pump
keeps its initial status all day.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
import warnings
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import wntr

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT / "benchmarks" / "results" / "onboarding.jsonl"
DOC = ROOT / "docs" / "onboarding.md"
WNTR = Path(wntr.__file__).resolve().parent
SOURCES = (("library", WNTR / "library" / "networks"), ("tests", WNTR / "tests" / "networks_for_testing"))
# networks too slow for 210 evaluations within ~10 minutes here get a smaller budget
SLOW = {"Net6": 60, "Net6_plus": 60}
HARD = ("net1_week/Net1_week.inp", "net1_lag/Net1_lag.inp", "net1_no_controls/Net1_no_controls.inp",
        "net1_rules/Net1_rules.inp", "net1_timer/Net1_timer.inp", "net1_clock_rules/Net1_clock_rules.inp")
NO_CONTROLS = ("Net3", "ky4")  # WNTR's networks also run with no control at all


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def hard_cases(folder: Path) -> list[Path]:
    """The hard cases: Net1's variants, and :data:`NO_CONTROLS` without their controls
    (written into ``folder``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_cases", ROOT / "sample_networks" / "make_cases.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = [ROOT / "sample_networks" / h for h in HARD]
    for name in NO_CONTROLS:
        text = (WNTR / "library" / "networks" / f"{name}.inp").read_text(encoding="latin-1")
        p = folder / f"{name}_no_controls.inp"
        p.write_text(mod.no_controls_text(text), encoding="latin-1")
        out.append(p)
    return out


def candidates(hard: Path | None = None, extra: tuple[Path, ...] = ()) -> list[tuple[str, Path, str]]:
    """(name, path, why-left-out or "") for every INP shipped with WNTR, with ``hard`` (a
    folder to write them in) the hard cases, and the INPs ``extra`` (a utility's own)."""
    from wdn_control.errors import WdnError
    from wdn_control.model.network import describe, load_model

    out = []
    found = [(where, p) for where, folder in SOURCES for p in sorted(folder.glob("*.inp"))]
    if hard is not None:
        found += [("hard", p) for p in hard_cases(hard)]
    found += [("--inp", Path(p)) for p in extra]
    for where, p in found:
        try:
            info = describe(load_model(p), p)
        except WdnError as exc:
            msg = str(exc).replace(str(p), p.name).splitlines()
            out.append((p.stem, p, f"{where}: EPANET or WNTR cannot read it ("
                        + " ".join(" ".join(msg).split())[:140] + ")"))
            continue
        why = []
        if not info.pumps:
            why.append("no pump")
        if not info.tanks:
            why.append("no tank")
        out.append((p.stem, p, f"{where}: " + " and ".join(why) if why else ""))
    return out


# --methods -> the [optimizer] settings of each; svm-local: the constrained method with
# the paper's SVM region as its filter, no trust region, the local fallback
METHODS = {"default": {"method": "auto"}, "local": {"method": "local"}, "paper": {"method": "paper"},
           "hybrid": {"method": "local-then-model"},  # the compass, then the default's model
           "default-wide": {"method": "auto", "design_near_today": 0.0},  # design over the whole space
           "svm-local": {"method": "constrained", "feasibility_rule": "svm", "trust_region": False}}


def run_one(name: str, path: Path, budget: int, sensors: str = "auto",
            methods: tuple[str, ...] = (), seeds: tuple[int, ...] = (1,)) -> dict:
    """init, check, evaluate, optimize on one network (with ``methods``: each method and
    seed from the same site and today's control, in ``row["runs"]``)."""
    from wdn_control.model.config import ExecutionSettings
    from wdn_control.model.site import load_site
    from wdn_control.onboard.check import check_site
    from wdn_control.onboard.init import init_site, propose
    from wdn_control.ops.jobs import optimize_folder, plan_of

    t0 = time.perf_counter()
    row: dict = {"network": name, "budget": budget, "sensors": sensors}
    auto = propose(path, "auto")
    row["auto"] = [f"{p.pump}:{p.sensor}({p.sensor_kind})" for p in auto.pumps if p.controlled]
    with tempfile.TemporaryDirectory(prefix="wdn-onboard-") as tmp:
        res = init_site(path, Path(tmp) / "site.toml", sensors=sensors)
        prop = res.proposal
        row["init"] = [f"{p.pump}:{p.sensor}" for p in prop.pumps if p.controlled]
        row["left_out"] = [p.pump for p in prop.pumps if not p.controlled]
        row["init_s"] = round(time.perf_counter() - t0, 2)
        diag = prop.diagnosis
        row["check"] = {"ok": diag.ok, "fatal": [f.what for f in diag.fatal],
                        "warnings": sorted({f.code for f in diag.findings if f.severity != "fatal"})}
        if not diag.ok:
            row["wall_s"] = round(time.perf_counter() - t0, 1)
            return row
        site = load_site(res.path)
        site = replace(site, cfg=replace(site.cfg, execution=ExecutionSettings("serial")))
        diag = check_site(site)
        row["check"]["site_ok"] = diag.ok
        if not diag.ok:
            row["check"]["fatal"] = [f.what for f in diag.fatal]
            row["wall_s"] = round(time.perf_counter() - t0, 1)
            return row
        t1 = time.perf_counter()
        warm = None
        if res.today_csv is not None:  # today's control, translated, joins the initial design
            from wdn_control.formats.thresholds_csv import read_thresholds_csv
            from wdn_control.model.problem import ThresholdSpace

            warm = [read_thresholds_csv(res.today_csv, ThresholdSpace(site.cfg.pumps))]
        row["warm_today"] = warm is not None
        plan = replace(plan_of(site, budget=budget), warm=tuple(warm or ()))
        if methods:
            row["runs"] = []
            for m in methods:
                for s in seeds:
                    t2 = time.perf_counter()
                    p = replace(plan, optimizer=replace(plan.optimizer, **METHODS[m], seed=s))
                    run = optimize_folder(site, Path(tmp) / f"run-{m}-{s}", p).run
                    row["today"] = run.baseline.cost
                    row["runs"].append({
                        "method": m, "seed": s, "optimizer": run.optimizer,
                        "best": run.best.cost if run.best else None, "improved": run.improved,
                        "improved_reason": run.improved_reason, "export_gap_pct": _export_gap(run),
                        "evaluations": run.evaluations, "feasible_evaluations": run.feasible_evaluations,
                        "sources": dict(run.proposal_sources),
                        "optimize_s": round(time.perf_counter() - t2, 1)})
                    print(f"  {m} seed {s}: {row['runs'][-1]['best']} ({run.optimizer}; "
                          f"{run.feasible_evaluations}/{run.evaluations} feasible; "
                          f"{row['runs'][-1]['optimize_s']} s)", flush=True)
            row["wall_s"] = round(time.perf_counter() - t0, 1)
            return row
        row["pumps"] = len(site.cfg.pumps)
        row["lags"] = sum(p.lag_of is not None for p in site.cfg.pumps)
        run = optimize_folder(site, Path(tmp) / "run", plan).run
        md = run.multiday or {}
        row["horizon_days"] = run.horizon_days
        row["week_today"], row["week_best"] = md.get("baseline_mean_cost"), md.get("best_mean_cost")
        row["improved"], row["improved_reason"] = run.improved, run.improved_reason
        row["export_gap_pct"] = _export_gap(run)
        row["today"] = run.baseline.cost
        row["today_feasible"] = run.baseline.feasible
        row["evaluations"] = run.evaluations
        row["feasible_evaluations"] = run.feasible_evaluations
        row["best"] = run.best.cost if run.best else None
        row["saving_pct"] = run.savings.percent if run.savings else None
        row["optimize_s"] = round(time.perf_counter() - t1, 1)
        row["wall_s"] = round(time.perf_counter() - t0, 1)
    return row


def _export_gap(run) -> float | None:
    """How far (%) EPANET's run of the exported INP is from the evaluator's cost of the
    best on the same scenario (the gate holds beyond 0.5 %)."""
    b = run.best
    if b is None or b.exported_inp_cost is None or not b.per_scenario:
        return None
    scored = b.per_scenario[0].get("energy_cost")
    if not scored:
        return None
    return round(100 * (b.exported_inp_cost - scored) / abs(scored), 4)


def _few(items: list[str], n: int = 4) -> str:
    """A list for a table cell: the first few, then how many more (the log has them all)."""
    if not items:
        return "-"
    return ", ".join(items[:n]) + (f", ... ({len(items)} in all)" if len(items) > n else "")


def methods_table(rows: list[dict], methods: tuple[str, ...], seeds: tuple[int, ...]) -> str:
    """Each method's best per seed side by side (storage-fair EUR/day; today's where no
    candidate beat it, marked "="), and whether the default is at most local search's."""
    head = " | ".join(f"{m} (seed {', '.join(map(str, seeds))})" for m in methods)
    L = [f"| network | today EUR/day | {head} | default ≤ local |",
         "| --- | ---: | " + " | ".join("---:" for _ in methods) + " | --- |"]
    for r in rows:
        if "runs" not in r:
            why = "; ".join(r["check"].get("fatal") or []) or "-"
            L.append(f"| {r['network']} | - | " + " | ".join("-" for _ in methods)
                     + f" | not run: {why.replace('|', '/')} |")
            continue
        today = r["today"]

        def final(run: dict) -> float:  # what the run leaves: its best, or today's control
            b = run["best"]
            return b if b is not None and b < today else today

        cells, fin = [], {}
        for m in methods:
            vals = [final(x) for x in r["runs"] if x["method"] == m]
            fin[m] = vals
            cells.append(" / ".join(f"{v:.2f}" + ("=" if v == today else "") for v in vals))
        verdict = "-"
        if "default" in fin and "local" in fin:
            pairs = list(zip(fin["default"], fin["local"]))
            le = all(d <= loc + 1e-6 for d, loc in pairs)
            lt = sum(d < loc - 1e-6 for d, loc in pairs)
            verdict = ("yes" if le else "**no**") + (f", lower in {lt} of {len(pairs)}" if lt else "")
        L.append(f"| {r['network']} | {today:.2f} | " + " | ".join(cells) + f" | {verdict} |")
    return "\n".join(L) + "\n"


def table(rows: list[dict], left_out: list[tuple[str, str]]) -> str:
    """The Markdown of docs/onboarding.md."""
    auto_only = all(r.get("sensors") == "auto" for r in rows)
    L = ["| network | init chose (pump:sensor) | "
         + ("" if auto_only else "with tank sensors | ")
         + "check | today EUR/day | best EUR/day | saving | 7-day check: today / best, gate | "
         "rules.inp in EPANET vs scored | feasible | evaluations | wall |",
         "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |" + ("" if auto_only else " --- |")]
    for r in rows:
        chk = r["check"]
        if chk.get("fatal"):
            c = "**fatal**: " + "; ".join(chk["fatal"])
        else:
            c = "ok" + (f" (warnings: {', '.join(chk['warnings'])})" if chk["warnings"] else "")
        c = c.replace("|", "\\|")
        auto = _few(r.get("auto", []))
        init = auto if auto_only else _few(r.get("init", []))
        if r.get("left_out"):
            init += f" (left out: {_few(r['left_out'])})"
        fe = (f"{100 * r['feasible_evaluations'] / r['evaluations']:.0f} %"
              if r.get("evaluations") else "-")
        if r.get("evaluations"):
            fe += f" ({r['feasible_evaluations']})"
        best = f"{r['best']:.2f}" if r.get("best") is not None else ("none feasible" if "today" in r else "-")
        sav = f"{round(r['saving_pct'], 1) + 0.0:.1f} %" if r.get("saving_pct") is not None else "-"
        if r.get("best") is not None and r.get("today") is not None:
            if r["best"] > r["today"]:  # the best feasible candidate costs more
                sav = "none: today's kept"
            elif r["today"] <= 0.0:  # today stores more water than it pays for: no share
                sav = f"{r['today'] - r['best']:.2f} EUR/day"
        ev = (f"{11 if r.get('warm_today') else 10} + {r['budget']}") if "today" in r else "-"
        wk = "-"
        if r.get("week_today") is not None and r.get("week_best") is not None:
            why = (r.get("improved_reason") or "").split(":", 1)[0]
            wk = (f"{r['week_today']:.2f} / {r['week_best']:.2f}, "
                  + ("passes" if r.get("improved") else
                     "nothing cheaper" if r.get("best") is not None and r.get("today") is not None
                     and r["best"] >= r["today"] - 1e-9 else f"refused ({why})"))
        today = f"{r['today']:.2f}" if "today" in r else "-"
        gap = f"{r['export_gap_pct']:+.2f} %" if r.get("export_gap_pct") is not None else "-"
        L.append(f"| {r['network']} | {init} | " + ("" if auto_only else f"{auto} | ")
                 + f"{c} | {today} | {best} | {sav} | {wk} | {gap} | {fe} | {ev} | {r['wall_s']:.0f} s |")
    dates = sorted(r["date"] for r in rows if "date" in r)
    machines = sorted({r["machine"] for r in rows if "machine" in r})
    if dates:
        L += ["", f"Run {dates[0]} to {dates[-1]} on {'; '.join(machines)} (2 cores shared with "
              "other work, `nice`), WNTR 1.5.0, EPANET 2.3 (owa-epanet)."]
    L += ["", "Left out:", ""]
    L += [f"- {n}: {why}" for n, why in left_out]
    return "\n".join(L) + "\n"


def horizon_table(week: list[dict], day: dict[str, dict]) -> str:
    """The two objectives side by side, each best judged by the 7-day check the gate reads:
    ``week`` rows (``init``'s site, 7 days) and ``day`` rows by network (the same site
    with ``[objective] days = 1``)."""
    L = ["| network | today, 7-day check | day objective: best over the check, gate | "
         "week objective: best, saving, gate |", "| --- | ---: | --- | --- |"]

    def gate(r: dict) -> str:
        if r.get("improved"):
            return "passes"
        if r.get("best") is not None and r.get("today") is not None and r["best"] >= r["today"] - 1e-9:
            return "nothing cheaper"
        return "refused: " + (r.get("improved_reason") or "").split(":", 1)[-1].strip().split(" (")[0]

    for r in week:
        if r.get("week_today") is None:
            continue
        d = day.get(r["network"], {})
        wt = r["week_today"]
        dc = (f"{d['week_best']:.2f}, {gate(d)}" if d.get("week_best") is not None else "-")
        sav = 100 * (wt - r["week_best"]) / wt if wt else 0.0
        wc = f"{r['week_best']:.2f}, {sav:.1f} %, {gate(r)}"
        L.append(f"| {r['network']} | {wt:.2f} | {dc} | {wc} |")
    return "\n".join(L) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=200)
    ap.add_argument("--only", action="append", help="network name(s) (default: all)")
    ap.add_argument("--table", action="store_true", help="only write the table from the log")
    ap.add_argument("--log", type=Path, default=LOG)
    ap.add_argument("--doc", type=Path, default=DOC, help="the Markdown file the table goes into")
    ap.add_argument("--sensors", choices=("junction", "auto"), default="auto",
                    help="init's sensor choice (auto, init's default: the tank today's control "
                         "reads; junction: the junction beside it)")
    ap.add_argument("--methods", default="",
                    help="compare methods, e.g. default,local,paper (each seed of --seeds)")
    ap.add_argument("--seeds", default="1", help="seeds of --methods, e.g. 1,2")
    ap.add_argument("--hard", action="store_true", help="also the hard cases (weekly, lead/lag, "
                    "no controls)")
    ap.add_argument("--inp", type=Path, action="append", default=[],
                    help="also this INP (repeatable): a network of your own, by its file name")
    ap.add_argument("--compare", type=Path, default=None,
                    help="a log of the same sites with [objective] days = 1: print both "
                         "objectives judged by the 7-day check, beside this log's")
    a = ap.parse_args()
    methods = tuple(m for m in a.methods.split(",") if m)
    seeds = tuple(int(s) for s in a.seeds.split(","))
    warnings.filterwarnings("ignore")
    tmp = tempfile.TemporaryDirectory()
    cands = candidates(Path(tmp.name) if a.hard else None, tuple(a.inp))
    left_out = [(n, why) for n, _, why in cands if why]
    done = {}
    if a.log.exists():
        for line in a.log.read_text().splitlines():
            r = json.loads(line)
            done[r["network"]] = r
    if not a.table:
        for name, path, why in cands:
            if why or name in done or (a.only and name not in a.only):
                continue
            budget = min(a.budget, SLOW.get(name, a.budget))
            print(f"{name} (budget {budget}) ...", flush=True)
            row = run_one(name, path, budget, a.sensors, methods, seeds)
            row["date"] = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
            row["machine"] = f"{platform.machine()} {_cpu()}, Python {platform.python_version()}"
            done[name] = row
            with a.log.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)
    order = [n for n, _, why in cands if not why and n in done]
    if a.compare is not None:
        day = {json.loads(x)["network"]: json.loads(x) for x in a.compare.read_text().splitlines() if x.strip()}
        print(horizon_table([done[n] for n in order], day))
        return
    text = a.doc.read_text() if a.doc.exists() else ""
    head, mark, rest = text.partition("<!-- table -->")
    _, end, tail = rest.partition("<!-- end table -->")
    body = (methods_table([done[n] for n in order], methods, seeds) if methods
            else table([done[n] for n in order], left_out))
    a.doc.write_text((head + mark if mark else "<!-- table -->") + "\n"
                   + body + "\n<!-- end table -->" + (tail if end else "\n"))


if __name__ == "__main__":
    main()
