"""Rich terminal rendering of results (presentation only).

The consoles are built with ``markup=False``: an id or a message from a file is printed as
it is, never read as a style tag. Styles are given as :class:`rich.text.Text` spans.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Self

from rich.console import Console
from rich.table import Table
from rich.text import Text

from wdn_control.model.demand import DemandScenario
from wdn_control.model.site import Site
from wdn_control.ops.jobs import EvaluateOutcome, OptimizeOutcome
from wdn_control.ops.nightly import NightOutcome
from wdn_control.ops.store import Deployment, RunRow
from wdn_control.optimize.journal import Record
from wdn_control.optimize.limits import describe_limit_cost
from wdn_control.optimize.sources import describe_sources
from wdn_control.records.serialize import run_clock
from wdn_control.scenarios.history import CleaningReport
from wdn_control.simulation.results import EvaluationResult


def render_result(con: Console, res: EvaluationResult, currency: str) -> None:
    """Per-scenario summary: cost, energy, pumps, tanks, verdict with reasons."""
    verdict = Text("feasible", "green") if res.feasible else Text("infeasible", "red")
    days = max((s.run.days for s in res.per_scenario), default=1)
    span = "the day" if days == 1 else f"the {days} days"
    each = "" if days == 1 else f", {days} consecutive days each"
    con.print(Text.assemble((res.label, "bold"), f": {res.cost:.2f} {currency}/day ({res.objective} over "
                            f"{len(res.per_scenario)} scenario(s){each}), {res.energy_kwh:.1f} kWh/day, ",
                            verdict))
    if res.completed and res.cost != res.energy_cost:
        con.print(f"  storage-fair: energy {res.energy_cost:.2f} {currency}/day "
                  f"{res.cost - res.energy_cost:+.2f} for the water the tanks end {span} short of "
                  "their start (negative: stored water)")
    for s in res.per_scenario:
        r = s.run
        if not r.completed:
            con.print(f"  {s.scenario}: simulation failed: {r.error.text if r.error else '?'}")
            continue
        t = Table(title=f"{s.scenario}: pumps", show_edge=False)
        for c in ("pump", "kWh", f"cost {currency}", "starts", "hours ON", "peak kW"):
            t.add_column(c, justify="right")
        for p in r.pumps:
            t.add_row(p.pump, f"{p.energy_kwh:.1f}", f"{p.cost:.2f}", str(p.starts),
                      f"{p.hours_on:.2f}", f"{p.peak_kw:.1f}")
        con.print(t)
        t = Table(title=f"{s.scenario}: tanks (m)", show_edge=False)
        for c in ("tank", "start", "end", "min", "max", "limits"):
            t.add_column(c, justify="right")
        for k in r.tanks:
            t.add_row(k.tank, f"{k.start_m:.2f}", f"{k.end_m:.2f}", f"{k.min_m:.2f}", f"{k.max_m:.2f}",
                      f"{k.min_limit_m:.2f}-{k.max_limit_m:.2f}")
        con.print(t)
        for tank, dv, value in (s.storage.changes(r) if s.storage is not None else ()):
            con.print(f"  tank {tank}: {dv:+.1f} m³ over {span}, valued {value:+.2f} {currency}"
                      + ("" if days == 1 else f" ({value / days:+.2f} {currency}/day)"))
        con.print(f"  lowest pressure at a demand junction: {r.min_pressure_m:.2f} m at "
                  f"{r.min_pressure_node}, {run_clock(r.min_pressure_time_s)}; demand charge "
                  f"{r.demand_cost:.2f} {currency}; {r.n_steps} hydraulic steps")
        for v in s.violations:
            con.print(Text.assemble("  ", ("x", "red"), f" {v.check}: {v.message}"))


def render_evaluation(con: Console, site: Site, outcome: EvaluateOutcome) -> None:
    """The ``evaluate`` command's output."""
    cur = site.cfg.currency
    render_result(con, outcome.result, cur)
    if outcome.result.x is not None:
        d = outcome.baseline.cost - outcome.result.cost
        con.print(f"current control: {outcome.baseline.cost:.2f} {cur}/day; difference "
                  f"{d:+.2f} {cur}/day")
    if outcome.exported_inp is not None:
        con.print(f"wrote {outcome.exported_inp} (EPANET's run of it alone: "
                  f"{outcome.exported_inp_cost:.2f} {cur}/day)")
    if outcome.export_warning is not None:
        con.print(Text.assemble(("warning", "yellow"), f": {outcome.export_warning}"))


class OptimizeProgress:
    """A rich progress bar: evaluations done, best seen, share feasible, ETA.

    The ETA is the evaluations left times this run's measured time per evaluation (the
    mean interval between evaluations finished here, so batches and workers count; the
    first one's own time before there is an interval); evaluations resumed from a log
    take no time and do not count."""

    def __init__(self, con: Console, total: int, currency: str) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        self.currency = currency
        self.best = float("inf")
        self.n = self.feasible = 0
        self.progress = Progress(
            TextColumn("optimising", style="bold", markup=False), BarColumn(), MofNCompleteColumn(),
            TextColumn("best {task.fields[best]}", markup=False),
            TextColumn("feasible {task.fields[share]}", markup=False),
            TimeElapsedColumn(), TextColumn("ETA {task.fields[eta]}", markup=False), console=con)
        self.task = self.progress.add_task("opt", total=total, best="-", share="-", eta="-:--:--")
        self._done: list[float] = []  # monotonic times at which evaluations of this run ended
        self._first_s = 0.0

    def __enter__(self) -> Self:
        # the bar appears with the first evaluation: a night that already ran shows none
        self._started = False
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if not self._started:
            return
        if exc_type is None and self.n:  # a finished run ends full, whatever it planned
            self.progress.update(self.task, total=self.n, completed=self.n, eta=_hms(0))
        self.progress.stop()

    def update(self, rec: Record, res: EvaluationResult | None) -> None:
        if not self._started:
            self.progress.start()
            self._started = True
        t = rec.trial
        self.n += 1
        if t.feasible:
            self.feasible += 1
            self.best = min(self.best, t.cost)
        best = f"{self.best:.2f} {self.currency}" if self.best < float("inf") else "-"
        # warm starts (today's control, deployed rules) join the design: the total follows
        total = max(self.progress.tasks[0].total or 0, self.n)
        if res is not None:  # evaluated here, not read back from a log
            self._done.append(time.monotonic())
            self._first_s = self._first_s or float(res.wall_s)
        self.progress.update(self.task, advance=1, best=best, total=total,
                             share=f"{100 * self.feasible / self.n:.0f}%",
                             eta=_hms(max(0, total - self.n) * self.seconds_per_evaluation()))

    def seconds_per_evaluation(self) -> float:
        """This run's measured wall time per evaluation (s); 0 before the first."""
        d = self._done
        return (d[-1] - d[0]) / (len(d) - 1) if len(d) > 1 else self._first_s


def _hms(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _split(r: Any) -> str:
    """`` (energy X, stored water +Y)`` when the cost holds a storage value."""
    if r.energy_cost is None or not r.storage_value:
        return ""
    return f" (energy {r.energy_cost:.2f}, stored water {r.storage_value:+.2f})"


def render_run(con: Console, folder: Path, outcome: OptimizeOutcome) -> None:
    """Summary after ``optimize``."""
    run = outcome.run
    cur = run.currency
    con.print(f"run folder: {folder}  ({run.evaluations} evaluations, "
              f"{run.feasible_evaluations} feasible; stopped: {outcome.stopped}"
              + (f"; {outcome.resumed} resumed from the log" if outcome.resumed else "") + ")")
    if run.proposal_sources:
        con.print(f"proposals: {describe_sources(run.proposal_sources)}")
    if run.baseline.cost is None:  # today's control itself did not run: every saving is unknown
        why = next((d["error"]["text"] for d in run.baseline.per_scenario if d.get("error")),
                   "its simulation failed")
        con.print(Text.assemble(("current control: not simulated", "red"), f" ({why})"), soft_wrap=True)
    else:
        con.print(f"current control: {run.baseline.cost:.2f} {cur}/day{_split(run.baseline)}")
    costly = [c for c in run.limits_cost if (c.get("saving") or 0) > 0]
    if costly:  # the utility's trade, not the tool's: said, never acted on
        con.print(Text(f"the limit that costs most: {describe_limit_cost(costly[0], cur)} "
                       f"({len(costly)} limit(s) in the report's 'What the limits cost')"), soft_wrap=True)
    con.print(f"report: {folder / 'report.html'}")
    if run.best is None or run.savings is None:
        what = run.lost_reason if run.lost_evaluations else "no feasible thresholds found"
        con.print(Text.assemble((what, "red"), ": nothing exported"))
        return
    sv = run.savings
    if run.improved is False:
        con.print(Text.assemble(("not improved", "yellow"), f": {run.improved_reason}; keep the current "
                                "control: no rules exported"))
        return
    share = f" ({sv.percent:.1f} %)" if sv.percent is not None else ""
    con.print(f"optimised: {run.best.cost:.2f} {cur}/day{_split(run.best)}; saving {sv.per_day:.2f} "
              f"{cur}/day{share}, {sv.per_year:.0f} {cur}/year")
    t = Table(title="Learned thresholds (m at the sensor)", show_edge=False)
    for c in ("pump", "period", "sensor", "window", "ON below", "OFF above"):
        t.add_column(c)
    for th in run.best.thresholds:
        t.add_row(th.pump, th.period, th.sensor, f"{th.start}-{th.end}",
                  f"{th.on_below_m:.2f}", f"{th.off_above_m:.2f}")
    con.print(t)


def render_night(con: Console, outcome: NightOutcome) -> None:
    """The nightly job's verdict and where it published."""
    for note in outcome.recovered:  # what the start found and did
        con.print(Text(f"note: {note}", "yellow"), soft_wrap=True)
    if outcome.note:  # the night had already run: nothing was done
        con.print(outcome.note)
    con.print(Text(outcome.gate.reason, "green" if outcome.gate.passed else "yellow"))
    if outcome.stopped == "deadline":
        con.print("stopped at the deadline ([nightly] deadline_minutes): the verdict is on the "
                  "evaluations made by then")
    con.print(f"run {outcome.run_id}: published {outcome.folder}")
    if outcome.latest:  # what latest is now: only what this command did
        con.print(Text(outcome.latest, "green" if outcome.latest.startswith("latest repointed") else
                       ("red" if "lost its published folder" in outcome.latest or "dangles" in outcome.latest
                        else "")), soft_wrap=True)
    con.print(f"report: {outcome.report}")



_BARS = "▁▂▃▄▅▆▇█"


def sparkline(values: Any) -> str:
    """A one-line profile of a day's multipliers."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    if v.size == 0 or np.ptp(v) == 0:
        return _BARS[0] * v.size
    k = np.round((v - v.min()) / np.ptp(v) * (len(_BARS) - 1)).astype(int)
    return "".join(_BARS[i] for i in k)


def render_scenarios(con: Console, site: Site, scenarios: Sequence[DemandScenario],
                     report: CleaningReport | None, objective: str) -> None:
    """The ``scenarios`` command's output."""
    if report is None:
        con.print("this site has no [demand] history: the INP's own demand day is the only scenario")
        return
    t = Table(title=f"Demand scenarios ({site.cfg.demand.select}, objective {objective})")
    for c in ("scenario (day)", "weight", "pattern", "mean multiplier", "profile 00-24 h"):
        t.add_column(c)
    for s in scenarios:
        for pid, mult in s.patterns.items():
            t.add_row(s.name, f"{s.weight:.3f}", pid, f"{sum(mult) / len(mult):.3f}", sparkline(mult))
    con.print(t)
    con.print(f"weights sum to {sum(s.weight for s in scenarios):.6f}")
    r = report
    con.print(Text.assemble(("cleaning report", "bold"), f" for {r.file} ({r.format}): {r.rows} rows; {r.duplicates} duplicated "
              f"timestamps dropped; {r.missing} empty, {r.negative} negative and {r.spikes} "
              f"spike values removed; {r.interpolated_steps} steps interpolated; "
              f"{len(r.kept)} days kept, {len(r.dropped)} dropped"))
    t = Table(title="Days dropped or noted")
    t.add_column("day")
    t.add_column("kept")
    t.add_column("why")
    for d in r.days:
        if not d.kept or d.reason:
            t.add_row(d.date, "yes" if d.kept else "no", d.reason)
    con.print(t)


def render_runs(con: Console, site: Site, rows: Sequence[RunRow], deps: Sequence[Deployment]) -> None:
    """``wdn-control runs``."""
    cur = site.cfg.currency
    current = deps[-1].run_id if deps else None
    deployed = {d.run_id for d in deps}
    # the currency in the title: headers as short as their figures, so that an 80-column
    # terminal keeps every column (rich gives a folding column what the others leave)
    t = Table(title=f"Nightly runs of {site.cfg.name} ({cur}/day)")
    for c in ("id", "night", "status", "baseline", "best", "saving", "gate", "deployed"):
        # the night, the verdicts and the figures are never cut; the baseline's label folds
        t.add_column(c, no_wrap=c != "baseline", overflow="fold" if c == "baseline" else "ellipsis",
                     min_width=10 if c == "night" else None)
    for r in rows:
        sav = (r.baseline_cost - r.best_cost) if r.baseline_cost is not None and r.best_cost is not None else None
        t.add_row(str(r.id), r.night, r.status,
                  f"{r.baseline_cost:.2f} ({r.baseline_label})" if r.baseline_cost is not None else "-",
                  f"{r.best_cost:.2f}" if r.best_cost is not None else "-",
                  f"{sav:.2f}" if sav is not None else "-",
                  "-" if r.gate_passed is None else ("passed" if r.gate_passed else "failed"),
                  "current" if r.id == current else ("earlier" if r.id in deployed else "no"))
    con.print(t)


def render_fit(con: Console, f: Any) -> None:
    """The fleet's estimate before its nights (``nightly --fleet``): its verdict, and the
    line of each site it cuts, as plain text."""
    con.print(Text(f.summary(), "" if f.fits else "yellow"), soft_wrap=True)
    for sf in f.sites:
        if sf.status not in ("fits", "not estimated"):
            con.print(Text("  " + sf.line(), "yellow"), soft_wrap=True)


def render_site_night(con: Console, sn: Any) -> None:
    """One site's line of a fleet's night (``nightly --fleet``), as plain text."""
    con.print(Text(sn.line(), "" if sn.ran else "red"), soft_wrap=True)


def render_fleet_runs(con: Console, sites: Sequence[Any]) -> None:
    """``wdn-control runs --fleet``: every site's last night and whether its rules are in force."""
    t = Table(title="Fleet: the last night of every site")
    for c in ("site", "config", "night", "status", "baseline", "best", "saving", "gate", "deployed"):
        t.add_column(c, overflow="fold")
    for s in sites:
        r = s.last
        if r is None:
            t.add_row(Text(s.site), Text(s.config.name), "-", Text(s.error or "no night yet",
                                                                  "red" if s.error else ""),
                      "-", "-", "-", "-", "-")
            continue
        sav = (r.baseline_cost - r.best_cost) if r.baseline_cost is not None and r.best_cost is not None else None
        t.add_row(Text(s.site), Text(s.config.name), r.night, r.status,
                  f"{r.baseline_cost:.2f}" if r.baseline_cost is not None else "-",
                  f"{r.best_cost:.2f}" if r.best_cost is not None else "-",
                  f"{sav:.2f} {s.currency}/day" if sav is not None else "-",
                  "-" if r.gate_passed is None else ("passed" if r.gate_passed else "failed"),
                  "current" if s.current is not None and s.current.run_id == r.id else "no")
    con.print(t)


# --- onboarding: info, init, check -----------------------------------------------------------
# Ids and texts from the INP are shown as plain text (rich Text), never read as markup.

def _plain(*parts: Any) -> Any:
    from rich.text import Text

    return Text(" ".join(str(p) for p in parts))


def _cell(v: Any) -> Any:
    from rich.text import Text

    return Text(str(v))


def render_diagnosis(con: Console, diag: Any) -> None:
    """The findings, fatal first: severity, what, where, when, and what to do."""
    from rich.text import Text

    if not diag.findings:
        con.print(Text("diagnosis: nothing found that stands in the way of threshold control",
                       style="green"))
        return
    n_f = len(diag.fatal)
    n_i = sum(1 for f in diag.findings if f.severity == "info")
    n_w = len(diag.findings) - n_f - n_i
    con.print(Text(f"diagnosis: {n_f} fatal, {n_w} warning(s)" + (f", {n_i} note(s)" if n_i else ""),
                   style="bold red" if n_f else "bold yellow" if n_w else "bold green"))
    for f in diag.findings:
        head = Text(f"{f.severity.upper()} ", style={"fatal": "bold red", "info": "green"}.get(f.severity, "yellow"))
        head.append(f"[{f.code}] {f.what}")
        con.print(head)
        if f.where:
            con.print(_plain("  where:", ", ".join(f.where)))
        if f.when:
            con.print(_plain("  when: ", f.when))
        if f.todo:
            con.print(_plain("  do:   ", f.todo))
    if n_f:
        con.print(Text("no meaningful problem can be posed until the fatal findings are fixed",
                       style="bold red"))


def _grid_text(g: Any) -> str:
    return f"{g.min_m:g}-{g.max_m:g}/{g.step_m:g}"


def render_plan(con: Console, prop: Any) -> None:
    """Per pump: controlled or not, its sensor, today's range, the grids; then why."""
    t = Table(title="Sensors and grids (m)", show_edge=False, expand=False)
    for c in ("pump", "ctl", "sensor", "today", "lower", "upper"):
        t.add_column(c, overflow="fold")
    for p in prop.pumps:
        rng = f"{p.range_m[0]:.2f}-{p.range_m[1]:.2f}" if p.range_m and abs(p.range_m[0]) < 1e5 else "-"
        t.add_row(_cell(p.pump), _cell("yes" if p.controlled else "no"),
                  _cell(f"{p.sensor} ({p.sensor_kind})" if p.sensor else "-"), _cell(rng),
                  _cell(_grid_text(p.grids.lower) if p.grids else "-"),
                  _cell(_grid_text(p.grids.upper) if p.grids else "-"))
    con.print(t)
    for c in prop.choices:
        con.print(_plain(f"- {c.subject}: {c.choice}."))
        con.print(_plain(f"  {c.why}"))


def render_info(con: Console, prop: Any) -> None:
    """``wdn-control info``: readable in 80 columns."""
    i = prop.info
    con.print(_plain(f"{i.path.name}: {len(i.junctions)} junctions, {len(i.pumps)} pumps, "
                     f"{len(i.tanks)} tanks; units {i.flow_units} (pressure {i.pressure_unit}); "
                     f"duration {i.duration_s / 3600:g} h (runs 24 h), hydraulic step "
                     f"{i.hydraulic_step_s} s, pattern step {i.pattern_step_s} s"))
    t = Table(title="Pumps", show_edge=False)
    for c in ("pump", "suction", "discharge", "status", "controls"):
        t.add_column(c, overflow="fold")
    for p in i.pumps:
        n = sum(p.id in c.targets for c in i.controls)
        t.add_row(_cell(p.id), _cell(p.suction), _cell(p.discharge), _cell(p.initial_status),
                  _cell(n))
    con.print(t)
    if i.tanks:
        t = Table(title="Tanks (m)", show_edge=False)
        for c in ("tank", "elevation", "initial", "min", "max"):
            t.add_column(c, justify="left" if c == "tank" else "right", overflow="fold")
        for k in i.tanks:
            t.add_row(_cell(k.id), f"{k.elevation_m:.2f}", f"{k.init_level_m:.2f}",
                      f"{k.min_level_m:.2f}", f"{k.max_level_m:.2f}")
        con.print(t)
    con.print(_plain(f"Today's control ({len(i.controls)} controls and rules):"))
    for c in i.controls[:40]:
        con.print(_plain(f"  {c.name}: {c.text}"))
    if len(i.controls) > 40:
        con.print(_plain(f"  ... and {len(i.controls) - 40} more (--json lists them all)"))
    render_plan(con, prop)
    render_diagnosis(con, prop.diagnosis)


def render_init(con: Console, res: Any) -> None:
    """``wdn-control init``: what was chosen and why, the diagnosis, where the file is."""
    render_plan(con, res.proposal)
    render_diagnosis(con, res.proposal.diagnosis)
    if res.path is not None:
        con.print(_plain(f"wrote {res.path}"))
    if res.today_csv is not None:
        con.print(_plain(f"wrote {res.today_csv} (today's control as thresholds: "
                         "evaluate --thresholds runs it)"))
    if not res.proposal.diagnosis.ok:
        con.print(_plain("the file is written, but evaluate and optimize cannot pose a meaningful "
                         "problem until the fatal findings are fixed"))
