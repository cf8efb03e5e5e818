"""One function per job. The CLI calls these and renders what they return."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wdn_control.fileio import write_atomic
from wdn_control.formats.inpfile import InpText
from wdn_control.formats.thresholds_csv import read_thresholds_csv
from wdn_control.model.site import Site
from wdn_control.records.serialize import result_dict
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.results import EvaluationResult
from wdn_control.simulation.simulator import Simulator


def site_profiles(site: Site):
    """The site's cleaned demand days and its column -> patterns map (needs ``[demand]``).

    Returns
    -------
    profiles : DailyProfiles
    mapping : list of ColumnMap
    """
    from wdn_control.scenarios.history import read_history
    from wdn_control.scenarios.select import ColumnMap

    d = site.cfg.demand
    prof = read_history(d.history, d.timestamp, [c.column for c in d.columns], d.timezone,
                        site.info.pattern_step_s, d.max_gap_hours, d.spike_factor)
    return prof, [ColumnMap(c.column, c.patterns) for c in d.columns]


def site_scenarios(site: Site, before: str | None = None):
    """The site's demand scenarios (and the cleaning report), or the INP's own day.

    Returns
    -------
    scenarios, report, objective
        ``report`` is None when the site has no demand history.
    """
    from wdn_control.errors import InputError
    from wdn_control.model.demand import REFERENCE
    from wdn_control.scenarios.select import build_scenarios

    d = site.cfg.demand
    if d is None:
        return (REFERENCE,), None, "mean"
    prof, mapping = site_profiles(site)
    if before is not None:  # the nightly job learns from the days up to yesterday
        prof = prof.head(sum(1 for x in prof.dates if x < before))
    if not prof.dates:
        raise InputError(f"{d.history}: no day survived cleaning; see the report of "
                         "'wdn-control scenarios'")
    sc = build_scenarios(prof, mapping, site.info.patterns, d.select, d.window_days, d.scenarios)
    return sc, prof.report, d.objective


def make_evaluator(site: Site, before: str | None = None) -> Evaluator:
    """The site's evaluator over its demand scenarios, with its robust objective."""
    sc, _, objective = site_scenarios(site, before)
    return Evaluator(site.cfg, site.info, sc, objective)


def inp_cost(site: Site, inp: InpText) -> float:
    """The evaluator's cost for exactly this INP text (opened as its own project)."""
    with Simulator(inp, site.info) as sim:
        return sim.run().cost


@dataclass(frozen=True)
class EvaluateOutcome:
    """What ``evaluate`` found."""

    result: EvaluationResult
    baseline: EvaluationResult
    exported_inp: Path | None
    exported_inp_cost: float

    def as_dict(self, ev: Evaluator) -> dict[str, Any]:
        d = result_dict(self.result, ev.space)
        d["exported_inp_cost"] = round(self.exported_inp_cost, 6)
        if self.result.x is not None:
            d["baseline_cost"] = round(self.baseline.cost, 6)
        return d


def evaluate_job(site: Site, thresholds_csv: str | Path | None = None,
                 export_inp: str | Path | None = None) -> tuple[EvaluateOutcome, Evaluator]:
    """Evaluate the current control, or thresholds from a CSV, and optionally export the INP.

    Returns
    -------
    outcome, evaluator
        the caller closes the evaluator.
    """
    ev = make_evaluator(site)
    x: np.ndarray | None = None
    if thresholds_csv is not None:
        x = read_thresholds_csv(thresholds_csv, ev.space)
    base = ev.baseline()
    res = base if x is None else ev.evaluate(x, label="given thresholds")
    text = ev.inp_text(x)
    out = write_atomic(export_inp, text.text) if export_inp is not None else None
    return EvaluateOutcome(res, base, out, inp_cost(site, text)), ev


def improves(run: dict[str, Any], margin: float = 0.0) -> bool:
    """The nightly gate's test (``ops.nightly.gate``) of a run: its best is feasible on
    every scenario and, when the baseline is, costs at most ``1 - margin`` times it."""
    base, best = run["baseline"], run.get("best")
    if best is None or not best["feasible"]:
        return False
    return not base["feasible"] or best["cost"] <= base["cost"] * (1.0 - margin)


@dataclass(frozen=True)
class OptimizeOutcome:
    """What ``optimize`` did: the run folder, its run.json content, how it stopped."""

    folder: Path
    run: dict[str, Any]
    stopped: str
    resumed: int


def optimize_job(site: Site, out_dir: str | Path, *, budget: int | None = None,
                 acquisition: str | None = None, mode: str | None = None,
                 seed: int | None = None, resume: bool = False,
                 on_eval: Any = None, deadline_s: float | None = None,
                 warm: list[np.ndarray] | None = None, baseline_x: np.ndarray | None = None,
                 baseline_label: str = "deployed rules", before: str | None = None,
                 stop: Any = None, report: bool = True) -> OptimizeOutcome:
    """Learn thresholds for a site; write run.json, the evaluation log and the exports.

    Parameters
    ----------
    site : the site.
    out_dir : the run folder (created).
    budget, acquisition, mode, seed : override the site config's optimizer settings.
    resume : continue the run whose log is in ``out_dir``.
    on_eval : progress callback ``(record, result_or_None)``.
    deadline_s : stop after this many seconds with the best so far.
    warm : points that join the initial design (warm start).
    baseline_x, baseline_label : thresholds to compare against instead of the INP's current
        control (the nightly job's deployed rules).
    before : use demand days before this date only (ISO).
    stop : an event that, once set, stops the loop after the evaluation in flight.
    report : write report.html.
    """
    import time
    from dataclasses import replace

    from wdn_control.optimize.loop import best_record, best_seen, run_loop
    from wdn_control.optimize.maximizer import FocusSearch, LocalSearch
    from wdn_control.optimize.optimizer import make_optimizer
    from wdn_control.optimize.space import SearchSpace
    from wdn_control.records.run import LOG, RUN_JSON, build_run

    o = site.cfg.optimizer
    o = replace(o, budget=o.budget if budget is None else budget,
                acquisition=o.acquisition if acquisition is None else acquisition,
                mode=o.mode if mode is None else mode, seed=o.seed if seed is None else seed)
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    with make_evaluator(site, before) as ev:
        # the current control calibrates the limits; its trace is needed only when it is
        # also the baseline of the run
        base = ev.baseline(trace=baseline_x is None)
        if baseline_x is not None:
            base = ev.evaluate(np.asarray(baseline_x, float), trace=True, label=baseline_label)
        space = SearchSpace(ev.space, discrete=o.mode == "discrete")
        from wdn_control.model.today import today_point

        warm = list(warm or [])
        today = today_point(ev.space, site.info.path)  # today's control, where thresholds
        if today is not None and not any(np.allclose(today, w) for w in warm):
            warm.append(today)
        opt = make_optimizer(space, o.acquisition, o.seed, o.initial_design, warm,
                             **({} if o.acquisition == "random" else dict(
                                 n_trees=o.n_trees, lcb_beta=o.lcb_beta, aei_noise=o.aei_noise,
                                 focus=FocusSearch(o.focus_points, o.focus_maxit, o.focus_restarts),
                                 local=LocalSearch(o.local_anchors, o.local_points))))
        n_init = len(opt.initial)
        deadline = time.monotonic() + deadline_s if deadline_s else None
        from wdn_control.ops.execution import make_executor

        x = site.cfg.execution
        executor = make_executor(x.executor, ev, x.n_workers(), x.scheduler)
        try:
            loop = run_loop(ev, opt, n_init + o.budget, folder / LOG, on_eval, deadline, resume,
                            stop, executor, x.q())
        finally:
            executor.close()
        rec = best_record(loop.records)
        best = exported = None
        if rec is not None:
            best = ev.evaluate(np.array(rec.trial.x), trace=True, label="optimised")
            exported = inp_cost(site, ev.inp_text(np.array(rec.trial.x)))
        run = build_run(
            network=site.info.path.name, config_hash=site.cfg.config_hash, mode=o.mode,
            acquisition=o.acquisition, seed=o.seed, currency=site.cfg.currency,
            scenarios=[{"name": s.name, "weight": s.weight,
                        "patterns": {k: list(v) for k, v in s.patterns.items()}}
                       for s in ev.scenarios],
            objective=ev.objective,
            best_seen=best_seen(loop.records), baseline=base, best=best,
            exported_inp_cost=exported, space=ev.space,
            extra={"site": site.cfg.name, "config_path": str(site.cfg.path),
                   "flow_units": site.info.flow_units, "initial_design": n_init, "budget": o.budget,
                   "stopped": loop.stopped, "resumed_evaluations": loop.resumed,
                   "feasible_evaluations": sum(r.trial.feasible for r in loop.records),
                   "execution": {"executor": x.executor, "workers": executor.workers, "batch": x.q()},
                   "coordinates": list(ev.space.names)})
        # never worse than today: rules are exported only when they beat the baseline on
        # the same scenarios
        run["improved"] = improves(run)
        write_atomic(folder / RUN_JSON, json.dumps(run, indent=1) + "\n")
        if run["improved"]:
            from wdn_control.export import write_exports
            write_exports(site, ev, run, folder)
    if report:
        from wdn_control.report import write_report
        write_report(folder, unit=site.cfg.export.scada_pressure_unit)
    return OptimizeOutcome(folder, run, loop.stopped, loop.resumed)
