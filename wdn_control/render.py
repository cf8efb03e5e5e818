"""Rich terminal rendering of results (presentation only)."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.table import Table

from wdn_control.serialize import hhmm
from wdn_control.simulation.results import EvaluationResult


def render_result(con: Console, res: EvaluationResult, currency: str) -> None:
    """Per-scenario summary: cost, energy, pumps, tanks, verdict with reasons."""
    verdict = "[green]feasible[/]" if res.feasible else "[red]infeasible[/]"
    con.print(f"[bold]{res.label}[/]: {res.cost:.2f} {currency}/day ({res.objective} over "
              f"{len(res.per_scenario)} scenario(s)), {res.energy_kwh:.1f} kWh/day, {verdict}")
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
        con.print(f"  lowest pressure at a demand junction: {r.min_pressure_m:.2f} m at "
                  f"{r.min_pressure_node}, {hhmm(r.min_pressure_time_s)}; demand charge "
                  f"{r.demand_cost:.2f} {currency}; {r.n_steps} hydraulic steps")
        for v in s.violations:
            con.print(f"  [red]x[/] {v.check}: {v.message}")


def render_evaluation(con: Console, site: Any, outcome: Any) -> None:
    """The ``evaluate`` command's output."""
    cur = site.cfg.currency
    render_result(con, outcome.result, cur)
    if outcome.result.x is not None:
        d = outcome.baseline.cost - outcome.result.cost
        con.print(f"current control: {outcome.baseline.cost:.2f} {cur}/day; difference "
                  f"{d:+.2f} {cur}/day")
    if outcome.exported_inp is not None:
        con.print(f"wrote {outcome.exported_inp} (its cost under the evaluator: "
                  f"{outcome.exported_inp_cost:.2f} {cur}/day)")
