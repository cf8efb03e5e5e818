"""Evaluator speed against EPANET's own floor, side by side in one run.

Per network, on the same candidates (random thresholds of the site's space, repaired onto
its grid and band), four timings, alternating candidate by candidate:

(a) the evaluator: ``Evaluator.evaluate`` on every scenario of the site (thresholds as
    simple controls set in memory, periods enabled at their edges, every value read at
    every hydraulic step, cost integrated, feasibility checked);
(b) EPANET running today's control: the network's own INP opened once, its own controls
    and options (a 24-h duration), the raw hydraulic loop (ENinitH, ENrunH, ENnextH) with
    no reads: the floor per hydraulic step;
(b2) EPANET's own whole hydraulic run of today's control (``ENsolveH``: its C loop,
    writing every step to its hydraulics file), on the same project;
(c) the same candidate's controls in the raw loop on every scenario (no reads, no
    checks; periods not enabled, so with periods the hydraulics differ a little): what
    the evaluator adds to EPANET on the same hydraulics;
(d) the previous semantics: the candidate as rules with a 1-s rule step, run and read by
    the same Simulator (what the evaluator did before simple controls).

Times are per evaluation (all scenarios) and per hydraulic step (time / steps). The
ratios of (a) to (b) and (c) are per step; (d) to (a) per evaluation.

    python benchmarks/evaluator.py [--reps N] [--networks Net3,ky10,Net6,Anytown_multipointcurves]
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import wntr

from wdn_control import epanet
from wdn_control.formats.inpfile import RULES, InpText, pressure_step, write_inp
from wdn_control.formats.rules import rules_block, threshold_to_inp
from wdn_control.model.config import SimulationSettings
from wdn_control.model.site import Site, load_site
from wdn_control.onboard.init import init_site
from wdn_control.ops.jobs import make_evaluator
from wdn_control.simulation.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]
WNTR = Path(wntr.__file__).parent
NETWORKS = {
    "Net3": ROOT / "deployments" / "demo" / "site.toml",  # the demo site: 7 scenarios
    "Net6": ROOT / "deployments" / "net6" / "site.toml",
    "ky10": WNTR / "library" / "networks" / "ky10.inp",  # init's site, the INP's day
    # no controls: the three pumps run 24 h today (60-s hydraulic step)
    "Anytown_multipointcurves": WNTR / "tests" / "networks_for_testing" / "Anytown_multipointcurves.inp",
}


def raw_loop(p: epanet.Project) -> int:
    """The floor: one run of the hydraulics with no reads at all. Returns the step count."""
    p.init_hydraulics()
    n = 0
    while True:
        p.run_hydraulics()
        dt, _ = p.next_hydraulics()
        n += 1
        if dt <= 0:
            return n


def solve_h(p: epanet.Project) -> None:
    """EPANET's own hydraulic run (``ENsolveH`` opens, runs and closes hydraulics)."""
    p._check(epanet._LIB.EN_solveH(p._h))


def _site(name: str, tmp: Path):
    src = NETWORKS[name]
    if src.suffix == ".inp":
        out = tmp / f"{name}.toml"
        init_site(src, out)
        src = out
    return load_site(src)


def _today_project(site, tmp: Path) -> epanet.Project:
    """The network's own INP (its controls, its options) set to one day."""
    p = epanet.Project(site.info.path)
    p.set_time_param(epanet.DURATION, 86400)
    p.open_hydraulics()
    return p


def _old_semantics(site, ev, x0):
    """A Simulator on the rules form with a 1-s rule step, and a setter of its premises."""
    sp = ev.space
    inp = write_inp(site.cfg, site.info, space=sp, thresholds=sp.to_set(x0), form=RULES)
    text = re.sub(r"^RULE TIMESTEP.*$", "RULE TIMESTEP        00:00:01", inp.text, flags=re.M)
    sim = Simulator(InpText(text), site.info, ev.sensors)
    _, slots = rules_block(sp, sp.to_set(x0), site.info.flow_units)
    index = {sim.p.rule_id(k): k for k in range(1, sim.p.count(epanet.RULECOUNT) + 1)}

    def run(x) -> tuple[float, int]:
        fu = site.info.flow_units
        for s in slots:
            sim.p.set_premise_value(index[s.rule_id], s.premise,
                                    threshold_to_inp(x[s.coordinate], fu, sp.coord_is_tank[s.coordinate]))
        t0, n = time.perf_counter(), 0
        for sc in ev.scenarios:
            sim.set_patterns(sc.patterns)
            sim.set_initial_status(ev.start_status(x, sc))
            n += sim.run().n_steps
        return time.perf_counter() - t0, n
    return sim, run


def bench(name: str, reps: int, tmp: Path, old: bool, pressure_step: int | None = None) -> dict:
    site = _site(name, tmp)
    if pressure_step is not None:  # [simulation] pressure_step_s of every site
        site = Site(replace(site.cfg, simulation=SimulationSettings(pressure_step)), site.info)
    ev = make_evaluator(site)
    base_steps = sum(s.run.n_steps for s in ev.baseline().per_scenario)
    sp = ev.space
    rng = np.random.default_rng(0)
    xs = [sp.repair(rng.uniform(sp.lower_bounds, sp.upper_bounds), True) for _ in range(reps)]
    today = _today_project(site, tmp)
    own = epanet.Project(site.info.path)
    own.set_time_param(epanet.DURATION, 86400)
    sim = ev._rules_sim()
    old_sim, old_run = _old_semantics(site, ev, xs[0]) if old else (None, None)
    a, b, b2, c, d = [], [], [], [], []  # (seconds, steps) per evaluation
    fu = site.info.flow_units
    for i, x in enumerate(xs):
        def run_a():
            t0 = time.perf_counter()
            r = ev.evaluate(x)
            a.append((time.perf_counter() - t0, sum(s.run.n_steps or ev._rules_sim().last_steps
                                                    for s in r.per_scenario)))

        def run_b():
            t0 = time.perf_counter()
            n = raw_loop(today)
            b.append((time.perf_counter() - t0, n))

        def run_b2():
            t0 = time.perf_counter()
            solve_h(own)
            b2.append((time.perf_counter() - t0, b[-1][1] if b else 1))

        def run_c():  # the evaluator's own project, every scenario, nothing read
            sim.set_thresholds([threshold_to_inp(v, fu, t) for v, t in zip(x, sp.coord_is_tank)])
            dt = n = 0
            for sc in ev.scenarios:
                sim.set_initial_status(ev.start_status(x, sc))
                sim.set_patterns(sc.patterns)
                t0 = time.perf_counter()
                n += raw_loop(sim.p)
                dt += time.perf_counter() - t0
            c.append((dt, n))

        def run_d():
            d.append(old_run(x))

        order = [run_a, run_b, run_b2, run_c] + ([run_d] if old else [])
        for f in (order if i % 2 == 0 else order[::-1]):
            f()
    today.close()
    own.close()
    ev.close()
    if old_sim is not None:
        old_sim.close()

    def per_eval(v):
        return statistics.median(t for t, _ in v) * 1e3

    def per_step(v):  # total time over total steps: every candidate weighs by its steps
        return sum(t for t, _ in v) / max(1, sum(n for _, n in v)) * 1e6

    row = {"network": name, "pressure_step_s": pressure_step_s(site), "junctions": len(site.info.junctions), "pumps": len(site.info.pumps),
           "thresholds": sp.dim, "scenarios": len(ev.scenarios), "reps": reps,
           "steps_per_eval": statistics.mean(n for _, n in a),
           # the most steps a candidate took, as a multiple of today's on the same days
           # (what STEP_LIMIT must leave room for)
           "max_steps_over_today": max(n for _, n in a) / base_steps,
           "today_steps_per_day": statistics.mean(n for _, n in b),
           "evaluator_ms": per_eval(a), "evaluator_us_per_step": per_step(a),
           "today_raw_us_per_step": per_step(b), "today_solveh_us_per_step": per_step(b2),
           "candidate_raw_us_per_step": per_step(c),
           "a_over_solveh_per_step": per_step(a) / per_step(b2),
           "a_over_today_per_step": per_step(a) / per_step(b),
           "a_over_candidate_raw_per_step": per_step(a) / per_step(c)}
    if old:
        row.update({"old_1s_ms": per_eval(d), "old_steps_per_eval": statistics.mean(n for _, n in d),
                    "old_over_a": per_eval(d) / per_eval(a)})
    return row


def pressure_step_s(site) -> int:
    """The hydraulic step the evaluator runs the site at (s)."""
    return pressure_step(site.cfg, site.info) or site.info.hydraulic_step_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--networks", default="Net3,ky10,Net6,Anytown_multipointcurves")
    ap.add_argument("--no-old", action="store_true", help="skip (d), the 1-s rule step")
    ap.add_argument("--pressure-step-s", type=int, default=None,
                    help="[simulation] pressure_step_s for every site (default: the site's)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "evaluator.json")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="wdn-bench-") as tmp:
        for name in args.networks.split(","):
            reps = args.reps if name != "Net6" else max(4, args.reps // 4)
            rows.append(bench(name, reps, Path(tmp), not args.no_old, args.pressure_step_s))
            r = rows[-1]
            line = (f"{name:24s} step {r['pressure_step_s']:5d} s  steps/eval {r['steps_per_eval']:7.1f} (today {r['today_steps_per_day']:6.1f}/day)  "
                    f"(a) {r['evaluator_ms']:8.2f} ms {r['evaluator_us_per_step']:7.1f} us/step  "
                    f"(b) {r['today_raw_us_per_step']:7.1f}  (b2) {r['today_solveh_us_per_step']:7.1f}  (c) {r['candidate_raw_us_per_step']:7.1f} us/step  "
                    f"max/today {r['max_steps_over_today']:.1f}  a/b {r['a_over_today_per_step']:.2f}  a/b2 {r['a_over_solveh_per_step']:.2f}  a/c {r['a_over_candidate_raw_per_step']:.2f}")
            if "old_1s_ms" in r:
                line += f"  (d) {r['old_1s_ms']:9.1f} ms  d/a {r['old_over_a']:.1f}"
            print(line, flush=True)
    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": platform.platform(),
            "cpu": platform.processor() or platform.machine(), "python": platform.python_version(),
            "command": "python benchmarks/evaluator.py", "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
