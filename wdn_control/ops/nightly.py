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

import logging
from dataclasses import asdict, dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import numpy as np

from wdn_control.errors import ConfigError, InputError
from wdn_control.model.config import NightlySettings
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.site import Site
from wdn_control.ops.gate import gate
from wdn_control.ops.jobs import optimize_job, plan_of
from wdn_control.ops.publish import REPORT, publish_night, repoint_latest
from wdn_control.ops.store import Deployment, RunRow, Store, StoreJournal, night_lock
from wdn_control.optimize.loop import Progress, StopSignal
from wdn_control.records.run import (
    GateRecord,
    RunRecord,
    ThresholdRecord,
    named_thresholds,
    read_run,
)

log = logging.getLogger("wdn_control.ops.nightly")


@dataclass(frozen=True)
class NightOutcome:
    """What a night did."""

    run_id: int
    folder: Path  # the published folder
    gate: GateRecord
    deployed: bool
    resumed: int
    stopped: str

    @property
    def report(self) -> Path:
        return self.folder / REPORT


def settings(site: Site) -> NightlySettings:
    """The site's ``[nightly]`` table, its schedule checked."""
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


def evaluations_total(site: Site) -> int:
    """How many evaluations a night makes at most: its warm starts (the deployed rules and
    up to ``warm_best`` earlier ones), the initial design and the budget."""
    n = settings(site)
    return 1 + n.warm_best + site.cfg.optimizer.initial_design + n.budget


def _night(tz: str) -> str:
    return datetime.now(ZoneInfo(tz)).strftime("%Y-%m-%d")


def run_night(site: Site, resume: bool | None = None, stop: StopSignal | None = None,
              on_eval: Progress | None = None, today: str | None = None) -> NightOutcome:
    """The whole night's job, now.

    Parameters
    ----------
    site : the site (needs ``[nightly]``).
    resume : True: resume the killed run (error if none); False: start afresh; None
        (default): resume a killed run of the same config if there is one.
    stop : an event that stops the optimisation after the batch in flight.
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
            run_id, night = pending.id, pending.night
            log.info("resuming run %s of %s from %d stored evaluations", run_id, night,
                     len(store.evaluations(run_id)))
            resumed_run = True
        else:
            if pending is not None:
                store.finish_run(pending.id, "abandoned")
            run_id = store.start_run(site.cfg.name, night, site.cfg.config_hash,
                                     lambda i: str(n.workdir / f"{night}-run{i}"))
            resumed_run = False
        # the deployment in force when this night started (a resumed night keeps its own)
        started = store.run(run_id).started_at
        deps = [d for d in store.deployments(site.cfg.name)
                if not resumed_run or d.deployed_at <= started]
        deployed = deps[-1] if deps else None
        base_x = space.vector_of(_named(deployed.thresholds)) if deployed else None
        warm = [base_x] if base_x is not None else []
        for named in store.best_evaluations(site.cfg.name, n.warm_best, run_id):
            w = space.vector_of(named)
            if w is not None and not any(np.allclose(w, v) for v in warm):
                warm.append(w)
        plan = replace(plan_of(site, budget=n.budget), warm=tuple(warm), baseline_x=base_x,
                       baseline_label=(f"deployed rules (run {deployed.run_id})" if deployed
                                       else "current control"),
                       before=night, deadline_s=60.0 * n.deadline_minutes)
        out = optimize_job(site, StoreJournal(store, run_id, space.names), plan,
                           on_eval=on_eval, stop=stop)
        if out.stopped == "interrupted":
            store.finish_run(run_id, "running")  # resumable: stays pending
            raise KeyboardInterrupt
        g = gate(out.run, n.gate_margin, run_id, n.max_drift_m_per_day)
        deploy = g.passed and not n.manual_approval
        if g.passed and n.manual_approval:
            g = replace(g, reason=g.reason.replace("published", "awaiting operator approval "
                                                   f"(wdn-control deploy --run {run_id})", 1))
        run = replace(out.run.with_gate(g), trend=_trend(store.runs(site.cfg.name), run_id))
        pub = publish_night(site, run, n.outbox, night)
        if deploy:
            store.deploy(site.cfg.name, run_id, "gate", str(pub), _listed(run))
            repoint_latest(n.outbox, pub)
        store.finish_run(run_id, "done", baseline_label=run.baseline.label,
                         baseline_cost=run.baseline.cost,
                         best_cost=run.best.cost if run.best else None, gate_passed=int(g.passed),
                         gate_reason=g.reason, published=str(pub))
        log.info("night %s run %s: %s", night, run_id, g.reason)
        return NightOutcome(run_id, pub, g, deploy, out.resumed, out.stopped)


def _trend(rows: list[RunRow], run_id: int, nights: int = 14) -> tuple[dict[str, Any], ...]:
    """The site's last finished nights before this run, for the report's trend."""
    done = [r for r in rows if r.id != run_id and r.status == "done"][-nights:]
    return tuple({"night": r.night, "run_id": r.id, "baseline_cost": r.baseline_cost,
                  "best_cost": r.best_cost, "gate_passed": bool(r.gate_passed)} for r in done)


def _listed(run: RunRecord) -> list[dict[str, Any]]:
    """The best thresholds as the store's deployments keep them."""
    assert run.best is not None
    return [asdict(t) for t in run.best.thresholds]


def _named(thresholds: list[dict[str, Any]]) -> dict[str, float]:
    """A deployment's thresholds by coordinate name."""
    return named_thresholds(ThresholdRecord(**t) for t in thresholds)


def history(site: Site) -> tuple[list[RunRow], list[Deployment]]:
    """``wdn-control runs``: the site's nightly runs and deployments."""
    n = settings(site)
    with Store(n.store) as st:
        return st.runs(site.cfg.name), st.deployments(site.cfg.name)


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
        store.deploy(site.cfg.name, run_id, "approved", str(pub), _listed(read_run(pub)))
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

