"""The multi-day check: the demo's rules against today's control over 7 consecutive days,
tanks carried over, checked against EPANET's own run of the same 7-day file, against the
one-day evaluation of the first day, and the gate's refusal of rules whose tanks drift
down."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from epanet_reference import parse_energy_report, run_file

from wdn_control.model.problem import ThresholdSpace
from wdn_control.ops.gate import gate
from wdn_control.ops.jobs import site_scenarios
from wdn_control.records.run import RunRecord
from wdn_control.report.economics import decision
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.multiday import (
    clock_controls,
    drift,
    multiday_check,
    week_text,
)


@pytest.fixture(scope="module")
def week(demo_site, demo_report):
    """The demo's scenarios, its learned rules (from the run) and the 7-day check."""
    _, run = demo_report
    sc, _, _ = site_scenarios(demo_site)
    sp = ThresholdSpace(demo_site.cfg.pumps)
    x = sp.vector_of(RunRecord.from_json(run).best.named_thresholds())
    with Evaluator(demo_site.cfg, demo_site.info, sc) as ev:  # the INP as the evaluator runs it
        check = multiday_check(demo_site.cfg, demo_site.info, sp, sc, x, inp_text=ev.engine_text)
        return sc, sp, x, check, ev.inp_text  # and as EPANET runs it alone


def test_clock_controls():
    text = ("[CONTROLS]\nPump 10 Open AT TIME 1\nPump 10 Closed AT TIME 15\nPump 10 Open AT TIME 25\n"
            "LINK 7 CLOSED AT TIME 2:30\nPump 335 Open IF Tank 1 below 17.1\n\n[RULES]\n")
    out, n = clock_controls(text, start_clock_s=3600)
    lines = out.split("[CONTROLS]\n", 1)[1].split("\n[", 1)[0].splitlines()
    assert n == 4
    assert lines[:4] == ["Pump 10 Open AT CLOCKTIME 02:00:00", "Pump 10 Closed AT CLOCKTIME 16:00:00",
                         "LINK 7 CLOSED AT CLOCKTIME 03:30:00", "Pump 335 Open IF Tank 1 below 17.1"]


def test_drift_is_the_least_squares_slope():
    assert drift([5.0, 4.9, 4.8, 4.7]) == pytest.approx(-0.1)
    y = [3.0, 3.2, 2.9, 3.1, 2.7]  # by hand: sum((d - 2)(y - 2.98)) / sum((d - 2)^2) = -0.7 / 10
    assert drift(y) == pytest.approx(-0.07)


def test_week_matches_epanet_and_its_first_day(week, demo_site, demo_report):
    sc, sp, x, check, inp_text = week
    _, run = demo_report
    assert check.days == 7 and check.baseline.completed and check.best.completed
    assert check.baseline.converted_controls == 14  # Net3's pump 10 schedule, AT TIME
    # day 1 is the one-day evaluation of the first scenario (same start levels, same demand)
    assert check.baseline.daily_cost[0] == pytest.approx(run["baseline"]["per_scenario"][0]["energy_cost"], rel=1e-6)
    assert check.best.daily_cost[0] == pytest.approx(run["best"]["per_scenario"][0]["energy_cost"], rel=1e-6)
    ends = {t["tank"]: t["end_m"] for t in run["best"]["per_scenario"][0]["tanks"]}
    for tank, levels in check.best.day_levels_m.items():
        assert levels[1] == pytest.approx(ends[tank], abs=2e-3)  # the day's end is the next day's start
    # the whole week, run by EPANET as a standalone file (rules checked every 2 s):
    # its energy report's cost per day is the mean
    for xx, res in ((None, check.baseline), (x, check.best)):
        one_day = inp_text(xx)
        text, _ = week_text(one_day.text, demo_site.info, sc)
        rep = parse_energy_report(run_file(text))
        assert rep.total_cost == pytest.approx(res.mean_daily_cost, rel=2e-3)
    # the tanks carry over: the 7-day trajectory does not restart every day
    for tank, levels in check.best.day_levels_m.items():
        assert len(levels) == 8
    assert any(abs(v[3] - v[0]) > 0.05 for v in check.best.day_levels_m.values())


def test_demo_record_has_the_multiday_entry(demo_report):
    _, run = demo_report
    md = run["multiday"]
    assert md["days"] == 7 and set(md["drift_m_per_day"]) == {"1", "2", "3"}
    assert md["baseline_mean_cost"] > 0 and md["best_mean_cost"] > 0
    # storage-fair: the energy of the days plus the week's stored water, per day
    assert (np.mean(md["best_daily_cost"]) + md["best_storage_value"] / 7
            == pytest.approx(md["best_mean_cost"], rel=1e-4))
    assert (np.mean(md["baseline_daily_cost"]) + md["baseline_storage_value"] / 7
            == pytest.approx(md["baseline_mean_cost"], rel=1e-4))


def test_gate_refuses_tanks_that_drift_down(demo_report):
    _, run = demo_report
    rec = RunRecord.from_json(run)
    md = dict(rec.multiday)
    ok = replace(rec, multiday={**md, "drift_m_per_day": {"1": 0.0, "2": -0.05, "3": 0.01},
                                "baseline_drift_m_per_day": {"1": 0.0, "2": 0.0, "3": 0.0},
                                "best_mean_cost": 1.0, "baseline_mean_cost": 2.0})
    assert gate(ok, 0.0, max_drift=0.1).passed
    down = replace(ok, multiday={**ok.multiday, "drift_m_per_day": {"1": 0.0, "2": -0.15, "3": 0.01}})
    g = gate(down, 0.0, max_drift=0.1)
    assert not g.passed and "tank 2 -0.150 m/day" in g.reason, g.reason
    # where today's control falls too, the rules may fall as fast, plus the allowance
    both = replace(down, multiday={**down.multiday, "baseline_drift_m_per_day": {"1": 0, "2": -0.1, "3": 0}})
    assert gate(both, 0.0, max_drift=0.1).passed
    dearer = replace(ok, multiday={**ok.multiday, "best_mean_cost": 3.0})
    g = gate(dearer, 0.0, max_drift=0.1)
    assert not g.passed and "cost more" in g.reason
    # ... unless today's control is unsafe: safe rules replace it even if dearer
    unsafe = replace(dearer, baseline=replace(dearer.baseline, feasible=False))
    assert gate(unsafe, 0.0, max_drift=0.1).passed
    assert not gate(replace(down, baseline=unsafe.baseline), 0.0, max_drift=0.1).passed  # drift still refuses



def test_report_decision_uses_the_sites_drift_limit(demo_report):
    """The report's verdict reads the drift limit the run was held to ([nightly]
    max_drift_m_per_day, kept in run.json's limits), not the gate's default."""
    _, run = demo_report
    rec = RunRecord.from_json(run)
    md = {**rec.multiday, "drift_m_per_day": {"1": 0.0, "2": -0.15, "3": 0.0},
          "baseline_drift_m_per_day": {"1": 0.0, "2": 0.0, "3": 0.0},
          "best_mean_cost": 1.0, "baseline_mean_cost": 2.0}
    strict = replace(rec, multiday=md, gate=None, limits={**rec.limits, "max_drift_m_per_day": 0.1})
    loose = replace(strict, limits={**rec.limits, "max_drift_m_per_day": 0.2})
    assert not decision(strict).deploy and "tank 2 -0.150 m/day" in decision(strict).why
    assert decision(loose).deploy


def test_gate_blames_the_day_when_the_day_already_lost(demo_report):
    """The best is dearer than the baseline on tonight's scenarios and also over the
    week: the gate's reason is the day's, the first test it fails."""
    _, run = demo_report
    rec = RunRecord.from_json(run)
    dearer_day = replace(rec, best=replace(rec.best, cost=rec.baseline.cost + 0.08),
                         multiday={**rec.multiday, "best_mean_cost": 3.0, "baseline_mean_cost": 2.0})
    g = gate(dearer_day, 0.0)
    assert not g.passed and "not below the" in g.reason and "-day check" not in g.reason, g.reason
