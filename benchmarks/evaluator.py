"""Evaluator speed: median time per 24-h evaluation, side by side in one run.

(a) the evaluator (thresholds set in memory, 24 h of hydraulics, every value read at
    every hydraulic step, cost integrated, feasibility checked);
(b) the floor: the raw EPANET hydraulic loop (ENinitH, ENrunH, ENnextH) on the same
    already-open project with the same thresholds, no reads;
(c) WNTR's ``EpanetSimulator`` round trip on the same INP (write INP, run, read results).

(a) and (b) alternate, candidate by candidate, in alternating order; (c) runs next in
a block of its own (it writes files and builds pandas frames, which would evict the
others' caches). (c) runs the INP of the first candidate every time.

    python benchmarks/evaluator.py [--reps N] [--out docs/benchmarks_evaluator.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import wntr

from wdn_control.formats.inpfile import write_inp
from wdn_control.formats.rules import threshold_to_inp
from wdn_control.model.config import load_config
from wdn_control.model.network import check_config, describe, load_model
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]
LIB = Path(wntr.__file__).parent / "library" / "networks"

KY10_SITE = """
[site]
name = "ky10-bench"
network = "{inp}"
[tariff]
blocks = [{{ start = "00:00", end = "07:00", price = 0.10 }}, {{ start = "07:00", end = "24:00", price = 0.2 }}]
[[pumps]]
id = "~@Pump-13"
lower = {{ min = 20.0, max = 30.0, step = 0.5 }}
upper = {{ min = 25.0, max = 40.0, step = 0.5 }}
"""


def raw_hydraulics(sim: Simulator) -> int:
    """The floor: run the day's hydraulics with no reads at all. Returns the step count."""
    p = sim.p
    p.init_hydraulics()
    n = 0
    while True:
        p.run_hydraulics()
        dt, _ = p.next_hydraulics()
        n += 1
        if dt <= 0:
            return n


def _site(name: str, tmp: Path):
    if name == "ky10":
        p = tmp / "ky10.toml"
        p.write_text(KY10_SITE.format(inp=LIB / "ky10.inp"))
    else:
        p = ROOT / "deployments" / ("demo" if name == "Net3" else "net6") / "site.toml"
    cfg = load_config(p)
    info = describe(load_model(cfg.network), cfg.network)
    return check_config(cfg, info), info


def bench(name: str, reps: int, tmp: Path) -> dict:
    cfg, info = _site(name, tmp)
    ev = Evaluator(cfg, info)
    ev.baseline()
    sp = ev.space
    rng = np.random.default_rng(0)
    xs = [sp.repair(rng.uniform(sp.lower_bounds, sp.upper_bounds), True) for _ in range(reps)]
    sim = ev._rules_sim()
    inp = tmp / f"{name}.inp"
    inp.write_text(write_inp(cfg, info, space=sp, thresholds=sp.to_set(xs[0])).text)
    wn = wntr.network.WaterNetworkModel(str(inp))
    ta, tb, tc, steps = [], [], [], []
    def run_a(i: int) -> None:
        t0 = time.perf_counter()
        r = ev.evaluate(xs[i])
        ta.append(time.perf_counter() - t0)
        steps.append(r.per_scenario[0].run.n_steps)

    def run_b(i: int) -> None:
        sim.set_premises([threshold_to_inp(v, info.flow_units, t)
                          for v, t in zip(xs[i], sp.coord_is_tank)])
        t0 = time.perf_counter()
        raw_hydraulics(sim)
        tb.append(time.perf_counter() - t0)

    def run_c(i: int) -> None:
        t0 = time.perf_counter()
        wntr.sim.EpanetSimulator(wn).run_sim(file_prefix=str(tmp / f"w{name}"))
        tc.append(time.perf_counter() - t0)

    # (a) and (b) alternate on the same candidate; (c) -- which writes files and loads
    # pandas -- runs in its own block so that it does not evict the others' caches.
    for i in range(reps):
        for f in ((run_a, run_b) if i % 2 == 0 else (run_b, run_a)):
            f(i)
    for i in range(reps):
        run_c(i)
    ev.close()
    a, b, c = (statistics.median(t) * 1e3 for t in (ta, tb, tc))
    return {"network": name, "junctions": len(info.junctions), "pumps": len(info.pumps),
            "reps": reps, "mean_steps": statistics.mean(steps),
            "evaluator_ms": a, "raw_loop_ms": b, "wntr_ms": c,
            "a_over_b": a / b, "c_over_a": c / a}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--networks", default="Net3,ky10,Net6")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench_evaluator.json")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="wdn-bench-") as tmp:
        for name in args.networks.split(","):
            reps = args.reps if name != "Net6" else max(5, args.reps // 3)
            rows.append(bench(name, reps, Path(tmp)))
            r = rows[-1]
            print(f"{name:5s} steps {r['mean_steps']:6.1f}  (a) {r['evaluator_ms']:8.2f} ms  "
                  f"(b) {r['raw_loop_ms']:8.2f} ms  (c) {r['wntr_ms']:8.2f} ms  "
                  f"a/b {r['a_over_b']:.2f}  c/a {r['c_over_a']:.1f}", flush=True)
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": platform.platform(),
            "cpu": platform.processor() or platform.machine(), "python": platform.python_version(),
            "command": "python benchmarks/evaluator.py", "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
