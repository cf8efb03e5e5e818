"""Soak: 50 nights in a row on the demo site with random SIGKILLs at random phases,
then the store, the outbox and ``latest`` checked against an uninterrupted reference.

A driver process runs the nights in order (each night keyed by its date, the nights
that already ran skipped), with ``WDN_FAULT=<phase>@<k>`` drawn at random: it SIGKILLs
itself the k-th time it reaches that phase (``wdn_control/ops/faults.py``), and the
next driver carries on from what the store holds. The reference runs the same nights in
one uninterrupted driver. Then, night by night: the same evaluations (points, costs,
order), the same verdicts and costs, the same deployments, the same folders and files
in the outbox, ``latest`` on the same night, and nothing left behind (``.partial``
folders, temp links, ``wdn-sim-*`` folders).

    nice .venv/bin/python benchmarks/soak.py --nights 50 --out SOAK_DIR

With ``--edits``, between some nights (drawn at random, the same ones for the reference
and the soak) the site's own INP copy is edited (its demand multiplier set to 1.0 or
1.05) and the history gains days: the soak must still equal the reference, whose
nights see the same inputs. With ``--clock-jumps``, some drivers of the soak start with a
clock in the past (a night before the history) or on a night that already ran: the first
must start no run and say so (exit code 2-like refusal), the second must do nothing.
With ``--hang`` (needs ``--executor processes``), a watcher SIGSTOPs a random worker of
some drivers: the night must still end (the worker replaced after
``[execution] evaluation_timeout_s``) and its hung evaluation be recorded failed -- so
the reference gets the same failures only by chance, and a hung soak is compared on
what survives (one run per night, deployments, ``latest``, no leftovers) instead.

Not part of the test suite (a few minutes); results in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from collections import Counter
from datetime import date, timedelta
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "deployments" / "demo" / "site.toml"

# phase -> how many passages a night makes at most (k is drawn in 1..passes*nights_left)
PHASES = {"start": 1, "evaluations": 7, "batch-committed": 7, "publishing": 1, "publish-files": 1,
          "published": 1, "deployed": 1, "latest": 1}

DRIVER = """
import sys
from pathlib import Path
from wdn_control.errors import InputError
from wdn_control.model.site import load_site
from wdn_control.ops.nightly import run_night
from wdn_control.ops.store import Store
cfg, edits = sys.argv[1], dict(e.split("=") for e in sys.argv[2].split(",") if e)
for night in sys.argv[3:]:
    if night.startswith("past:"):  # a clock in the past: refused, no run started
        try:
            run_night(load_site(cfg), today=night[5:])
        except InputError as exc:
            assert "system clock" in str(exc), exc
            print("refused", night, file=sys.stderr)
            continue
        raise SystemExit("a night before the history was not refused")
    inp = Path(cfg).parent / "Net3.inp"
    want = edits.get(night)
    if want is not None:  # the site's INP as it is on this night (the same for both runs)
        text = inp.read_text()
        cur = text.split("Demand Multiplier  \\t", 1)[1].split("\\n", 1)[0]
        inp.write_text(text.replace(f"Demand Multiplier  \\t{cur}", f"Demand Multiplier  \\t{want}"))
    if night.startswith("again:"):  # the clock back on a night that already ran
        out = run_night(load_site(cfg), today=night[6:])
        assert out.stopped == "already ran", out
        continue
    site = load_site(cfg)
    try:
        with Store(site.cfg.nightly.store, site.cfg.name) as st:
            if st.done_run(site.cfg.name, night) is not None:
                continue
    except Exception:
        pass
    run_night(site, today=night)
"""


def site_config(folder: Path, budget: int, executor: str, timeout_s: float = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "Net3.inp").write_bytes((ROOT / "sample_networks/net3/Net3.inp").read_bytes())
    text = DEMO.read_text().replace('"../../sample_networks/net3/Net3.inp"', '"Net3.inp"')
    text = text.replace('"../../sample_networks/', f'"{ROOT}/sample_networks/')
    if timeout_s:
        text = text.replace("batch = 0 ", f"evaluation_timeout_s = {timeout_s}\nbatch = 0 ")
    text = text.replace("scenarios = 7", "scenarios = 3").replace("initial_design = 10", "initial_design = 5")
    text = text.replace('executor = "processes"', f'executor = "{executor}"')
    text = text.split("\n[nightly]", 1)[0] + f"""
[nightly]
store = "{folder}/store.sqlite"
outbox = "{folder}/outbox"
workdir = "{folder}/work"
log = "{folder}/nightly.log"
schedule = "0 2 * * *"
timezone = "Europe/Rome"
budget = {budget}
deadline_minutes = 30
gate_margin = 0.0
"""
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "site.toml"
    p.write_text(text)
    return p


def _workers(pid: int) -> list[int]:
    """The process-pool workers (spawned children) of process ``pid``."""
    out = []
    for p in Path("/proc").iterdir():
        try:
            stat = (p / "stat").read_text()
            cmd = (p / "cmdline").read_text(errors="replace")
        except OSError:
            continue
        if p.name.isdigit() and int(stat.rsplit(")", 1)[1].split()[1]) == pid and "spawn_main" in cmd:
            out.append(int(p.name))
    return out


def drive(cfg: Path, nights: list[str], fault: str | None, tmp: Path,
          edits: dict[str, str] | None = None, hang_after_s: float | None = None) -> int:
    env = {**os.environ, "TMPDIR": str(tmp)}
    env.pop("WDN_FAULT", None)
    if fault:
        env["WDN_FAULT"] = fault
    spec = ",".join(f"{k}={v}" for k, v in sorted((edits or {}).items()))
    p = subprocess.Popen([sys.executable, "-c", DRIVER, str(cfg), spec, *nights], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if hang_after_s is not None:  # SIGSTOP one worker: the night must still end
        t0 = time.time()
        while p.poll() is None and time.time() - t0 < hang_after_s:
            time.sleep(0.1)
        if p.poll() is None and (w := _workers(p.pid)):
            os.kill(w[0], signal.SIGSTOP)
    _, err = p.communicate()
    if p.returncode not in (0, -signal.SIGKILL):
        sys.stderr.write(err)
    return p.returncode


def done_nights(folder: Path) -> set[str]:
    db = folder / "store.sqlite"
    if not db.exists():
        return set()
    c = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return {n for (n,) in c.execute("SELECT night FROM runs WHERE status = 'done'")}
    finally:
        c.close()


def snapshot(folder: Path) -> dict:
    """What must match: runs by night, their evaluations, deployments, the outbox, latest."""
    c = sqlite3.connect(f"file:{folder / 'store.sqlite'}?mode=ro", uri=True)
    runs = {}
    night_of = {}
    for rid, night, status, bc, best, gp in c.execute(
            "SELECT id, night, status, baseline_cost, best_cost, gate_passed FROM runs ORDER BY id"):
        ev = [(i, x, cost, f) for i, x, cost, f in c.execute(
            "SELECT i, x, cost, feasible FROM evaluations WHERE run_id = ? ORDER BY i", (rid,))]
        runs.setdefault(night, []).append((status, bc, best, gp, ev))
        night_of[rid] = night
    deps = [(night_of[r], k) for r, k in c.execute("SELECT run_id, kind FROM deployments ORDER BY id")]
    c.close()
    outbox = folder / "outbox"
    files = {}
    for d in sorted(outbox.iterdir()):
        if d.name == "latest":
            continue
        files[d.name] = sorted(p.name for p in d.iterdir()) if d.is_dir() else "not a folder"
        if d.is_dir() and (d / "run.json").exists():
            rj = json.loads((d / "run.json").read_text())
            files[d.name] = (files[d.name], rj["best"]["cost"] if rj.get("best") else None,
                             rj["gate"]["passed"], rj["evaluations"])
    link = outbox / "latest"
    return {"runs": runs, "deployments": deps, "outbox": files,
            "latest": os.readlink(link) if link.is_symlink() else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nights", type=int, default=50)
    ap.add_argument("--first", default="2026-10-01", help="the first night's date")
    ap.add_argument("--budget", type=int, default=4)
    ap.add_argument("--executor", default="serial")
    ap.add_argument("--seed", type=int, default=16)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--edits", action="store_true", help="edit the INP between some nights")
    ap.add_argument("--clock-jumps", action="store_true",
                    help="some drivers start with the clock in the past or on a night that ran")
    ap.add_argument("--hang", action="store_true", help="SIGSTOP a worker in some drivers")
    ap.add_argument("--timeout-s", type=float, default=20.0,
                    help="[execution] evaluation_timeout_s with --hang")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    d0 = date.fromisoformat(a.first)
    nights = [(d0 + timedelta(days=k)).isoformat() for k in range(a.nights)]
    out = a.out.resolve()
    tmp = out / "tmp"
    tmp.mkdir(parents=True, exist_ok=True)

    edits: dict[str, str] = {}
    if a.edits:  # about one night in seven, the INP's demand multiplier changes
        level = "1.0"
        for n in nights[1:]:
            if rng.random() < 1 / 7:
                level = "1.05" if level == "1.0" else "1.0"
                edits[n] = level
    timeout = a.timeout_s if a.hang else 0
    t0 = time.time()
    ref = site_config(out / "reference", a.budget, a.executor, timeout)
    assert drive(ref, nights, None, tmp, edits) == 0, "the reference run failed"
    t_ref = time.time() - t0

    soak = site_config(out / "soak", a.budget, a.executor, timeout)
    kills: Counter[str] = Counter()
    drivers = jumps = hangs = 0
    t1 = time.time()
    while True:
        done = done_nights(out / "soak")
        left = [n for n in nights if n not in done]
        if not left:
            break
        phase = rng.choice(list(PHASES))
        k = rng.randint(1, PHASES[phase] * min(len(left), 3))
        drivers += 1
        todo = list(left)
        if a.clock_jumps and rng.random() < 0.3:
            jumps += 1
            todo.insert(0, "past:2001-01-01" if not done or rng.random() < 0.5
                        else "again:" + rng.choice(sorted(done)))
        hang = rng.uniform(1.0, 8.0) if a.hang and rng.random() < 0.3 else None
        hangs += hang is not None
        rc = drive(soak, todo, f"{phase}@{k}", tmp, edits, hang)
        if rc == -signal.SIGKILL:
            kills[phase] += 1
        elif rc != 0:
            print(f"driver failed with exit code {rc}", file=sys.stderr)
            return 1
        assert drivers < 20 * a.nights, "no progress"
    t_soak = time.time() - t1

    a_ref, a_soak = snapshot(out / "reference"), snapshot(out / "soak")
    # a hung worker's evaluation is recorded failed in the soak only: compare what survives
    parts = [] if a.hang else list(a_ref)
    mismatch = [k for k in parts if a_ref[k] != a_soak[k]]
    if a.hang:  # one done run per night, and latest on a whole folder
        mismatch += [f"runs of {n}" for n in nights
                     if [r[0] for r in a_soak["runs"].get(n, [])].count("done") != 1]
        if not (out / "soak" / "outbox" / "latest" / "run.json").is_file():
            mismatch.append("latest")
    per_night = sum(1 for n in nights if a_ref["runs"].get(n) != a_soak["runs"].get(n))
    leftovers = [p.name for f in ("reference", "soak") for p in (out / f / "outbox").iterdir()
                 if p.name.startswith(".")] + [p.name for p in tmp.glob("wdn-sim-*")]
    evals = sum(len(r[4]) for rs in a_soak["runs"].values() for r in rs)
    dup_runs = sum(1 for rs in a_soak["runs"].values() if len(rs) != 1)
    print(json.dumps({
        "nights": a.nights, "budget": a.budget, "executor": a.executor, "seed": a.seed,
        "edits": len(edits), "clock_jumps": jumps, "hung_workers": hangs,
        "drivers": drivers, "kills": sum(kills.values()), "kills_by_phase": dict(sorted(kills.items())),
        "evaluations_stored": evals, "nights_with_more_than_one_run": dup_runs,
        "deployments": len(a_soak["deployments"]), "outbox_folders": len(a_soak["outbox"]),
        "latest": a_soak["latest"], "latest_reference": a_ref["latest"],
        "nights_differing": per_night, "parts_differing": mismatch, "leftovers": leftovers,
        "reference_s": round(t_ref, 1), "soak_s": round(t_soak, 1),
    }, indent=1))
    return 0 if not mismatch and not leftovers else 1


if __name__ == "__main__":
    raise SystemExit(main())
