"""The nightly job: learn from yesterday's demand, publish safer cheaper rules -- or keep
the deployed ones and say why.

One night, in order: take the site's lock (a second run is refused); read the history up
to yesterday and build the scenarios; evaluate the deployed rules (the INP's current
control before the first deployment) as the baseline; optimise, warm-started from the
deployed thresholds and the best earlier evaluations, within the budget and the deadline,
committing every evaluation to the store as it completes (a killed night resumes from
them); apply the safety gate; publish into ``<outbox>/<night>/`` and repoint
``<outbox>/latest`` atomically when the gate passes (and no manual approval is asked).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import numpy as np

from wdn_control.errors import ConfigError, InputError
from wdn_control.fileio import write_atomic
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.site import Site
from wdn_control.ops.jobs import optimize_job
from wdn_control.ops.store import Store, night_lock
from wdn_control.records.run import LOG, RUN_JSON

log = logging.getLogger("wdn_control.ops.nightly")
EXPORTS = ("rules.txt", "rules.inp", "scada.csv")


@dataclass(frozen=True)
class Gate:
    """The safety gate's verdict."""

    passed: bool
    reason: str


@dataclass(frozen=True)
class NightOutcome:
    """What a night did."""

    run_id: int
    folder: Path  # the published folder
    gate: Gate
    deployed: bool
    resumed: int
    stopped: str

    @property
    def report(self) -> Path:
        return self.folder / "report.html"


def settings(site: Site):
    n = site.cfg.nightly
    if n is None:
        raise ConfigError(site.cfg.path, "nightly", "missing table: the nightly job needs "
                          "[nightly] (store, outbox, schedule, budget, ...)")
    try:
        from apscheduler.triggers.cron import CronTrigger

        CronTrigger.from_crontab(n.schedule)
    except ValueError as exc:
        raise ConfigError(site.cfg.path, "nightly.schedule", f"not a valid crontab line: {exc}") from None
    return n


def x_of(space: ThresholdSpace, thresholds: list[dict[str, Any]] | dict[str, float]) -> np.ndarray | None:
    """A decision vector from stored thresholds, or None if they no longer fit the space."""
    if isinstance(thresholds, dict):
        by = thresholds
    else:
        by = {}
        for t in thresholds:
            by[f"{t['pump']}/{t['period']}/on_below"] = t["on_below_m"]
            by[f"{t['pump']}/{t['period']}/off_above"] = t["off_above_m"]
    try:
        x = np.array([float(by[n]) for n in space.names])
    except KeyError:
        return None
    return x if space.satisfies_c2(x) else None


def gate(run: dict[str, Any], margin: float) -> Gate:
    """Feasible on every scenario, and cheaper than the baseline by at least ``margin``."""
    base, best, cur = run["baseline"], run.get("best"), run["currency"]
    if best is None:
        return Gate(False, "kept the deployed rules: no candidate was feasible on every scenario")
    if not best["feasible"]:  # pragma: no cover - best is chosen among feasible ones
        return Gate(False, "kept the deployed rules: the best candidate is not feasible")
    if not base["feasible"]:
        return Gate(True, f"published: the baseline ({base['label']}) is unsafe on tonight's "
                          f"scenarios and the new rules are safe on all {len(best['per_scenario'])}; "
                          f"{best['cost']:.2f} {cur}/day")
    need = base["cost"] * (1.0 - margin)
    if best["cost"] <= need:
        return Gate(True, f"published: {best['cost']:.2f} {cur}/day against {base['cost']:.2f} for "
                          f"the {base['label']} (saving {base['cost'] - best['cost']:.2f} {cur}/day, "
                          f"{100 * (base['cost'] - best['cost']) / base['cost']:.1f} %), safe on all "
                          f"{len(best['per_scenario'])} scenarios")
    return Gate(False, f"kept the deployed rules: the best candidate costs {best['cost']:.2f} {cur}/day, "
                       f"not below the {base['label']} ({base['cost']:.2f}) by the required "
                       f"{100 * margin:.1f} %")


def _night(tz: str) -> str:
    return datetime.now(ZoneInfo(tz)).strftime("%Y-%m-%d")


def _publish_dir(outbox: Path, night: str) -> Path:
    d, k = outbox / night, 2
    while d.exists():
        d, k = outbox / f"{night}-{k}", k + 1
    return d


def repoint_latest(outbox: Path, target: Path) -> None:
    """``<outbox>/latest`` -> ``target``, atomically (a reader never sees it missing)."""
    tmp = outbox / f".latest.{os.getpid()}"
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(os.path.relpath(target, outbox), tmp)
    os.replace(tmp, outbox / "latest")


def run_night(site: Site, resume: bool | None = None, stop: Any = None,
              on_eval: Any = None, today: str | None = None) -> NightOutcome:
    """The whole night's job, now.

    Parameters
    ----------
    site : the site (needs ``[nightly]``).
    resume : True: resume the killed run (error if none); False: start afresh; None
        (default): resume a killed run of the same config if there is one.
    stop : an event that stops the optimisation after the evaluation in flight.
    on_eval : progress callback.
    today : the night's date (ISO); default: today in the site's time zone.
    """
    n = settings(site)
    with night_lock(n.store, site.cfg.name), Store(n.store) as store:
        night = today or _night(n.timezone)
        space = ThresholdSpace(site.cfg.pumps)
        pending = store.unfinished(site.cfg.name, site.cfg.config_hash)
        if resume and pending is None:
            raise InputError(f"{n.store}: no interrupted nightly run of site {site.cfg.name!r} to resume")
        if pending is not None and resume is not False:
            run_id, folder = pending.id, Path(pending.folder)
            night = pending.night
            rows = store.evaluations(run_id)
            folder.mkdir(parents=True, exist_ok=True)
            write_atomic(folder / LOG, "".join(json.dumps(r) + "\n" for r in rows))
            log.info("resuming run %s of %s from %d stored evaluations", run_id, night, len(rows))
            do_resume = True
        else:
            if pending is not None:
                store.finish_run(pending.id, "abandoned")
            run_id = store.start_run(site.cfg.name, night, site.cfg.config_hash,
                                     lambda i: str(n.workdir / f"{night}-run{i}"))
            folder = Path(store.run(run_id).folder)
            do_resume = False
        # the deployment in force when this night started (a resumed night keeps its own)
        deps = [d for d in store.deployments(site.cfg.name)
                if not do_resume or d.deployed_at <= store.run(run_id).started_at]
        deployed = deps[-1] if deps else None
        base_x = x_of(space, deployed.thresholds) if deployed else None
        warm = [base_x] if base_x is not None else []
        for ev in store.best_evaluations(site.cfg.name, n.warm_best, run_id):
            w = x_of(space, ev)
            if w is not None and not any(np.allclose(w, v) for v in warm):
                warm.append(w)
        names = space.names

        def record(rec: Any, res: Any) -> None:
            if res is not None:  # a new evaluation, not one told again on resume
                store.add_evaluation(run_id, rec.index, names, rec.trial)
            if on_eval:
                on_eval(rec, res)

        out = optimize_job(site, folder, budget=n.budget, resume=do_resume, on_eval=record,
                           deadline_s=60.0 * n.deadline_minutes, warm=warm, baseline_x=base_x,
                           baseline_label=(f"deployed rules (run {deployed.run_id})" if deployed
                                           else "current control"),
                           before=night, stop=stop, report=False)
        run = out.run
        if out.stopped == "interrupted":
            store.finish_run(run_id, "running")  # resumable: stays pending
            raise KeyboardInterrupt
        g = gate(run, n.gate_margin)
        deploy = g.passed and not n.manual_approval
        if g.passed and n.manual_approval:
            g = Gate(True, g.reason.replace("published", "awaiting operator approval "
                                            "(wdn-control deploy --run %d)" % run_id, 1))
        run["gate"] = {"passed": g.passed, "reason": g.reason, "run_id": run_id}
        write_atomic(folder / RUN_JSON, json.dumps(run, indent=1) + "\n")
        pub = _publish_dir(n.outbox, night)
        pub.mkdir(parents=True)
        shutil.copy2(folder / RUN_JSON, pub / RUN_JSON)
        if g.passed:
            for f in EXPORTS:
                shutil.copy2(folder / f, pub / f)
        from wdn_control.report import write_report

        write_report(pub, unit=site.cfg.export.scada_pressure_unit, gate=run["gate"])
        if deploy:
            store.deploy(site.cfg.name, run_id, "gate", str(pub), run["best"]["thresholds"])
            repoint_latest(n.outbox, pub)
        store.finish_run(run_id, "done", baseline_label=run["baseline"]["label"],
                         baseline_cost=run["baseline"]["cost"],
                         best_cost=(run["best"] or {}).get("cost"), gate_passed=int(g.passed),
                         gate_reason=g.reason, published=str(pub))
        log.info("night %s run %s: %s", night, run_id, g.reason)
        return NightOutcome(run_id, pub, g, deploy, out.resumed, out.stopped)


def approve(site: Site, run_id: int) -> Path:
    """``wdn-control deploy --run ID``: an operator approves a run whose gate passed."""
    n = settings(site)
    with night_lock(n.store, site.cfg.name), Store(n.store) as store:
        row = store.run(run_id)
        if row.site != site.cfg.name:
            raise InputError(f"run {run_id} belongs to site {row.site!r}, not {site.cfg.name!r}")
        if row.status != "done" or not row.gate_passed or not row.published:
            raise InputError(f"run {run_id} did not pass the safety gate ({row.gate_reason or row.status}): "
                             "it cannot be deployed")
        pub = Path(row.published)
        run = json.loads((pub / RUN_JSON).read_text())
        store.deploy(site.cfg.name, run_id, "approved", str(pub), run["best"]["thresholds"])
        repoint_latest(n.outbox, pub)
        return pub


def rollback(site: Site) -> tuple[Path, int]:
    """Back to the deployment before the current one; ``latest`` repointed."""
    n = settings(site)
    with night_lock(n.store, site.cfg.name), Store(n.store) as store:
        deps = store.deployments(site.cfg.name)
        if len(deps) < 2:
            raise InputError(f"{n.store}: nothing to roll back to ({len(deps)} deployment(s) of "
                             f"site {site.cfg.name!r})")
        cur = deps[-1]
        # the deployment that was current before the current one took over
        prev = next((d for d in reversed(deps[:-1]) if d.run_id != cur.run_id), None)
        if prev is None:
            raise InputError(f"{n.store}: nothing to roll back to (every deployment of site "
                             f"{site.cfg.name!r} is run {cur.run_id})")
        store.deploy(site.cfg.name, prev.run_id, "rollback", prev.folder, prev.thresholds)
        repoint_latest(n.outbox, Path(prev.folder))
        return Path(prev.folder), prev.run_id

