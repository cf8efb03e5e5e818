"""A fleet's night: N sites in one folder, ``nightly --fleet`` (``ops/fleet.py``), against
the sum of the same sites' nights run one by one, and the largest fleet that fits a
window at the measured seconds per evaluation.

The sites are ``init``'s Net1 site (the bundled sample), copied N times with different
seeds and time zones, each with its own ``[nightly]`` (store, outbox, log) in a temporary
folder; the last site's INP is deleted, so one night fails and the others must not care.

    nice .venv/bin/python benchmarks/fleet.py --sites 20 --budget 10
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NET1 = ROOT / "sample_networks" / "net1" / "Net1.inp"
ZONES = ("Europe/Rome", "America/New_York", "Asia/Tokyo", "UTC", "Australia/Sydney")


def make_site(folder: Path, k: int, budget: int) -> Path:
    from wdn_control.onboard.init import init_site

    name = f"site{k:02d}"
    shutil.copy(NET1, folder / f"{name}.inp")
    res = init_site(folder / f"{name}.inp", folder / f"{name}.toml")
    text = res.path.read_text().replace("seed = 1", f"seed = {k + 1}").replace('executor = "processes"', 'executor = "serial"')
    text += (f'\n[nightly]\nstore = "runs/{name}/store.sqlite"\noutbox = "runs/{name}/outbox"\n'
             f'workdir = "runs/{name}/work"\nlog = "runs/{name}/nightly.log"\nschedule = "0 2 * * *"\n'
             f'timezone = "{ZONES[k % len(ZONES)]}"\nbudget = {budget}\n')
    res.path.write_text(text)
    return res.path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sites", type=int, default=20)
    ap.add_argument("--budget", type=int, default=10)
    ap.add_argument("--window-hours", type=float, default=6.0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "fleet.json")
    a = ap.parse_args()
    from wdn_control.model.site import load_site
    from wdn_control.ops.fleet import fit, fleet_night
    from wdn_control.ops.nightly import evaluations_total, run_night

    with tempfile.TemporaryDirectory(prefix="wdn-fleet-") as tmp:
        fleet_dir, single_dir = Path(tmp) / "fleet", Path(tmp) / "single"
        fleet_dir.mkdir()
        paths = [make_site(fleet_dir, k, a.budget) for k in range(a.sites)]
        shutil.copytree(fleet_dir, single_dir)
        (fleet_dir / paths[-1].with_suffix(".inp").name).unlink()  # one broken site
        (single_dir / paths[-1].with_suffix(".inp").name).unlink()
        t0 = time.perf_counter()
        nights = fleet_night(fleet_dir, today="2026-12-22")
        fleet_s = time.perf_counter() - t0
        single = []
        for p in sorted(single_dir.glob("*.toml"))[:-1]:  # the good sites, one by one
            t1 = time.perf_counter()
            run_night(load_site(p), today="2026-12-22")
            single.append(time.perf_counter() - t1)
        ran = [n for n in nights if n.ran]
        evals = sum(evaluations_total(load_site(n.config)) for n in ran)
        per_eval = sum(n.wall_s for n in ran) / evals
        sites = [load_site(n.config) for n in ran]
        window = 3600 * a.window_hours
        largest = {}
        for workers in (1, 2, 8, 32):
            per_site = evaluations_total(sites[0]) * per_eval / workers
            largest[workers] = int(window // per_site)
        f = fit(sites, per_eval, 2, window)
        out = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "sites": a.sites,
               "budget": a.budget, "ran": len(ran), "failed": [n.line() for n in nights if not n.ran],
               "held": sum(1 for n in ran if not n.outcome.deployed),
               "deployed": sum(1 for n in ran if n.outcome.deployed),
               "fleet_s": round(fleet_s, 1), "single_sum_s": round(sum(single), 1),
               "ratio": round(fleet_s / sum(single), 3), "seconds_per_evaluation": round(per_eval, 3),
               "evaluations_per_night": evaluations_total(sites[0]),
               "largest_fleet_in_window": largest, "fits_on_2": f.fits}
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
