"""What a fine trace costs the report: render time and size, the charts' series reduced
(``report/decimate``: pump steps at their switches, M4 for levels and pressures) against
the same charts fed every sample, side by side, alternating, in one run.

The run is a small optimisation of the demo site (Net3) at its own hydraulic step and at
a 10-s pressure step (``[simulation] pressure_step_s = 10``: 8,640 samples a day for every
series), made once; only ``render_report`` is timed.

    python benchmarks/report_render.py [--reps 3] [--out benchmarks/results/report_render.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from datetime import date
from pathlib import Path

from wdn_control.model.site import load_site
from wdn_control.ops.jobs import optimize_folder, plan_of
from wdn_control.records.run import read_run
from wdn_control.report import html

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "deployments" / "demo" / "site.toml"


def run_at(step_s: int | None, folder: Path):
    """A budget-4 run of the demo site, with ``pressure_step_s`` if given."""
    cfg = folder / "site.toml"
    text = DEMO.read_text().replace('"../../', f'"{ROOT}/')
    if step_s is not None:  # the demo has no [simulation] table: one at the end
        assert "[simulation]" not in text
        text += f"\n[simulation]\npressure_step_s = {step_s}\n"
    cfg.write_text(text)
    optimize_folder(load_site(cfg), folder / "run", plan_of(load_site(cfg), budget=4, seed=1))
    return read_run(folder / "run")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "report_render.json"))
    a = ap.parse_args()
    reduced = html.m4, html.change_points
    whole = (lambda x, y, buckets=0: (list(x), list(y)), lambda t, v: (list(t), list(v)))
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, step in (("own step", None), ("10-s step", 10)):
            d = Path(tmp) / label.replace(" ", "_")
            d.mkdir()
            run = run_at(step, d)
            n = len(run.best.trace["times_s"])
            times: dict[str, list[float]] = {"reduced": [], "every sample": []}
            size: dict[str, int] = {}
            for _ in range(a.reps):
                for how, (f4, fc) in (("reduced", reduced), ("every sample", whole)):
                    html.m4, html.change_points = f4, fc
                    t0 = time.perf_counter()
                    page = html.render_report(run)
                    times[how].append(time.perf_counter() - t0)
                    size[how] = len(page.encode("utf-8"))
            html.m4, html.change_points = reduced
            rows[label] = {"samples_per_series": n,
                           **{f"{how} s": round(statistics.median(v), 3) for how, v in times.items()},
                           **{f"{how} MB": round(size[how] / 1e6, 2) for how in size}}
    out = {"date": date.today().isoformat(), "machine": platform.processor() or platform.machine(),
           "reps": a.reps, "rows": rows}
    Path(a.out).write_text(json.dumps(out, indent=1))
    print(f"{'trace':10s} {'samples':>8s} {'reduced':>9s} {'every':>9s} {'reduced':>8s} {'every':>8s}")
    for label, r in rows.items():
        print(f"{label:10s} {r['samples_per_series']:8d} {r['reduced s']:8.2f}s {r['every sample s']:8.2f}s "
              f"{r['reduced MB']:7.2f}MB {r['every sample MB']:7.2f}MB")


if __name__ == "__main__":
    main()
