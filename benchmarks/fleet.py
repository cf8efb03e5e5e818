"""A fleet's night: N sites in one folder, ``nightly --fleet`` (``ops/fleet.py``), against
the sum of the same sites' nights run one by one: the fleet on one shared local Dask
cluster, one night at a time and several at once (``fleet.toml``), and the largest
fleet that fits a window at the measured seconds per evaluation.

The sites (``--kind``) are the bundled demo site (Net3, its 7 demand scenarios from its
history; ``demo``) or ``init``'s Net1 site (``net1``), copied N times with different
seeds, time zones and (demo) histories -- the residential flow scaled by 0.9-1.1 --, each
with its own ``[nightly]`` (store, outbox, log) in a temporary folder; the last site's
INP is deleted, so one night fails and the others must not care. Single-site nights run
with the site's own executor (demo: 2 local worker processes; net1: serial); the fleet's
on one local Dask cluster of ``--workers``.

    nice .venv/bin/python benchmarks/fleet.py --kind demo --sites 20 --budget 20 --workers 2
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
DEMO = ROOT / "deployments" / "demo" / "site.toml"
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


def make_demo_site(folder: Path, k: int, budget: int, n: int) -> Path:
    """The bundled demo site, its own copy of the INP and of a history scaled by a factor."""
    import pandas as pd

    name = f"demo{k:02d}"
    net = ROOT / "sample_networks" / "net3" / "Net3.inp"
    shutil.copy(net, folder / f"{name}.inp")
    h = pd.read_csv(ROOT / "sample_networks" / "net3" / "history.csv")
    h["residential_gpm"] = (h["residential_gpm"] * (0.9 + 0.2 * k / max(1, n - 1))).round(2)
    h.to_csv(folder / f"{name}_history.csv", index=False)
    text = DEMO.read_text()
    text = text.replace('name = "demo"', f'name = "{name}"', 1)
    text = text.replace('"../../sample_networks/net3/Net3.inp"', f'"{name}.inp"', 1)
    text = text.replace('"../../sample_networks/net3/history.csv"', f'"{name}_history.csv"', 1)
    text = text.replace("seed = 1", f"seed = {k + 1}", 1).replace("workers = 0 ", "workers = 2 ", 1)
    text = text[:text.index("[nightly]")]
    text += (f'[nightly]\nstore = "runs/{name}/store.sqlite"\noutbox = "runs/{name}/outbox"\n'
             f'workdir = "runs/{name}/work"\nlog = "runs/{name}/nightly.log"\nschedule = "0 2 * * *"\n'
             f'timezone = "{ZONES[k % len(ZONES)]}"\nbudget = {budget}\ndeadline_minutes = 30\n')
    (folder / f"{name}.toml").write_text(text)
    return folder / f"{name}.toml"


def _fleet(tmp: Path, name: str, n: int, budget: int, fleet_toml: str | None, kind: str) -> Path:
    d = tmp / name
    d.mkdir()
    paths = [make_demo_site(d, k, budget, n) if kind == "demo" else make_site(d, k, budget)
             for k in range(n)]
    paths[-1].with_suffix(".inp").unlink()  # one broken site: its night fails, alone
    if fleet_toml:
        (d / "fleet.toml").write_text(fleet_toml)
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kind", choices=("demo", "net1"), default="demo")
    ap.add_argument("--sites", type=int, default=20)
    ap.add_argument("--variants", type=int, default=2, help="1: one night at a time only")
    ap.add_argument("--budget", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--window-hours", type=float, default=6.0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "fleet.json")
    a = ap.parse_args()
    from wdn_control.model.site import load_site
    from wdn_control.ops.fleet import Planned, fit, fleet_night, pace_s
    from wdn_control.ops.nightly import evaluations_total, run_night

    dask = f'[execution]\nexecutor = "dask"\nworkers = {a.workers}\n'
    variants = {"one at a time, shared Dask cluster": f"[fleet]\nnights_at_once = 1\n\n{dask}",
                f"{a.workers} at once, shared Dask cluster": f"[fleet]\nnights_at_once = {a.workers}\n\n{dask}"}
    variants = dict(list(variants.items())[:a.variants])
    out: dict = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "kind": a.kind,
                 "sites": a.sites,
                 "budget": a.budget, "workers": a.workers, "variants": {}}
    with tempfile.TemporaryDirectory(prefix="wdn-fleet-") as tmp:
        single = _fleet(Path(tmp), "single", a.sites, a.budget, None, a.kind)
        walls = []
        held = []
        for p in sorted(single.glob("*.toml"))[:-1]:  # the good sites one by one, each its own executor
            t1 = time.perf_counter()
            o = run_night(load_site(p), today="2026-12-22")
            walls.append(time.perf_counter() - t1)
            held += [] if o.deployed else [o.gate.reason]
            print(f"single {p.stem}: {walls[-1]:.1f} s, {'deployed' if o.deployed else 'held'}", flush=True)
        out["single_walls_s"] = [round(w, 1) for w in walls]
        out["single_held"] = held
        out["single_sum_s"] = round(sum(walls), 1)
        ok = sorted(single.glob("*.toml"))[:-1]
        sites = [load_site(p) for p in ok]
        evals = sum(evaluations_total(s) for s in sites)
        for k, (label, toml) in enumerate(variants.items()):
            d = _fleet(Path(tmp), f"fleet{k}", a.sites, a.budget, toml, a.kind)
            t1 = time.perf_counter()
            nights = fleet_night(d, today="2026-12-22")
            wall = time.perf_counter() - t1
            ran = [n for n in nights if n.ran]
            out["variants"][label] = {
                "wall_s": round(wall, 1), "ratio_to_single_sum": round(wall / sum(walls), 3),
                "ran": len(ran), "deployed": sum(n.outcome.deployed for n in ran),
                "held": sum(not n.outcome.deployed for n in ran),
                "held_reasons": [n.outcome.gate.reason for n in ran if not n.outcome.deployed],
                "failed": [n.error.split(": ", 1)[-1] for n in nights if not n.ran]}
            print(label, out["variants"][label], flush=True)
        # a night's whole wall per evaluation (its overheads included), as ops/fleet.pace_s
        # reads it from each store; the single nights ran on ``own`` workers
        own = 2 if a.kind == "demo" else 1
        per_eval = sum(walls) / evals
        paces = [pace_s(s) for s in sites]
        window = 3600 * a.window_hours
        per_site = evaluations_total(sites[0]) * per_eval
        out["seconds_per_evaluation"] = round(per_eval, 3)
        out["pace_s_from_stores"] = [round(p, 3) for p in paces if p is not None]
        out["single_workers"] = own
        out["evaluations_per_night"] = evaluations_total(sites[0])
        # an evaluation's work scales with the workers; the optimizer's own time does not, so
        # more workers are an upper bound
        out["largest_fleet_in_window"] = {w: int(window // (per_site * own / w)) for w in (1, 2, 8, 32)}
        t0 = datetime(2026, 12, 22, 23, 0, tzinfo=timezone.utc)
        from datetime import timedelta

        f = fit([Planned(s.cfg.name, evaluations_total(s), p, t0, t0 + timedelta(seconds=window))
                 for s, p in zip(sites, paces)])
        out["fits_window"] = f.fits
        out["fit_summary"] = f.summary()
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
