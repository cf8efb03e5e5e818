"""Per-scenario calibration: today's control is feasible on every demand day by
construction, and a candidate is held to what today's control does on that same day."""

from __future__ import annotations

import forkcli
import numpy as np
import pytest
from conftest import ROOT, site_text

from wdn_control.errors import ConfigError
from wdn_control.model.config import Feasibility, TankLimits, load_config
from wdn_control.model.network import check_config
from wdn_control.records.serialize import scenario_dict
from wdn_control.simulation import feasibility
from wdn_control.simulation.results import DayRun, SimMessage, TankStats

J = ("J1", "J2")


def day(jmin=(25.0, 22.0), tanks=(), warnings=()) -> DayRun:
    """A hand-made day: junction minima (m), tank statistics, EPANET warnings."""
    return DayRun(True, None, tuple(warnings), 10.0, 0.0, (), tuple(tanks), min(jmin), "J2", 0,
                  np.array(jmin), np.zeros(len(jmin), dtype=int), 10, 0.0)


def tank(start, end, low, lo_lim=1.0, name="T1") -> TankStats:
    return TankStats(name, start, end, low, max(start, end), lo_lim, 10.0)


def checks(run, lim):
    return [v.check for v in feasibility.check(run, lim)]


def test_warning_today_raises_at_about_that_time_is_tolerated():
    s = Feasibility(warning_window_minutes=60)
    today = day(warnings=[SimMessage(12 * 3600, 4, "pumps cannot deliver enough flow or head")])
    lim = feasibility.calibrate(today, J, s)
    assert checks(today, lim) == []  # today's control itself
    near = day(warnings=[SimMessage(12 * 3600 + 3599, 4, "x")])
    assert checks(near, lim) == []
    later = day(warnings=[SimMessage(13 * 3600 + 1, 4, "x")])  # 61 min after today's
    assert checks(later, lim) == ["epanet_warning"]
    other = day(warnings=[SimMessage(12 * 3600, 3, "x")])  # same time, another warning
    v = feasibility.check(other, lim)
    assert [x.check for x in v] == ["epanet_warning"] and "today's control" in v[0].message
    # without calibration every warning counts, today's own too
    plain = feasibility.calibrate(today, J, Feasibility(calibrate=False, service_pressure_m=10))
    assert checks(today, plain) == ["epanet_warning"]


def test_negative_pressure_warning_is_judged_junction_by_junction():
    """EPANET's warning 6 means a junction with demand fell below 0 m: the pressure check
    measures that against each junction's floor, so a junction negative today is held to
    today's minimum, not to the hours at which today's control is negative."""
    s = Feasibility(service_pressure_m=20.0)
    today = day(jmin=(25.0, -3.0), warnings=[SimMessage(3 * 3600, 6, "negative pressures")])
    lim = feasibility.calibrate(today, J, s)
    later = [SimMessage(17 * 3600, 6, "negative pressures")]
    assert checks(day(jmin=(24.0, -2.0), warnings=later), lim) == []
    v = feasibility.check(day(jmin=(24.0, -3.5), warnings=later), lim)
    assert [x.check for x in v] == ["min_pressure"] and v[0].subject == "J2"
    # a junction at or above the service pressure today may not go negative at all
    assert checks(day(jmin=(-0.5, -2.0), warnings=later), lim) == ["min_pressure"]
    # another warning at a new hour still counts
    other = day(jmin=(24.0, -2.0), warnings=[SimMessage(17 * 3600, 4, "pumps cannot deliver")])
    assert checks(other, lim) == ["epanet_warning"]
    plain = feasibility.calibrate(today, J, Feasibility(calibrate=False, service_pressure_m=10))
    assert checks(day(jmin=(24.0, 12.0), warnings=later), plain) == []
    assert checks(day(jmin=(24.0, -2.0), warnings=later), plain) == ["min_pressure"]


def test_pressure_floors_per_day():
    s = Feasibility(service_pressure_m=20.0, pressure_allowance_m=1.0)
    lim = feasibility.calibrate(day(jmin=(25.0, 12.0)), J, s)
    assert lim.pressure_floor_m.tolist() == [20.0, 11.0]
    assert checks(day(jmin=(20.0, 11.0)), lim) == []
    assert checks(day(jmin=(19.99, 11.0)), lim) == ["min_pressure"]
    assert checks(day(jmin=(20.0, 10.98)), lim) == ["min_pressure"]


def test_tank_starting_at_its_minimum_is_held_to_todays_minimum():
    s = Feasibility(tank_min_margin_m=0.5, tank_end_tolerance_m=0.1)
    today = day(tanks=[tank(1.0, 3.0, 1.0)])  # starts at its minimum level 1.0 m
    lim = feasibility.calibrate(today, J, s)
    assert lim.tank_min_held == {"T1"} and lim.tank_min_floor_m["T1"] == 1.0
    assert checks(today, lim) == []
    assert checks(day(tanks=[tank(1.0, 3.0, 1.0)]), lim) == []  # may touch it, as today
    # plain rules would make today's control itself infeasible
    assert checks(today, feasibility.service_limits(J, s)) == ["tank_min_level"]


def test_tank_above_its_margin_today_keeps_the_margin():
    s = Feasibility(tank_min_margin_m=0.5)
    lim = feasibility.calibrate(day(tanks=[tank(5.0, 5.0, 3.0)]), J, s)
    assert lim.tank_min_floor_m["T1"] == 1.5 and not lim.tank_min_held
    assert checks(day(tanks=[tank(5.0, 5.0, 1.6)]), lim) == []
    assert checks(day(tanks=[tank(5.0, 5.0, 1.5)]), lim) == ["tank_min_level"]


def test_tank_end_floor_has_slack_below_todays_end():
    s = Feasibility(tank_end_tolerance_m=0.1)
    lim = feasibility.calibrate(day(tanks=[tank(1.0, 0.94, 0.9, lo_lim=0.1)]), J, s)
    assert lim.tank_end_floor_m["T1"] == pytest.approx(0.84)  # today's end less 0.1 m
    assert checks(day(tanks=[tank(1.0, 0.94, 0.9, lo_lim=0.1)]), lim) == []
    assert checks(day(tanks=[tank(1.0, 0.85, 0.8, lo_lim=0.1)]), lim) == []
    assert checks(day(tanks=[tank(1.0, 0.83, 0.8, lo_lim=0.1)]), lim) == ["tank_end_level"]


def test_tank_end_reference_today_holds_tanks_to_todays_end():
    # today's control ends the tank 0.5 m above its start: "start" lets the rules end at
    # the start (less the tolerance), "today" holds them to today's end
    today = day(tanks=[tank(1.0, 1.5, 0.9, lo_lim=0.1)])
    by_start = feasibility.calibrate(today, J, Feasibility(tank_end_tolerance_m=0.1))
    by_today = feasibility.calibrate(today, J, Feasibility(tank_end_tolerance_m=0.1, tank_end_reference="today"))
    assert by_start.tank_end_floor_m["T1"] == pytest.approx(0.9)
    assert by_today.tank_end_floor_m["T1"] == pytest.approx(1.4)
    ends_at_start = day(tanks=[tank(1.0, 1.0, 0.9, lo_lim=0.1)])
    assert checks(ends_at_start, by_start) == []
    assert checks(ends_at_start, by_today) == ["tank_end_level"]


def test_per_tank_limits():
    s = Feasibility(tank_min_margin_m=0.5, tank_end_tolerance_m=0.1,
                    tanks=(TankLimits("T2", min_margin_m=0.0, end_tolerance_m=2.0),))
    today = day(tanks=[tank(5.0, 5.0, 3.0), tank(5.0, 5.0, 3.0, name="T2")])
    lim = feasibility.calibrate(today, J, s)
    assert lim.tank_min_floor_m == {"T1": 1.5, "T2": 1.0}
    assert lim.tank_end_floor_m == pytest.approx({"T1": 4.9, "T2": 3.0})
    cand = day(tanks=[tank(5.0, 4.0, 1.2), tank(5.0, 3.5, 1.2, name="T2")])
    assert [(v.check, v.subject) for v in feasibility.check(cand, lim)] == [
        ("tank_min_level", "T1"), ("tank_end_level", "T1")]


def test_per_tank_config_parsed_and_checked(demo_site, tmp_path):
    p = tmp_path / "site.toml"
    p.write_text(site_text() + '\n[feasibility.tanks.1]\nmin_margin_m = 0.2\n'
                 '[feasibility.tanks."3"]\nend_tolerance_m = 0.5\n')
    cfg = load_config(p)
    f = cfg.feasibility
    assert f.tank_margin_m("1") == 0.2 and f.tank_tolerance_m("1") == f.tank_end_tolerance_m
    assert f.tank_tolerance_m("3") == 0.5 and f.tank_margin_m("3") == f.tank_min_margin_m
    check_config(cfg, demo_site.info)
    p.write_text(site_text() + '\n[feasibility.tanks.T9]\nmin_margin_m = 0.2\n')
    with pytest.raises(ConfigError, match=r"\[feasibility\] tanks\.T9: unknown tank 'T9'"):
        check_config(load_config(p), demo_site.info)
    p.write_text(site_text() + '\n[feasibility.tanks.1]\nmargin = 0.2\n')
    with pytest.raises(ConfigError, match=r"\[feasibility\] tanks\.1\.margin: unknown key `margin`; did you mean `min_margin_m`"):
        load_config(p)


@pytest.mark.slow
def test_net6_current_control_feasible_on_all_7_scenarios(net6_site):
    """The paper-scale site with its 7 demand days: today's control raises EPANET warning 4
    on some of them; per-day calibration makes it feasible on every one."""
    from wdn_control.ops.jobs import make_evaluator

    with make_evaluator(net6_site) as ev:
        assert len(ev.scenarios) == 7
        base = ev.baseline()
    assert base.feasible, base.reasons
    warned = [s for s in base.per_scenario if s.run.warnings]
    assert warned, "the test needs a day on which today's control raises a warning"
    assert {w.code for s in warned for w in s.run.warnings} == {4}
    for s in base.per_scenario:
        d = scenario_dict(s)["limits"]
        assert d["calibrated"] and len(d["tanks"]) == len(net6_site.info.tanks)
        assert len(d["tolerated_warnings"]) == len(s.run.warnings)


@pytest.mark.slow
def test_cli_evaluate_net6_feasible():
    r = forkcli.run(["evaluate", "--config",
                        str(ROOT / "deployments" / "net6" / "site.toml"), "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    import json
    d = json.loads(r.stdout)
    assert d["feasible"] and all(s["feasible"] and s["limits"] for s in d["per_scenario"])
