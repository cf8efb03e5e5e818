"""The nightly safety gate: may tonight's rules replace the deployed ones?"""

from __future__ import annotations

import math

from wdn_control.records.run import GateRecord, ResultRecord, RunRecord
from wdn_control.simulation.multiday import MAX_DRIFT_M_PER_DAY, drift_refusal

# How far EPANET's run of the exported INP may differ from the evaluator's cost of the
# same day before the export is not trusted. EPANET checks rules every 2 s where the
# evaluator's controls switch at every hydraulic solution: a switch a step apart on a
# junction's pressure carries over the days (Net3 on junction sensors, written in LPM:
# 0.27 % over 7 days; every network of the onboarding benchmark within 0.03 % on tanks).
EXPORT_TOLERANCE = 0.01  # fraction of the day's energy cost
EXPORT_TOLERANCE_ABS = 0.01  # currency per day: a bill of a few cents


def export_disagreement(best: ResultRecord, currency: str,
                        baseline: ResultRecord | None = None) -> str | None:
    """Why the exported INP cannot be trusted, or None.

    EPANET's run of it alone (``exported_inp_cost``) must cost what the evaluator found
    for the same rules on the same scenario (the first) within :data:`EXPORT_TOLERANCE`,
    and, where the rules save on that scenario against ``baseline``, be dearer than
    scored by less than that saving (else the file an operator loads saves nothing).
    """
    if best.exported_inp_cost is None or not best.per_scenario:
        return None
    day = best.per_scenario[0]
    scored = day.get("energy_cost")
    if scored is None:
        return None
    if not math.isfinite(best.exported_inp_cost):  # the run failed: nothing to load
        return (f"EPANET could not run the exported INP through the day on scenario "
                f"{day.get('name', '?')}: the exported rules cannot be loaded as scored")
    over = best.exported_inp_cost - scored
    share = f" ({100 * abs(over) / abs(scored):.1f} %)" if scored else ""
    said = (f"EPANET runs the exported INP at {best.exported_inp_cost:.2f} {currency}/day on "
            f"scenario {day.get('name', '?')}, the evaluator scored the same rules {scored:.2f}{share}")
    if abs(over) > max(EXPORT_TOLERANCE * abs(scored), EXPORT_TOLERANCE_ABS):
        return f"{said}: the exported rules would not do what was scored"
    base = baseline.per_scenario[0] if baseline is not None and baseline.per_scenario else {}
    if base.get("cost") is not None and day.get("cost") is not None:
        saved = base["cost"] - day["cost"]
        if saved > 0 and over >= saved:
            return (f"{said}: {over:.2f} more, which is more than the {saved:.2f} {currency}/day "
                    "the rules save there: the exported rules would save nothing")
    return None


def gate(run: RunRecord, margin: float, run_id: int | None = None,
         max_drift: float = MAX_DRIFT_M_PER_DAY) -> GateRecord:
    """Feasible on every scenario, cheaper than the baseline by at least ``margin``, and
    no tank drifting down over the multi-day check.

    Parameters
    ----------
    run : the night's run record.
    margin : fraction of the baseline cost the new rules must save (0.02 = 2 %).
    run_id : the store's id of the run, kept in the verdict.
    max_drift : how fast (m/day) a tank may fall over the multi-day check beyond the
        baseline's own fall (``[nightly] max_drift_m_per_day``).
    """
    g = _verdict(run, margin, run_id, max_drift)
    if run.lost_evaluations and run.best is not None:  # the verdict holds; say what it missed
        return GateRecord(g.passed, f"{g.reason}; {run.lost_reason}", run_id)
    return g


def _verdict(run: RunRecord, margin: float, run_id: int | None, max_drift: float) -> GateRecord:
    base, best, cur = run.baseline, run.best, run.currency
    if best is None and run.lost_evaluations:  # the workers' fault, not the candidates'
        rest = run.evaluations - run.lost_evaluations
        tail = (f"; none of the other {rest} was feasible on every scenario" if rest else "")
        return GateRecord(False, f"kept the deployed rules: {run.lost_reason}{tail}", run_id)
    if best is None:
        return GateRecord(False, "kept the deployed rules: no candidate was feasible on every "
                                 "scenario", run_id)
    if not best.feasible:  # pragma: no cover - best is chosen among feasible ones
        return GateRecord(False, "kept the deployed rules: the best candidate is not feasible", run_id)
    n = len(best.per_scenario)
    why = export_disagreement(best, cur, base)
    if why is not None:  # what an operator would load is not what was judged
        return GateRecord(False, f"kept the deployed rules: {why}", run_id)
    # the day first: a candidate that is not cheaper on tonight's scenarios is refused for
    # that, whatever the week would have said
    if base.feasible and not (best.cost <= base.cost * (1.0 - margin) and best.cost < base.cost):
        return GateRecord(False, f"kept the deployed rules: the best candidate costs {best.cost:.2f} "
                                 f"{cur}/day, not below the {base.label} ({base.cost:.2f}) by the "
                                 f"required {100 * margin:.1f} %", run_id)
    why = drift_refusal(run.multiday, max_drift, cur, check_cost=base.feasible)
    if why is not None:
        return GateRecord(False, f"kept the deployed rules: {why}", run_id)
    if not base.feasible:
        return GateRecord(True, f"published: the baseline ({base.label}) is unsafe on tonight's "
                                f"scenarios and the new rules are safe on all {n}; "
                                f"{best.cost:.2f} {cur}/day", run_id)
    share = f", {100 * (base.cost - best.cost) / base.cost:.1f} %" if base.cost > 0 else ""
    return GateRecord(True, f"published: {best.cost:.2f} {cur}/day against {base.cost:.2f} for "
                            f"the {base.label} (saving {base.cost - best.cost:.2f} {cur}/day"
                            f"{share}), safe on all {n} scenarios", run_id)
