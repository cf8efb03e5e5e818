"""Reading a long historian export: 1,000,000 one-minute readings (about 694 days).

Writes the CSV (timestamp, one flow column, a daily shape with noise) in two forms:
naive UTC times, and Europe/Rome wall-clock times with their UTC offsets (as a historian
writes them across the clock changes); then reads and cleans each with the tool's own
reader (``scenarios/history.py: read_history``, hourly profiles) in a fresh process per
repetition, and reports the wall time and the process's peak resident memory
(``ru_maxrss``). The goal: at most 15 s and 500 MB.

    python benchmarks/history_read.py [--rows 1000000] [--reps 3] [--results FILE]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import resource, sys, time
t = time.perf_counter()
from wdn_control.scenarios.history import read_history
p = read_history(sys.argv[1], "timestamp", ["flow_lps"], sys.argv[2], 3600)
wall = time.perf_counter() - t
print(wall, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, len(p.dates))
"""


def write_history(path: Path, rows: int, zone: str = "UTC") -> None:
    import numpy as np
    import pandas as pd

    t = pd.date_range("2025-01-01", periods=rows, freq="min", tz=None if zone == "UTC" else zone)
    h = t.hour.to_numpy() + t.minute.to_numpy() / 60
    rng = np.random.default_rng(1)
    flow = 80 + 40 * np.sin((h - 6) / 24 * 2 * np.pi) + rng.normal(0, 3, rows)
    stamp = t.strftime("%Y-%m-%d %H:%M") if zone == "UTC" else t.strftime("%Y-%m-%dT%H:%M%z")
    pd.DataFrame({"timestamp": stamp, "flow_lps": flow.round(2)}).to_csv(path, index=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results" / "history_read.json")
    a = ap.parse_args()
    res = {"date": time.strftime("%Y-%m-%d"), "machine": platform.platform(),
           "python": platform.python_version(), "rows": a.rows, "forms": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for zone in ("UTC", "Europe/Rome"):
            csv = Path(tmp) / "history.csv"
            write_history(csv, a.rows, zone)
            runs = []
            for _ in range(a.reps):
                t0 = time.perf_counter()
                out = subprocess.run([sys.executable, "-c", CHILD, str(csv), zone], capture_output=True,
                                     text=True, check=True).stdout.split()
                runs.append({"read_s": float(out[0]), "peak_mb": float(out[1]), "days": int(out[2]),
                             "process_s": round(time.perf_counter() - t0, 2)})
                print(zone, runs[-1], flush=True)
            res["forms"][zone] = {"csv_mb": round(csv.stat().st_size / 1e6, 1), "runs": runs,
                                  "read_s_median": sorted(r["read_s"] for r in runs)[len(runs) // 2],
                                  "peak_mb_max": max(r["peak_mb"] for r in runs)}
    a.results.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
