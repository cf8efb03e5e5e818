"""A fleet's night: N sites in one folder, ``nightly --fleet`` (``ops/fleet.py``), against
the sum of the same sites' nights run one by one: the fleet on one shared local Dask
cluster, one night at a time and several at once (``fleet.toml``), and the largest
fleet that fits a window at the measured seconds per evaluation.

The sites are ``init``'s Net1 site (the bundled sample), copied N times with different
seeds and time zones, each with its own ``[nightly]`` (store, outbox, log) in a temporary
folder; the last site's INP is deleted, so one night fails and the others must not care.

    nice .venv/bin/python benchmarks/fleet.py --sites 20 --budget 10 --workers 2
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


def _fleet(tmp: Path, name: str, n: int, budget: int, fleet_toml: str | None) -> Path:
    d = tmp / name
    d.mkdir()
    paths = [make_site(d, k, budget) for k in range(n)]
    paths[-1].with_suffix(".inp").unlink()  # one broken site: its night fails, alone
    if fleet_toml:
        (d / "fleet.toml").write_text(fleet_toml)
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sites", type=int, default=20)
    ap.add_argument("--budget", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--window-hours", type=float, default=6.0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "fleet.json")
    a = ap.parse_args()
    from wdn_control.model.site import load_site
    from wdn_control.ops.fleet import fit, fleet_night
    from wdn_control.ops.nightly import evaluations_total, run_night

    dask = f'[execution]\nexecutor = "dask"\nworkers = {a.workers}\n'
    variants = {"one at a time, shared Dask cluster": f"[fleet]\nnights_at_once = 1\n\n{dask}",
                f"{a.workers} at once, shared Dask cluster": f"[fleet]\nnights_at_once = {a.workers}\n\n{dask}"}
    out: dict = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "sites": a.sites,
                 "budget": a.budget, "workers": a.workers, "variants": {}}
    with tempfile.TemporaryDirectory(prefix="wdn-fleet-") as tmp:
        single = _fleet(Path(tmp), "single", a.sites, a.budget, None)
        walls = []
        for p in sorted(single.glob("*.toml"))[:-1]:  # the good sites one by one, each its own processes
            t1 = time.perf_counter()
            run_night(load_site(p), today="2026-12-22")
            walls.append(time.perf_counter() - t1)
        out["single_sum_s"] = round(sum(walls), 1)
        ok = sorted(single.glob("*.toml"))[:-1]
        sites = [load_site(p) for p in ok]
        evals = sum(evaluations_total(s) for s in sites)
        for k, (label, toml) in enumerate(variants.items()):
            d = _fleet(Path(tmp), f"fleet{k}", a.sites, a.budget, toml)
            t1 = time.perf_counter()
            nights = fleet_night(d, today="2026-12-22")
            wall = time.perf_counter() - t1
            ran = [n for n in nights if n.ran]
            out["variants"][label] = {
                "wall_s": round(wall, 1), "ratio_to_single_sum": round(wall / sum(walls), 3),
                "ran": len(ran), "deployed": sum(n.outcome.deployed for n in ran),
                "held": sum(not n.outcome.deployed for n in ran),
                "failed": [n.error.split(": ", 1)[-1] for n in nights if not n.ran]}
            print(label, out["variants"][label], flush=True)
        per_eval = sum(walls) / evals  # a night's whole wall per evaluation (its overheads included)
        window = 3600 * a.window_hours
        per_site = evaluations_total(sites[0]) * per_eval
        out["seconds_per_evaluation"] = round(per_eval, 3)
        out["evaluations_per_night"] = evaluations_total(sites[0])
        out["largest_fleet_in_window"] = {w: int(window // (per_site / w)) for w in (1, 2, 8, 32)}
        out["fits_on_workers"] = fit(sites, per_eval, a.workers, window).fits
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
