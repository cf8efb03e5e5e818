"""The nightly job: learn from yesterday's demand, publish safer cheaper rules -- or keep
the deployed ones and say why.

One night, in order: take the site's lock (a second run is refused); read the history up
to yesterday and build the scenarios; evaluate the deployed rules (the INP's current
control before the first deployment) as the baseline; optimise, warm-started from the
deployed thresholds and the best earlier evaluations, within the budget and the deadline,
committing every evaluation to the store as it completes (a killed night resumes from
them); apply the safety gate; publish into ``<outbox>/<night>/`` and repoint
``<outbox>/latest`` atomically when the gate passes (and no manual approval is asked).

What survives what (docs/operations.md, "What survives what"): a night is keyed by its
date in the site's time zone and runs at most once, whatever the clock does; a run
resumes only on the inputs it started with (``ops/inputs.py``), and reads the INP pinned
when it started; its publication is
recorded as pending (the folder's name) before it is written, the run is finished and
its deployment row added in one transaction, and ``latest`` follows. Every command that
takes the site's lock calls :func:`recover` first: leftovers of a killed publication are
removed and ``latest`` is repointed to the store's current deployment.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import numpy as np

from wdn_control.errors import ConfigError, InputError, WdnError
from wdn_control.model.config import NightlySettings
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.site import Site
from wdn_control.ops.custody import (
    latest_problem,
    latest_words,
    mend_latest,
    reader_store,
    writer_store,
)
from wdn_control.ops.execution import warm_up
from wdn_control.ops.faults import fault
from wdn_control.ops.gate import gate
from wdn_control.ops.inputs import NightInputs, network_changed, night_inputs, pin_network
from wdn_control.ops.jobs import NightDemand, night_demand, optimize_job, plan_of
from wdn_control.ops.publish import (
    REPORT,
    check_outbox,
    latest_of,
    night_folder,
    publish_night,
    repoint_latest,
    sweep_outbox,
)
from wdn_control.ops.store import Deployment, RunRow, Store, StoreJournal, night_lock
from wdn_control.ops.window import night_deadline_s
from wdn_control.optimize.loop import Progress, StopSignal
from wdn_control.records.run import (
    GateRecord,
    RunRecord,
    ThresholdRecord,
    named_thresholds,
    read_run,
)
from wdn_control.simulation.simulator import sweep_stale_temp

log = logging.getLogger("wdn_control.ops.nightly")


@dataclass(frozen=True)
class NightOutcome:
    """What a night did."""

    run_id: int
    folder: Path  # the published folder
    gate: GateRecord
    deployed: bool
    resumed: int
    stopped: str  # the loop's ("budget", "deadline"), or "already ran"
    note: str = ""
    latest: str = ""  # what latest is after the night: repointed by it, or where it points
    recovered: tuple[str, ...] = ()  # what the start found and did (recover)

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


def night_of(tz: str, clock: Callable[[], datetime] | None = None) -> str:
    """The night's key: today's date in the site's time zone (ISO), from ``clock``
    (an aware datetime; default: now)."""
    t = clock() if clock is not None else datetime.now(ZoneInfo(tz))
    return t.astimezone(ZoneInfo(tz)).strftime("%Y-%m-%d")


def _deadline_s(n: NightlySettings, clock: Callable[[], datetime] | None) -> float:
    now = clock() if clock is not None else datetime.now(ZoneInfo(n.timezone))
    now = now.astimezone(ZoneInfo(n.timezone))
    s = night_deadline_s(n, now)
    if s < 60.0 * n.deadline_minutes:
        log.info("the window %s closes in %.0f min: the night ends then at the latest",
                 n.window.text() if n.window else "", s / 60.0)
    return s


def recover(store: Store, site_name: str, outbox: Path) -> list[str]:
    """Finish what a killed command left, holding the site's lock: remove a killed
    publication's temporary folder and link, and make ``latest`` the store's current
    deployment (:func:`~wdn_control.ops.custody.mend_latest`: a kill between the
    deployment row and ``latest``, a real folder put in its place, a deployed folder
    gone). Returns what was done or found, each also logged as a warning and kept in
    ``store.notes``."""
    notes = [f"removed {p.name}, left by a killed publication" for p in sweep_outbox(outbox)]
    notes += mend_latest(store, site_name, outbox)
    gone = sweep_stale_temp()
    if gone:
        notes.append(f"removed {gone} temporary simulation folder(s) of killed processes")
    for note in notes:
        log.warning("%s", note)
    store.notes.extend(notes)  # the command's outcome says them too
    return notes


def _already(store: Store, row: RunRow, outbox: Path | None = None) -> NightOutcome:
    """The outcome of a night that has already run (a second start the same night):
    nothing done, and where ``latest`` points (said plainly when it dangles)."""
    from wdn_control.records.run import GateRecord

    note = f"night {row.night} already ran (run {row.id}); nothing done"
    log.info("%s", note)
    g = GateRecord(bool(row.gate_passed), row.gate_reason or "", row.id)
    cur = store.current(row.site)
    words = latest_words(store, row.site, outbox) if outbox is not None else ""
    return NightOutcome(row.id, Path(row.published or row.folder), g,
                        cur is not None and cur.run_id == row.id, 0, "already ran", note, words,
                        tuple(store.notes))


def _age_days(newest: str | None, night: str) -> int | None:
    """Days from the history's newest clean day to the night (1: yesterday's)."""
    if newest is None:
        return None
    return (datetime.fromisoformat(night) - datetime.fromisoformat(newest)).days


def _stale(site: Site, demand: NightDemand, night: str) -> tuple[str, bool]:
    """What the night says of its history's age, and whether that holds it."""
    d, age = site.cfg.demand, _age_days(demand.newest, night)
    # a synthetic history is generated once, not delivered by a feed that could stop
    if d is None or d.synthetic or age is None or age <= d.max_age_days:
        return "", False
    hold = age > d.hold_age_days
    return (f"the demand history's newest clean day is {demand.newest}, {age} days before the "
            f"night {night} (more than [demand] {'hold_age_days' if hold else 'max_age_days'} = "
            f"{d.hold_age_days if hold else d.max_age_days:g}): "
            + ("the rules would be learned from old demand; check the historian feed "
               f"({d.history})" if hold else f"is the historian feed ({d.history}) current?")), hold


def _resumable(store: Store, site: Site, night: str, resume: bool | None,
               notes: list[str]) -> tuple[RunRow, NightDemand, NightInputs] | None:
    """The interrupted run to resume tonight, with its demand and inputs; every other
    interrupted run of the site is closed, each with a note that says why.

    A run resumes only on the inputs it started with (config, INP, the night's demand
    days: :class:`NightInputs`) and on its own night; a run of an earlier night is
    superseded by tonight's (its evaluations stay and the best join tonight's design); a
    run of a later night (a clock set back) is left for that night.
    """
    name = site.cfg.name
    found = None
    for row in sorted((r for r in store.runs(name) if r.status == "running"),
                      key=lambda r: -r.id):
        k = len(store.evaluations(row.id))
        why = None
        if resume is False:
            why = "--fresh was given"
        elif found is not None:
            why = f"run {found[0].id} is the newer interrupted run"
        elif row.night > night and resume is not True:  # the clock went back: not ours
            notes.append(f"run {row.id} of the later night {row.night} is interrupted; the "
                         f"clock says {night}: it is left for its own night")
            log.warning("%s", notes[-1])
            continue
        elif row.night < night and resume is not True:
            why = (f"it is superseded by tonight's night {night} (its {k} evaluation(s) stay in "
                   "the store; the best of them join tonight's design)")
        else:
            try:
                demand = night_demand(site, row.night)
                now = night_inputs(site, demand.scenarios)
            except InputError as exc:
                why = f"its inputs can no longer be read: {exc}"
            else:
                then = NightInputs.of_key(row.config_hash)
                legacy = then is None and row.config_hash == site.cfg.config_hash
                changed = [] if legacy or then == now else now.changed(then, site)
                if changed:
                    why = "; ".join(changed) + " since it started"
                else:
                    found = (row, demand, now)
                    continue
        store.finish_run(row.id, "abandoned")
        notes.append(f"run {row.id} of night {row.night} was interrupted and is abandoned: {why}")
        log.warning("%s", notes[-1])
    return found


def run_night(site: Site, resume: bool | None = None, stop: StopSignal | None = None,
              on_eval: Progress | None = None, today: str | None = None,
              again: bool = False, fresh_store: bool = False,
              clock: Callable[[], datetime] | None = None) -> NightOutcome:
    """The whole night's job, now.

    Parameters
    ----------
    site : the site (needs ``[nightly]``).
    resume : True: resume the killed run (error if none); False: start afresh; None
        (default): resume a killed run of the same night and inputs if there is one.
    stop : an event that stops the optimisation after the batch in flight.
    on_eval : progress callback.
    today : the night's date (ISO); default: today in the site's time zone.
    again : run a night that has already run once more (published as ``<night>-2``...);
        default: a second start of the same night does nothing and says so.
    fresh_store : start a new, empty store although the outbox holds earlier nights
        (default: a missing store is then refused, ops/custody).
    clock : now, an aware datetime (default: the machine's clock): a night started inside
        the site's window ends at its close at the latest (ops/window).
    """
    n = settings(site)
    name = site.cfg.name
    with night_lock(n.store, name), writer_store(n.store, name, n.outbox, create=True,
                                                 fresh_store=fresh_store) as store:
        recover(store, name, n.outbox)
        fault("start")
        night = today or night_of(n.timezone)
        space = ThresholdSpace(site.cfg.pumps)
        notes: list[str] = []
        pending = _resumable(store, site, night, resume, notes)
        if resume and pending is None:
            raise InputError(f"{n.store}: no interrupted nightly run of site {name!r} to resume"
                             + (f" ({'; '.join(notes)})" if notes else ""))
        if pending is not None:
            warm_up(site.cfg.execution.executor)  # the workers' imports overlap the night's start
            row, demand, inputs = pending
            run_id, night = row.id, row.night
            log.info("resuming run %s of %s from %d stored evaluations", run_id, night,
                     len(store.evaluations(run_id)))
            check_outbox(n.outbox)
        else:
            done = store.done_run(name, night)
            if done is not None and not again:
                out = _already(store, done, n.outbox)
                return replace(out, note="\n".join([*notes, out.note]))
            warm_up(site.cfg.execution.executor)
            demand = night_demand(site, night)  # a history that cannot serve: no run started
            inputs = night_inputs(site, demand.scenarios)
            check_outbox(n.outbox)
            cur = store.current(name)
            run_id = store.start_run(name, night, inputs.key(),
                                     lambda i: str(n.workdir / f"{night}-run{i}"), cur.id if cur else None)
        original_inp = site.cfg.network
        site = pin_network(site, n.workdir)  # the night's INP: no edit reaches it now
        row = store.run(run_id)
        # the deployment in force when this night started (a resumed night keeps its own)
        deployed = store.deployment(row.base_deployment) if row.base_deployment else None
        final = Path(row.published) if row.published else night_folder(n.outbox, night)
        if final.is_dir():  # published before a kill: the folder is whole, keep its verdict
            run, stopped, resumed = read_run(final), "budget", len(store.evaluations(run_id))
            g = run.gate if run.gate is not None else gate(run, n.gate_margin, run_id)
        else:
            base_x = space.vector_of(_named(deployed.thresholds)) if deployed else None
            warm = [base_x] if base_x is not None else []
            for named in store.best_evaluations(name, n.warm_best, run_id):
                w = space.vector_of(named)
                if w is not None and not any(np.allclose(w, v) for v in warm):
                    warm.append(w)
            plan = replace(plan_of(site, budget=n.budget), warm=tuple(warm), baseline_x=base_x,
                           baseline_label=(f"deployed rules (run {deployed.run_id})" if deployed
                                           else "current control"),
                           before=night, deadline_s=_deadline_s(n, clock), demand=demand)
            out = optimize_job(site, StoreJournal(store, run_id, space.names), plan,
                               on_eval=on_eval, stop=stop)
            if out.stopped == "interrupted":
                store.finish_run(run_id, "running")  # resumable: stays pending
                raise KeyboardInterrupt
            stopped, resumed = out.stopped, out.resumed
            g = gate(out.run, n.gate_margin, run_id, n.max_drift_m_per_day)
            stale, hold = _stale(site, demand, night)
            if stale:
                g = replace(g, passed=g.passed and not hold,
                            reason=(f"kept the deployed rules: {stale}" if g.passed and hold
                                    else f"{g.reason}; note: {stale}"))
                log.warning("%s", stale)
            if g.passed and n.manual_approval:
                g = replace(g, reason=g.reason.replace("published", "awaiting operator approval "
                                                       f"(wdn-control deploy --run {run_id})", 1))
            run = replace(out.run.with_gate(g), trend=_trend(store.runs(name), run_id))
        if network_changed(site, original_inp):
            notes.append(f"{original_inp} was edited during the night: the night learned and "
                         f"exported on the version it started with ({site.cfg.network}); the "
                         "next night uses the new one")
            log.warning("%s", notes[-1])
        deploy = g.passed and not n.manual_approval
        if not row.published:
            store.mark_publishing(run_id, str(final))
        fault("publishing")
        pub = publish_night(site, run, final)
        store.complete_run(run_id, dict(
            baseline_label=run.baseline.label, baseline_cost=run.baseline.cost,
            best_cost=run.best.cost if run.best else None, gate_passed=int(g.passed),
            gate_reason=g.reason, published=str(pub)),
            ("gate", str(pub), _listed(run)) if deploy else None)
        fault("deployed")
        if deploy:
            repoint_latest(n.outbox, pub)
            fault("latest")
        log.info("night %s run %s: %s", night, run_id, g.reason)
        return NightOutcome(run_id, pub, g, deploy, resumed, stopped, "\n".join(notes),
                            latest=latest_words(store, name, n.outbox, pub if deploy else None),
                            recovered=tuple(store.notes))


def _original_cost(row: RunRow) -> float | None:
    """Today's own control's cost on that night, from its published run.json (None where
    the folder is gone or older than the field)."""
    try:
        return read_run(Path(row.published)).original_cost if row.published else None
    except (WdnError, OSError, ValueError):
        return None


def _trend(rows: list[RunRow], run_id: int, nights: int = 14) -> tuple[dict[str, Any], ...]:
    """The site's last finished nights before this run, for the report's trend: each
    night's rules in force (its baseline), its best, its verdict and today's own control
    on its scenarios."""
    done = [r for r in rows if r.id != run_id and r.status == "done"][-nights:]
    return tuple({"night": r.night, "run_id": r.id, "baseline_cost": r.baseline_cost,
                  "baseline_label": r.baseline_label, "best_cost": r.best_cost,
                  "original_cost": _original_cost(r), "gate_passed": bool(r.gate_passed)}
                 for r in done)


def _listed(run: RunRecord) -> list[dict[str, Any]]:
    """The best thresholds as the store's deployments keep them."""
    assert run.best is not None
    return [asdict(t) for t in run.best.thresholds]


def _named(thresholds: list[dict[str, Any]]) -> dict[str, float]:
    """A deployment's thresholds by coordinate name."""
    return named_thresholds(ThresholdRecord(**t) for t in thresholds)


def history(site: Site) -> tuple[list[RunRow], list[Deployment], list[str]]:
    """``wdn-control runs``: the site's nightly runs and deployments, and what the reader
    should know about what it read (a read-only store, a missing write-ahead log). Opens
    the store read-only; never creates one."""
    n = settings(site)
    with reader_store(n.store, site.cfg.name, n.outbox) as st:
        problem = latest_problem(st, site.cfg.name, n.outbox)
        return (st.runs(site.cfg.name), st.deployments(site.cfg.name),
                list(st.notes) + ([problem] if problem else []))


def _check_folder(folder: Path, run_id: int, what: str, current: Deployment | None) -> None:
    """A run's published folder is there with its rules, or the command stops here."""
    missing = [f for f in ("run.json", "rules.inp", "scada.csv") if not (folder / f).is_file()]
    if missing:
        now = f"still run {current.run_id}" if current else "unchanged"
        raise InputError(f"{folder}: run {run_id}'s published folder is "
                         f"{'gone' if not folder.is_dir() else 'incomplete (no ' + ', '.join(missing) + ')'}: "
                         f"cannot {what} it; nothing was changed and latest is {now}")


def approve(site: Site, run_id: int) -> Path:
    """``wdn-control deploy --run ID``: an operator approves a run whose gate passed."""
    n = settings(site)
    with night_lock(n.store, site.cfg.name), writer_store(n.store, site.cfg.name, n.outbox) as store:
        recover(store, site.cfg.name, n.outbox)
        row = store.run(run_id)
        if row.site != site.cfg.name:
            raise InputError(f"run {run_id} belongs to site {row.site!r}, not {site.cfg.name!r}")
        if row.status != "done" or not row.gate_passed or not row.published:
            raise InputError(f"run {run_id} did not pass the safety gate ({row.gate_reason or row.status}): "
                             "it cannot be deployed")
        pub = Path(row.published)
        cur = store.current(site.cfg.name)
        if cur is not None and cur.run_id == run_id:
            raise InputError(f"run {run_id} is already the deployed run (latest -> {cur.folder})")
        _check_folder(pub, run_id, "deploy", cur)
        store.deploy(site.cfg.name, run_id, "approved", str(pub), _listed(read_run(pub)))
        fault("deployed")
        repoint_latest(n.outbox, pub)
        return pub


def rollback(site: Site) -> tuple[Path, int, str]:
    """Back to the deployment before the current one; ``latest`` repointed. Returns the
    folder, the run and what was done.

    The deployments in force form a chain (:meth:`Store.chain`): each rollback steps one
    link back, so rolling back twice goes two deployments back, never forth again; with
    nothing before the current deployment it is a clear error. The rollback row and its
    pending mark are one transaction, cleared when ``latest`` points at it: a rollback
    killed at any point and run again ends one step back, never two.
    """
    n = settings(site)
    name = site.cfg.name
    with night_lock(n.store, name), writer_store(n.store, name, n.outbox) as store:
        recover(store, name, n.outbox)
        pending = store.pending_rollback(name)
        if pending is not None:  # the rollback killed after its row: finished, not repeated
            latest = latest_of(n.outbox)
            if latest.kind != "link" or latest.target != Path(pending.folder).resolve():
                raise InputError(f"{n.store}: the rollback to run {pending.run_id} interrupted earlier is "
                                 f"recorded, but latest could not be pointed at its folder ("
                                 f"{'; '.join(store.notes) or latest.describe()}); nothing more was done")
            store.rollback_done(pending.id)
            done = (f"the rollback to run {pending.run_id} recorded at {pending.deployed_at}, whose "
                    f"command was interrupted, is now complete (latest -> {pending.folder}); nothing "
                    "more was rolled back: run rollback again to step further back")
            return Path(pending.folder), pending.run_id, done
        chain = store.chain(name)
        if len(chain) < 2:
            what = (f"run {chain[-1].run_id} is the only deployment in force (earlier ones were "
                    "rolled back already or there were none)" if chain else "no deployment yet")
            raise InputError(f"{n.store}: nothing to roll back to for site {name!r}: {what}")
        cur, prev = chain[-1], chain[-2]
        _check_folder(Path(prev.folder), prev.run_id, "roll back to", cur)
        fault("rollback")
        dep = store.roll_back(name, prev)
        fault("deployed")
        repoint_latest(n.outbox, Path(prev.folder))
        fault("latest")
        store.rollback_done(dep)
        return Path(prev.folder), prev.run_id, f"rolled back to run {prev.run_id}: latest -> {prev.folder}"
