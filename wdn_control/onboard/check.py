"""``check --config``: a site's network diagnosed, and today's control under its own limits."""

from __future__ import annotations

from collections.abc import Sequence

from wdn_control.model.demand import REFERENCE, DemandScenario
from wdn_control.model.network import load_model
from wdn_control.model.site import Site
from wdn_control.onboard.diagnosis import Diagnosis, diagnose, today_infeasible
from wdn_control.onboard.replay import finding, replay_today, why_not_today
from wdn_control.onboard.today import run_today
from wdn_control.simulation.evaluator import Evaluator


def check_site(site: Site, scenarios: Sequence[DemandScenario] = (REFERENCE,),
               objective: str = "mean") -> Diagnosis:
    """Every diagnosis of the site's network (its tariff included), a fatal finding for
    each demand scenario on which today's control fails the site's calibrated limits, and
    a warning when today's control, a point of the site's space, fails them as thresholds."""
    wn = load_model(site.info.path)
    found = diagnose(wn, site.info, run_today(site.info), site.cfg.tariff)
    with Evaluator(site.cfg, site.info, scenarios, objective) as ev:
        base = ev.baseline()
    many = len(base.per_scenario) > 1
    for s in base.per_scenario:
        found += today_infeasible(s.violations, f"scenario {s.scenario}" if many else "")
    if base.feasible:
        rep = replay_today(site.cfg, site.info, scenarios, fit_allowance=False)
        why = why_not_today(site.info, {p.pump: p.bypass for p in site.cfg.pumps})
        found += finding(rep, why) if rep is not None else []
    return Diagnosis(tuple(sorted(found, key=lambda f: f.severity != "fatal")))
