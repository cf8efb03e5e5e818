"""How far a junction-pressure threshold is from what a PLC reading every second would do.

EPANET recomputes a junction's pressure only at hydraulic solutions, so the evaluator
switches a pump on a junction sensor at the first solution at which the pressure has
crossed its threshold. A PLC reads the real pressure continuously. The reference here is
the same network with its hydraulic step cut to ``--fine`` seconds (60 by default), where
the pressure is recomputed at least that often: per candidate, the cost and the pump
hours under the site's own step against the reference (today's control calibrated on
each at its own step). Tank sensors need no such check: EPANET times them exactly.

    python benchmarks/junction_sensing.py [--site deployments/demo/site.toml] [--n 30] [--fine 60]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import wntr

from wdn_control.model.network import check_config, describe, load_model
from wdn_control.model.site import load_site
from wdn_control.ops.jobs import site_scenarios
from wdn_control.simulation.evaluator import Evaluator

ROOT = Path(__file__).resolve().parents[1]


def _fine_copy(site, fine_s: int, tmp: Path):
    wn = wntr.network.WaterNetworkModel(str(site.info.path))
    wn.options.time.hydraulic_timestep = fine_s
    path = tmp / site.info.path.name
    wntr.network.write_inpfile(wn, str(path), units=site.info.flow_units)
    info = describe(load_model(path), path)
    return check_config(replace(site.cfg, network=path), info), info


def _shown(path: Path) -> str:
    """A path as the log shows it: relative to the repository where it lies inside."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return path.name


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--site", type=Path, default=ROOT / "deployments" / "demo" / "site.toml")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--fine", type=int, default=60, help="the reference's hydraulic step, s")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "junction_sensing.json")
    args = ap.parse_args()
    site = load_site(args.site)
    if any(p.sensor_is_tank for p in site.cfg.pumps):
        raise SystemExit(f"{args.site}: every controlled pump must have a junction sensor here")
    sc, _, objective = site_scenarios(site)
    rows = []
    with tempfile.TemporaryDirectory(prefix="wdn-bench-") as tmp:
        cfg_f, info_f = _fine_copy(site, args.fine, Path(tmp))
        with Evaluator(site.cfg, site.info, sc, objective) as ev, \
                Evaluator(cfg_f, info_f, sc, objective) as ref:
            sp = ev.space
            rng = np.random.default_rng(0)
            for i in range(args.n):
                x = sp.repair(rng.uniform(sp.lower_bounds, sp.upper_bounds), True)
                a, b = ev.evaluate(x), ref.evaluate(x)
                if not (a.completed and b.completed):
                    continue
                hours = [abs(pa.hours_on - pb.hours_on)
                         for s, t in zip(a.per_scenario, b.per_scenario)
                         for pa, pb in zip(s.run.pumps, t.run.pumps)]
                rows.append({"i": i, "cost": a.energy_cost, "ref_cost": b.energy_cost,
                             "rel_diff": (a.energy_cost - b.energy_cost) / b.energy_cost,
                             "max_pump_hours_diff": max(hours), "feasible": a.feasible,
                             "ref_feasible": b.feasible})
    d = [abs(r["rel_diff"]) * 100 for r in rows]
    summary = {"candidates": len(rows), "median_abs_pct": statistics.median(d),
               "p90_abs_pct": float(np.percentile(d, 90)), "max_abs_pct": max(d),
               "median_pump_hours_diff": statistics.median(r["max_pump_hours_diff"] for r in rows),
               "verdicts_agree": sum(r["feasible"] == r["ref_feasible"] for r in rows)}
    print(f"{args.site.name}: {len(rows)} candidates, |cost difference| median {summary['median_abs_pct']:.2f} %, "
          f"90th percentile {summary['p90_abs_pct']:.2f} %, max {summary['max_abs_pct']:.2f} %; "
          f"pump hours (largest per candidate) median {summary['median_pump_hours_diff']:.2f} h; "
          f"verdicts agree on {summary['verdicts_agree']}")
    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": platform.platform(),
            "command": (f"python benchmarks/junction_sensing.py --site {_shown(args.site)} --n {args.n} "
                        f"--fine {args.fine}"),
            "fine_step_s": args.fine, "summary": summary, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
