"""Today's control as thresholds against today's control itself, on every WNTR network.

``init`` translates today's level controls on the chosen sensors into thresholds
(``site_today.csv``) so that the optimizer can start from today. The translation is only
worth that if it *is* today: the same cost and the same pump hours. For every INP that
WNTR ships with pumps and tanks and that ``init`` onboards (``--sensors auto``), this
evaluates both on ``init``'s site (its scenarios, its example tariff) and compares:
storage-fair cost (relative difference), and each pump's hours ON per day (largest
absolute difference over pumps and scenarios). Goals: cost within 0.1 %, hours within
0.1 h.

    nice .venv/bin/python benchmarks/today_translated.py [--out benchmarks/results/today_translated.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from onboarding import _cpu, candidates  # noqa: E402 (the same networks as onboarding)


def hours(res) -> dict[tuple[str, str], float]:
    """(scenario, pump) -> hours ON of an evaluation."""
    return {(s.scenario, p.pump): p.hours_on for s in res.per_scenario for p in s.run.pumps}


def one(name: str, path: Path) -> dict:
    from wdn_control.formats.thresholds_csv import read_thresholds_csv
    from wdn_control.model.site import load_site
    from wdn_control.onboard.init import init_site
    from wdn_control.ops.jobs import make_evaluator

    with tempfile.TemporaryDirectory(prefix="wdn-today-") as tmp:
        res = init_site(path, Path(tmp) / "site.toml")
        row: dict = {"network": name, "onboarded": res.proposal.diagnosis.ok,
                     "translated": res.today_csv is not None}
        if not res.proposal.diagnosis.ok or res.today_csv is None:
            row["why"] = ("check refuses it" if not res.proposal.diagnosis.ok
                          else "today's control is no threshold control on the chosen sensors")
            return row
        site = load_site(res.path)
        with make_evaluator(site) as ev:
            base = ev.baseline()
            x = read_thresholds_csv(res.today_csv, ev.space)
            got = ev.evaluate(x, label="today as thresholds")
        hb, hg = hours(base), hours(got)
        diff = {k: hg[k] - hb[k] for k in hb}
        worst = max(diff, key=lambda k: abs(diff[k])) if diff else None
        controlled = sorted({p.pump for p in site.cfg.pumps})
        row.update({
            "pumps_controlled": controlled, "today": base.cost, "translated_cost": got.cost,
            "cost_diff_pct": 100.0 * (got.cost - base.cost) / abs(base.cost) if base.cost else 0.0,
            "today_feasible": base.feasible, "translated_feasible": got.feasible,
            "worst_hours_diff": diff[worst] if worst else 0.0,
            "worst_pump": worst[1] if worst else "", "worst_scenario": worst[0] if worst else "",
            "hours_today": {p: round(hb[(s, p)], 3) for s, p in hb if s == base.per_scenario[0].scenario},
        })
        return row


def table(rows: list[dict]) -> str:
    L = ["| network | pumps under control | today | translated | cost difference | largest pump-hours difference |",
         "| --- | --- | ---: | ---: | ---: | --- |"]
    for r in rows:
        if not r.get("translated") or not r.get("onboarded"):
            L.append(f"| {r['network']} | - | - | - | - | {r.get('why', '')} |")
            continue
        L.append(f"| {r['network']} | {len(r['pumps_controlled'])} | {r['today']:.2f} | "
                 f"{r['translated_cost']:.2f} | {r['cost_diff_pct']:+.3f} % | "
                 f"{r['worst_hours_diff']:+.3f} h ({r['worst_pump']}) |")
    return "\n".join(L)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "today_translated.json")
    args = ap.parse_args()
    rows = []
    for name, path, why in candidates():
        if why:
            continue
        t0 = time.perf_counter()
        r = one(name, path)
        r["wall_s"] = round(time.perf_counter() - t0, 1)
        rows.append(r)
        print(json.dumps({k: v for k, v in r.items() if k != "hours_today"}), flush=True)
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                    "machine": f"{platform.machine()} {_cpu()}",
                                    "command": "python benchmarks/today_translated.py",
                                    "rows": rows}, indent=1) + "\n")
    print(table(rows))


if __name__ == "__main__":
    main()
