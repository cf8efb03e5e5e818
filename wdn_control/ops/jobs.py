"""One function per job. The CLI calls these and renders what they return.

``optimize_job`` learns thresholds and returns the run's record, writing nothing but its
journal; ``write_run_folder`` (``ops.publish``) writes every file of a run once.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from wdn_control.errors import InputError
from wdn_control.fileio import check_output, make_folder, write_atomic
from wdn_control.formats.inpfile import InpText
from wdn_control.formats.thresholds_csv import read_thresholds_csv
from wdn_control.model.config import OptimizerSettings, SiteConfig
from wdn_control.model.demand import REFERENCE
from wdn_control.model.horizon import horizon_days
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.site import Site, check_target, load_site
from wdn_control.model.today import today_point
from wdn_control.onboard.check import check_site
from wdn_control.onboard.diagnosis import Diagnosis
from wdn_control.onboard.init import propose
from wdn_control.ops.execution import ClusterLost, lost_summary, make_executor, warm_up
from wdn_control.ops.gate import export_disagreement, gate
from wdn_control.ops.publish import write_run_folder
from wdn_control.optimize.journal import Journal, JsonlJournal, Record
from wdn_control.optimize.limits import limits_cost
from wdn_control.optimize.loop import (
    Progress,
    StopSignal,
    best_seen,
    run_loop,
)
from wdn_control.optimize.maximizer import FocusSearch, LocalSearch
from wdn_control.optimize.methods import Feasibility, TrustRegion, make_optimizer
from wdn_control.optimize.optimizer import Optimizer
from wdn_control.optimize.sources import count_sources
from wdn_control.optimize.space import SearchSpace
from wdn_control.records.resume import check_resume
from wdn_control.records.run import (
    LOG,
    RunRecord,
    ScenarioRecord,
    limits_of,
    now_utc,
    result_json,
    result_record,
    savings,
    software,
    tariff_of,
)
from wdn_control.scenarios.history import read_site_history
from wdn_control.scenarios.select import build_scenarios
from wdn_control.simulation.delivery import delivered_m3
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.multiday import (
    MAX_DRIFT_M_PER_DAY,
    drift_refusal,
    multiday_check,
)
from wdn_control.simulation.results import EvaluationResult
from wdn_control.simulation.simulator import Simulator

log = logging.getLogger(__name__)


def site_profiles(site: Site):
    """The site's cleaned demand days and its column -> patterns map (needs ``[demand]``).

    Returns
    -------
    profiles : DailyProfiles
    mapping : tuple of DemandColumn
    """
    d = site.cfg.demand
    return read_site_history(d, site.info.pattern_step_s), d.columns


def site_scenarios(site: Site, before: str | None = None):
    """The site's demand scenarios (and the cleaning report), or the INP's own day.

    Returns
    -------
    scenarios, report, objective
        ``report`` is None when the site has no demand history.
    """
    d = site.cfg.demand
    if d is None:
        return (REFERENCE,), None, "mean"
    prof, mapping = site_profiles(site)
    return _scenarios_of(site, prof, mapping, before), prof.report, d.objective


@dataclass(frozen=True)
class NightDemand:
    """A night's demand: its scenarios and the newest clean day they were drawn from."""

    scenarios: tuple
    objective: str
    newest: str | None  # ISO date; None: the site has no [demand] (the INP's own day)


def night_demand(site: Site, night: str) -> NightDemand:
    """The scenarios of the night ``night`` (days before it only) and its newest day."""
    d = site.cfg.demand
    if d is None:
        return NightDemand((REFERENCE,), "mean", None)
    prof, mapping = site_profiles(site)
    sc = _scenarios_of(site, prof, mapping, night)
    return NightDemand(tuple(sc), d.objective, max(x for x in prof.dates if x < night))


def _scenarios_of(site: Site, prof, mapping, before: str | None):
    d = site.cfg.demand
    clean = prof.dates
    if before is not None:  # the nightly job learns from the days up to yesterday
        prof = prof.head(sum(1 for x in prof.dates if x < before))
    if clean and not prof.dates:  # every clean day is on or after the night's date
        raise InputError(f"{d.history}: the history's {len(clean)} clean day(s) ({clean[0]} to "
                         f"{clean[-1]}) are all on or after the night's date {before}, and a "
                         "night learns from the days before it: is the system clock right "
                         f"(the night's date is today's in the site's time zone)?")
    if not prof.dates:
        rep = prof.report
        why: dict[str, int] = {}
        for n in rep.dropped:
            why[n.reason] = why.get(n.reason, 0) + 1
        said = "; ".join(f"{k}: {v} day(s)" for k, v in why.items()) or "no readings"
        raise InputError(f"{d.history}: no day survived cleaning ({rep.rows} row(s); {said}); "
                         "a day needs readings across its 24 h with no gap longer than "
                         "[demand] max_gap_hours"
                         + ("" if before is None else f", before {before}"))
    return build_scenarios(prof, mapping, site.info.patterns, d.select, d.window_days,
                           d.scenarios, config=site.cfg.path,
                           days=horizon_days(site.cfg, site.info))


def check_job(network: str | Path | None = None, config: str | Path | None = None) -> Diagnosis:
    """``wdn-control check``: the diagnosis of a network, or of a site on its scenarios."""
    if (network is None) == (config is None):
        raise InputError("check: give either NETWORK.inp or --config CFG")
    if config is None:
        return propose(network).diagnosis
    site = load_site(config)
    sc, _, objective = site_scenarios(site)
    return check_site(site, sc, objective)


def make_evaluator(site: Site, before: str | None = None,
                   demand: NightDemand | None = None) -> Evaluator:
    """The site's evaluator over its demand scenarios (``demand``'s, when given: the ones
    a night fixed when it started), with its robust objective."""
    if demand is not None:
        return Evaluator(site.cfg, site.info, demand.scenarios, demand.objective)
    sc, _, objective = site_scenarios(site, before)
    return Evaluator(site.cfg, site.info, sc, objective)


def inp_cost(site: Site, inp: InpText) -> float:
    """The evaluator's cost for exactly this INP text (opened as its own project)."""
    with Simulator(inp, site.info) as sim:
        return sim.run().cost


@dataclass(frozen=True)
class EvaluateOutcome:
    """What ``evaluate`` found: the result, today's control, and the exported INP if asked."""

    result: EvaluationResult
    baseline: EvaluationResult
    exported_inp: Path | None
    exported_inp_cost: float
    as_json: dict[str, Any]
    export_warning: str | None = None  # EPANET's run of the INP disagrees with the evaluator


def evaluate_job(site: Site, thresholds_csv: str | Path | None = None,
                 export_inp: str | Path | None = None) -> EvaluateOutcome:
    """Evaluate the current control, or thresholds from a CSV, and optionally export the INP."""
    if export_inp is not None:  # before the simulation, not after it
        check_target(export_inp, site.cfg, "--export-inp")
    with make_evaluator(site) as ev:
        x: np.ndarray | None = None
        if thresholds_csv is not None:
            x = read_thresholds_csv(thresholds_csv, ev.space, site.cfg.name)
        base = ev.baseline()
        res = base if x is None else ev.evaluate(x, label="given thresholds")
        text = ev.inp_text(x)
        out = write_atomic(export_inp, text.text) if export_inp is not None else None
        cost = inp_cost(site, text)
        rec = result_record(res, ev.space, exported_inp_cost=cost)
        why = export_disagreement(rec, site.cfg.currency, result_record(base, ev.space))
        d = result_json(rec)
        d.pop("trace", None)
        d["exported_inp_cost"] = round(cost, 6)
        if why is not None:
            d["export_warning"] = why
        if x is not None:
            d["baseline_cost"] = round(base.cost, 6)
        return EvaluateOutcome(res, base, out, cost, d, why)


@dataclass(frozen=True)
class RunPlan:
    """What a run is asked to do, beyond the site's config.

    Parameters
    ----------
    optimizer : the optimizer settings (the config's, with any command-line overrides).
    warm : points that join the initial design (warm start), m.
    baseline_x, baseline_label : thresholds to compare against instead of the INP's current
        control (the nightly job's deployed rules).
    before : use demand days before this date only (ISO; the nightly job).
    deadline_s : stop after this many seconds with the best so far.
    demand : the scenarios to use (the nightly job's, fixed when the night started);
        None: drawn from the site's history (``before``).
    """

    optimizer: OptimizerSettings
    warm: tuple[np.ndarray, ...] = ()
    baseline_x: np.ndarray | None = None
    baseline_label: str = "current control"
    before: str | None = None
    deadline_s: float | None = None
    demand: "NightDemand | None" = None


def site_timezone(cfg: SiteConfig) -> str:
    """The zone a site's clock times are in: the nightly job's, else the history's, else UTC."""
    if cfg.nightly is not None:
        return cfg.nightly.timezone
    return cfg.demand.timezone if cfg.demand is not None else "UTC"


def plan_of(site: Site, *, budget: int | None = None, acquisition: str | None = None,
            mode: str | None = None, seed: int | None = None) -> RunPlan:
    """The site's own plan, with command-line overrides of its optimizer settings."""
    o = site.cfg.optimizer
    return RunPlan(replace(o, budget=o.budget if budget is None else budget,
                           acquisition=o.acquisition if acquisition is None else acquisition,
                           mode=o.mode if mode is None else mode,
                           seed=o.seed if seed is None else seed))



@dataclass(frozen=True)
class OptimizeOutcome:
    """What ``optimize`` did: the run's record, how it stopped, what it resumed."""

    run: RunRecord
    stopped: str
    resumed: int


LOCAL_FIRST_MAX_DIM = 20  # "auto": the compass first up to this many thresholds, or from a known point


def resolved_method(o: OptimizerSettings, dim: int, warm: bool = False) -> OptimizerSettings:
    """The settings with ``method = "auto"`` made concrete.

    With a known point to start from (``warm``: today's control, at night the deployed
    rules), or a space of at most :data:`LOCAL_FIRST_MAX_DIM` thresholds (``dim``):
    ``local-then-model``, the compass from the best known point while it has moves of one
    threshold, then the constrained
    SMBO (margin rule, no trust region) and the compass's wider moves in turn. Its
    compass makes local search's moves, those that switched nothing last time after the
    others: on the onboarding networks it is at or below local search on every one, and
    lower on half (docs/onboarding_methods.md). Otherwise, a large space from a
    random design, where the design's best is a poor start for a compass and a sweep of
    its moves outlasts a night: the constrained SMBO alone (on the Net6 protocol, 48
    thresholds, 6,665 EUR/day on the mean against local search's 6,731)."""
    if o.method == "local-then-model":  # its model is the default's
        return replace(o, feasibility_rule="threshold", trust_region=False)
    if o.method != "auto":
        return o
    method = "local-then-model" if warm or dim <= LOCAL_FIRST_MAX_DIM else "constrained"
    return replace(o, method=method, feasibility_rule="threshold", trust_region=False)


def method_label(o: OptimizerSettings, dim: int, warm: bool = False) -> str:
    """The method a run uses, in words: ``constrained (threshold rule, trust region)``."""
    r = resolved_method(o, dim, warm)
    if o.acquisition == "random" and r.method != "local":
        return "random search"
    model = f"constrained ({r.feasibility_rule} rule{', trust region' if r.trust_region else ''})"
    if r.method == "local-then-model":
        return f"local, then {model}"
    return r.method if r.method != "constrained" else model


def _optimizer(space: SearchSpace, o: OptimizerSettings, warm: Sequence[np.ndarray]) -> Optimizer:
    o = resolved_method(o, space.dim, bool(warm))
    knobs: dict[str, Any] = {}
    if o.acquisition != "random":
        knobs = {"n_trees": o.n_trees, "lcb_beta": o.lcb_beta, "aei_noise": o.aei_noise,
                     "focus": FocusSearch(o.focus_points, o.focus_maxit, o.focus_restarts),
                     "local": LocalSearch(o.local_anchors, o.local_points),
                     "trust": (TrustRegion(failure_tol=o.trust_failure_tol,
                                        perturb_target=o.trust_perturb_target)
                            if o.trust_region else None),
                     "feasibility": Feasibility(o.feasibility_rule, o.gamma, o.p_min)}
    log.info("optimizer: %s", method_label(o, space.dim, bool(warm)))
    return make_optimizer(space, o.acquisition, o.seed, o.initial_design, list(warm),
                          method=o.method, near=o.design_near_today,
                          cap=len(warm) + o.initial_design + o.budget // 2, **knobs)


WEEK_CANDIDATES = 5  # the cheapest feasible candidates the multi-day check may try, and as
# many of the run's earlier incumbents after them


def _cheapest(records: Sequence[Record]) -> list[Record]:
    """The :data:`WEEK_CANDIDATES` cheapest feasible records, the earlier first at a tie."""
    return sorted((r for r in records if r.trial.feasible),
                  key=lambda r: (r.trial.cost, r.index))[:WEEK_CANDIDATES]


def week_candidates(records: Sequence[Record], base: EvaluationResult) -> list[Record]:
    """The candidates of the multi-day check, in the order it tries them: the
    :data:`WEEK_CANDIDATES` cheapest feasible records, then as many of the run's earlier
    incumbents (each feasible record cheaper than every one before it), the newest first.

    The cheapest are often neighbours of one point, and a tank they all draw down fails
    them all; each earlier incumbent is a step of the search back towards its start
    (today's control, which the week accepts). Only candidates cheaper than a feasible
    baseline are tried, but the cheapest always is (its check says why it is refused).
    """
    feasible = [r for r in records if r.trial.feasible]
    ranked = _cheapest(feasible)
    chain, best = [], float("inf")
    for r in feasible:
        if r.trial.cost < best:
            chain.append(r)
            best = r.trial.cost
    taken = {r.index for r in ranked}
    out = ranked + [r for r in reversed(chain) if r.index not in taken][:WEEK_CANDIDATES]
    return [r for k, r in enumerate(out) if not k or not base.feasible or r.trial.cost < base.cost]


def _week_checked(site: Site, ev: Evaluator, records: Sequence[Record], base: EvaluationResult,
                  plan: RunPlan, max_drift: float,
                  deadline: float | None = None) -> tuple[Record | None, dict]:
    """The run's best and its multi-day check: the first of :func:`week_candidates` whose 7
    consecutive days (tanks carried over) the gate accepts; else the cheapest, with the
    check that refuses it. A one-day evaluation cannot see a tank drawn down day after
    day: the week decides between candidates the day cannot tell apart.

    ``deadline`` (``time.monotonic()``, the night's): once it has passed, the earlier
    incumbents after the five cheapest are not tried, so that a night stopped at its
    window's close does not run five more weeks past it."""
    candidates = week_candidates(records, base)
    if not candidates:
        return None, {}
    cheapest = {r.index for r in _cheapest(records)}
    first, first_md, week, checked = candidates[0], {}, None, 0
    for k, r in enumerate(candidates):
        if r.index not in cheapest and deadline is not None and time.monotonic() >= deadline:
            log.warning("the deadline has passed: the multi-day check tries none of the run's "
                        "%d earlier incumbent(s) after its five cheapest candidates",
                        len(candidates) - k)
            break
        checked = k + 1
        check = multiday_check(site.cfg, site.info, ev.space, ev.scenarios, np.array(r.trial.x),
                               plan.baseline_x, base.label, inp_text=ev.engine_text,
                               storage=ev.storage(ev.scenarios[0]), baseline_run=week)
        week = check.baseline
        md = {**check.to_json(), "candidate_rank": k + 1}
        if k == 0:
            first_md = md
        if drift_refusal(md, max_drift, site.cfg.currency, check_cost=base.feasible) is None:
            return r, {**md, "candidates_checked": k + 1}
    return first, {**first_md, "candidates_checked": checked}  # the ones actually run


def optimize_job(site: Site, journal: Journal, plan: RunPlan, *,
                 on_eval: Progress | None = None, stop: StopSignal | None = None) -> OptimizeOutcome:
    """Learn thresholds for a site; return the run's record (nothing written but the journal).

    Parameters
    ----------
    site : the site.
    journal : where evaluations are kept as they complete; what it holds is resumed.
    plan : the optimizer settings, warm start, baseline and deadline of this run.
    on_eval : progress callback ``(record, result_or_None)``.
    stop : once set, the loop stops after the batch in flight.
    """
    o = plan.optimizer
    # the multi-day check's drift limit: the site's nightly gate's, so that "improved" and
    # the nightly verdict agree
    max_drift = (site.cfg.nightly.max_drift_m_per_day if site.cfg.nightly is not None
                 else MAX_DRIFT_M_PER_DAY)
    warm_up(site.cfg.execution.executor)
    with make_evaluator(site, plan.before, plan.demand) as ev:
        # the current control calibrates the limits; its trace is needed only when it is
        # also the baseline of the run
        base = ev.baseline(trace=plan.baseline_x is None)
        original = base.cost  # today's own control: the trend's fixed reference
        if plan.baseline_x is not None:
            base = ev.evaluate(np.asarray(plan.baseline_x, float), trace=True, label=plan.baseline_label)
        space = SearchSpace(ev.space, discrete=o.mode == "discrete")
        warm = list(plan.warm)
        today = today_point(ev.space, site.info.path)  # today's control, where thresholds
        if today is not None and not any(np.allclose(today, w) for w in warm):
            warm.append(today)
        opt = _optimizer(space, o, warm)
        # the design's size, also for a method that skips its random points (local search
        # from today's control spends them on moves): every method gets the same budget
        n_init = len(warm) + o.initial_design
        deadline = time.monotonic() + plan.deadline_s if plan.deadline_s else None
        ex = site.cfg.execution
        if ex.executor != "serial" and base.wall_s * 5 > ex.evaluation_timeout_s:
            log.warning("[execution] evaluation_timeout_s = %g s is less than 5 times the "
                        "baseline's own evaluation here (%.1f s): workers may be killed before "
                        "they answer", ex.evaluation_timeout_s, base.wall_s)
        try:
            executor = make_executor(ex.executor, ev, ex.n_workers(), ex.scheduler,
                                     ex.evaluation_timeout_s)
            try:
                loop = run_loop(opt, executor, journal, n_init + o.budget, on_eval=on_eval,
                                deadline=deadline, stop=stop, batch_size=ex.batch_size())
            finally:
                executor.close()
        except ClusterLost as exc:  # what was evaluated is kept: say so, and how to go on
            n = len(journal.replay())
            again = "run again" if plan.before else "run again with --resume"
            raise ClusterLost(f"{exc.what}; {n} evaluation(s) of this "
                              f"{'night' if plan.before else 'run'} are stored and it is "
                              f"resumable: {exc.remedy} and {again}", exc.remedy) from None
        if loop.abandoned:
            log.warning("stopped at the deadline: %d evaluation(s) of the last batch given up "
                        "(not recorded); going on with the %d made", loop.abandoned,
                        len(loop.records))
        lost, lost_why = lost_summary([r.trial.reasons for r in loop.records])
        if lost:
            log.warning("%s", lost_why)
        rec, multiday = _week_checked(site, ev, loop.records, base, plan, max_drift, deadline)
        best = None
        if rec is not None:
            x = np.array(rec.trial.x)
            res = ev.evaluate(x, trace=True, label="optimised")
            exported = inp_cost(site, ev.inp_text(x))  # the reference day, as exported
            best = result_record(res, ev.space, exported_inp_cost=exported)
        run = RunRecord(
            network=site.info.path.name, config_hash=site.cfg.config_hash, created_at=now_utc(),
            software=software(), mode=o.mode, acquisition=o.acquisition, seed=o.seed,
            currency=site.cfg.currency,
            scenarios=tuple(ScenarioRecord(s.name, s.weight, {k: tuple(v) for k, v in s.patterns.items()})
                            for s in ev.scenarios),
            objective=ev.objective, best_seen=tuple(best_seen(loop.records)),
            baseline=result_record(base, ev.space), best=best,
            savings=savings(base.cost, best.cost if best is not None else None),
            site=site.cfg.name, config_path=str(site.cfg.path), flow_units=site.info.flow_units,
            timezone=site_timezone(site.cfg), original_cost=original, initial_design=n_init, budget=o.budget, stopped=loop.stopped,
            resumed_evaluations=loop.resumed,
            feasible_evaluations=sum(r.trial.feasible for r in loop.records),
            lost_evaluations=lost, lost_reason=lost_why,
            proposal_sources=count_sources(r.trial.phase for r in loop.records),
            optimizer=method_label(o, space.dim, bool(warm)),
            execution={"executor": ex.executor, "workers": executor.workers,
                       "batch": ex.batch_size(), "evaluation_timeout_s": ex.evaluation_timeout_s},
            coordinates=ev.space.names,
            night=plan.before or "", limits=limits_of(site.cfg.feasibility, site.cfg.pumps, max_drift),
            tariff=tariff_of(site.cfg.tariff, site.info.start_clock_s),
            delivered_m3=delivered_m3(site.info.path, {s.name: s.patterns for s in ev.scenarios}, ev.days),
            horizon_days=ev.days,
            synthetic_demand=bool(site.cfg.demand and site.cfg.demand.synthetic),
            multiday=multiday,
            limits_cost=tuple(asdict(c) for c in limits_cost(
                [r.trial for r in loop.records], best.cost if best is not None else base.cost)))
        # never worse than today: rules count as optimised only when they beat the baseline
        # on the same scenarios, as the nightly gate (with no margin) would have it
        g = gate(run, 0.0, max_drift=max_drift)
        run = replace(run, improved=g.passed, improved_reason=g.reason.split(": ", 1)[-1])
    return OptimizeOutcome(run, loop.stopped, loop.resumed)


def optimize_folder(site: Site, out_dir: str | Path, plan: RunPlan, *, resume: bool = False,
                    on_eval: Progress | None = None, stop: StopSignal | None = None) -> OptimizeOutcome:
    """``wdn-control optimize``: a run journalled in ``out_dir/evaluations.jsonl``, then its
    folder written (run.json, the exports when something feasible was found, report.html)."""

    folder = Path(out_dir)
    check_output(folder, "--out", folder=True)
    journal = JsonlJournal(folder / LOG, ThresholdSpace(site.cfg.pumps).names)
    if not resume and not journal.is_empty():
        raise InputError(f"{journal.path}: an evaluation log is already there; use --resume to "
                         "continue that run or choose another output folder")
    if resume:  # the log must be this run's: same config, seed and method
        o = plan.optimizer
        check_resume(folder, config_hash=site.cfg.config_hash, seed=o.seed, mode=o.mode,
                     acquisition=o.acquisition)
    make_folder(folder, "run folder")
    out = optimize_job(site, journal, plan, on_eval=on_eval, stop=stop)
    write_run_folder(site, out.run, folder, exports=bool(out.run.improved))
    return out
