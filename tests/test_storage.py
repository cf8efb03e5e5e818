"""The storage-fair cost: a candidate that saves only by draining a tank saves nothing.

The network is one pump lifting water from a reservoir into one cylindrical tank that
feeds a constant demand, under a flat tariff. Today's control refills the tank; the
candidate lets it run down over the day. Its energy bill is lower, but the water it
leaves missing must be pumped back tomorrow at the same kWh per m³: the storage value
(the tank's volume change, from its diameter and levels, × the stated price) removes
the saving.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from types import SimpleNamespace

import forkcli
import numpy as np
import pytest

from wdn_control.model.site import load_site
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.storage import filling_pumps

INP = """[TITLE]
one pump, one tank, a constant demand
[JUNCTIONS]
 J1  0  5  FLAT
 J2  5  0
[RESERVOIRS]
 R1  0
[TANKS]
 T1  40  3  0.5  6  12  0
[PIPES]
 P1  J2  T1  500  300  130  0  Open
 P2  T1  J1  500  300  130  0  Open
[PUMPS]
 PU1  R1  J2  HEAD C1
[CURVES]
 C1  25  60
[PATTERNS]
 FLAT  1
[CONTROLS]
 LINK PU1 OPEN IF NODE T1 BELOW 2.5
 LINK PU1 CLOSED IF NODE T1 ABOVE 4.5
[ENERGY]
 GLOBAL EFFIC 75
[TIMES]
 DURATION 24:00
 HYDRAULIC TIMESTEP 0:15
 PATTERN TIMESTEP 1:00
[OPTIONS]
 UNITS LPS
 HEADLOSS H-W
[END]
"""

SITE = """[site]
name = "one tank"
network = "net.inp"
currency = "EUR"

[tariff]
blocks = [{ start = "00:00", end = "24:00", price = 0.20 }]

[feasibility]
service_pressure_m = 20.0
tank_end_tolerance_m = 4.0   # the candidate may end the day low: only its price is tested
tank_min_margin_m = 0.0

[[pumps]]
id = "PU1"
sensor = "T1"
periods = [{ name = "all", start = "00:00", end = "24:00" }]
lower = { min = 0.6, max = 3.0, step = 0.1 }
upper = { min = 1.0, max = 5.0, step = 0.1 }
min_band_m = 0.5
"""


@pytest.fixture(scope="module")
def site_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("storage")
    (d / "net.inp").write_text(INP)
    (d / "site.toml").write_text(SITE)
    return d


def test_draining_a_tank_saves_nothing_once_its_water_is_priced(site_dir):
    site = load_site(site_dir / "site.toml")
    with Evaluator(site.cfg, site.info) as ev:
        today = ev.baseline().per_scenario[0]
        drain = ev.evaluate(np.array([0.8, 1.5])).per_scenario[0]  # on below 0.8, off above 1.5
        price = ev.storage(ev.scenarios[0]).tanks[0]
    assert today.feasible and drain.feasible
    # the energy bill alone says the candidate saves a lot
    raw_saving = today.energy_cost - drain.energy_cost
    assert raw_saving > 0.2 * today.energy_cost

    # by hand: the tank is a 12 m cylinder; its volume change is area × level change
    area = math.pi * 12.0 ** 2 / 4.0
    t_today, t_drain = today.run.tanks[0], drain.run.tanks[0]
    dv_today = area * (t_today.end_m - t_today.start_m)
    dv_drain = area * (t_drain.end_m - t_drain.start_m)
    assert dv_drain < -100.0  # it ends the day well below its start
    # the price of a m³: the pump's own kWh per m³ today (energy over volume pumped) at
    # the cheapest (here the only) price
    pump = today.run.pumps[0]
    kwh_per_m3 = pump.energy_kwh / pump.volume_m3
    assert price.pumps == ("PU1",)
    assert price.kwh_per_m3 == pytest.approx(kwh_per_m3, rel=1e-9)
    assert price.value_per_m3 == pytest.approx(0.20 * kwh_per_m3, rel=1e-9)
    assert drain.storage_value == pytest.approx(-dv_drain * 0.20 * kwh_per_m3, rel=1e-3)
    assert today.storage_value == pytest.approx(-dv_today * 0.20 * kwh_per_m3, rel=1e-3, abs=1e-3)

    # storage-fair, the saving is gone: what is left is within 5 % of the raw saving
    # (the pump lifts against a slightly lower tank when it drains)
    fair_saving = today.cost - drain.cost
    assert abs(fair_saving) < 0.05 * raw_saving


def test_pump_volume_matches_epanet_flow_integral(site_dir):
    """The volume a pump delivers is the tank's gain plus the demand it fed, m³."""
    site = load_site(site_dir / "site.toml")
    with Evaluator(site.cfg, site.info) as ev:
        run = ev.baseline(trace=True).per_scenario[0].run
    area = math.pi * 12.0 ** 2 / 4.0
    t = run.tanks[0]
    demand_m3 = 5e-3 * 86400  # 5 L/s all day
    assert run.pumps[0].volume_m3 == pytest.approx(area * (t.end_m - t.start_m) + demand_m3, rel=2e-3)
    assert t.end_volume_m3 - t.start_volume_m3 == pytest.approx(area * (t.end_m - t.start_m), rel=1e-6)
    assert filling_pumps(run.trace) == {"T1": ("PU1",)}


def test_fixed_value_and_switch_off(site_dir, tmp_path):
    (tmp_path / "net.inp").write_text(INP)
    fixed = SITE + '\n[storage.tanks.T1]\nvalue_per_m3 = 0.5\n'
    (tmp_path / "fixed.toml").write_text(fixed)
    off = SITE + '\n[storage]\nvalue = false\n'
    (tmp_path / "off.toml").write_text(off)
    x = np.array([0.8, 1.5])
    with Evaluator(load_site(tmp_path / "fixed.toml").cfg, load_site(tmp_path / "fixed.toml").info) as ev:
        r = ev.evaluate(x).per_scenario[0]
    t = r.run.tanks[0]
    assert r.storage_value == pytest.approx(-(t.end_volume_m3 - t.start_volume_m3) * 0.5, rel=1e-9)
    site = load_site(tmp_path / "off.toml")
    with Evaluator(site.cfg, site.info) as ev:
        r = ev.evaluate(x).per_scenario[0]
    assert r.storage_value == 0.0 and r.cost == r.energy_cost


@pytest.mark.slow
def test_storage_config_errors_name_the_key(tmp_path):
    (tmp_path / "net.inp").write_text(INP)
    bad = SITE + '\n[storage.tanks.T9]\npumps = ["PU1"]\n'
    (tmp_path / "bad.toml").write_text(bad)
    r = forkcli.run(["evaluate", "--config",
                        str(tmp_path / "bad.toml")], capture_output=True, text=True)
    assert r.returncode == 2 and "[storage] tanks.T9" in r.stderr and "unknown tank" in r.stderr
    assert "Traceback" not in r.stderr
    bad = SITE + '\n[storage.tanks.T1]\npumps = ["PX"]\n'
    (tmp_path / "bad2.toml").write_text(bad)
    r = forkcli.run(["evaluate", "--config",
                        str(tmp_path / "bad2.toml")], capture_output=True, text=True)
    assert r.returncode == 2 and "[storage] tanks.T1.pumps" in r.stderr and "'PX'" in r.stderr


@pytest.mark.slow
def test_run_json_keeps_raw_and_adjusted(site_dir):
    r = forkcli.run(["evaluate", "--config",
                        str(site_dir / "site.toml"), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    day = d["per_scenario"][0]
    assert d["cost"] == pytest.approx(d["energy_cost"] + d["storage_value"], abs=1e-5)
    assert day["cost"] == pytest.approx(day["energy_cost"] + day["storage_value"], abs=1e-5)
    (tank,) = day["storage"]
    assert tank["tank"] == "T1" and tank["pumps"] == ["PU1"]
    assert tank["value"] == pytest.approx(-tank["volume_change_m3"] * tank["value_per_m3"], rel=1e-4, abs=1e-6)


def test_week_check_picks_the_cheapest_candidate_whose_tank_does_not_drift_down(site_dir):
    """The cheapest one-day candidate lets the tank fall 0.13 m a day over 7 days (the
    limit is 0.1): the run's best is the next cheapest, which the week accepts."""
    from wdn_control.model.config import OptimizerSettings
    from wdn_control.ops.jobs import RunPlan, _week_checked
    from wdn_control.optimize.journal import Record
    from wdn_control.optimize.optimizer import Trial

    site = load_site(site_dir / "site.toml")
    with Evaluator(site.cfg, site.info) as ev:
        base = ev.baseline()
        xs = [np.array([0.8, 1.5]), np.array([2.0, 3.0]), np.array([2.5, 4.5])]
        res = [ev.evaluate(x) for x in xs]
        assert all(r.feasible for r in res)
        assert res[0].cost < res[1].cost < base.cost  # draining is cheapest, even storage-fair
        recs = [Record(i, Trial(tuple(x), r.cost, True)) for i, (x, r) in enumerate(zip(xs, res))]
        chosen, md = _week_checked(site, ev, recs, base, RunPlan(OptimizerSettings()), 0.1)
        assert chosen.index == 1 and md["candidate_rank"] == 2 and md["candidates_checked"] == 2
        assert md["drift_m_per_day"]["T1"] > -0.1
        # with a looser drift limit the cheapest stands
        chosen, md = _week_checked(site, ev, recs, base, RunPlan(OptimizerSettings()), 0.2)
        assert chosen.index == 0 and md["candidate_rank"] == 1
        assert md["drift_m_per_day"]["T1"] < -0.1
        # only the draining one beats the baseline: one check ran, and the record says 1
        dear = [recs[0], Record(1, Trial(tuple(xs[2]), base.cost + 1.0, True))]
        chosen, md = _week_checked(site, ev, dear, base, RunPlan(OptimizerSettings()), 0.1)
        assert chosen.index == 0 and md["candidates_checked"] == 1


def test_week_candidates_by_hand():
    """The five cheapest, then the earlier incumbents newest first; nothing at or above a
    feasible baseline but the cheapest."""
    from wdn_control.ops.jobs import week_candidates
    from wdn_control.optimize.journal import Record
    from wdn_control.optimize.optimizer import Trial

    base = SimpleNamespace(feasible=True, cost=100.0)
    costs = [100.0, 90.0, float("nan"), 95.0, 80.0, 70.0, 71.0, 72.0, 73.0, 74.0, 60.0]
    feas = [c == c for c in costs]
    recs = [Record(i, Trial((float(i),), c, f)) for i, (c, f) in enumerate(zip(costs, feas))]
    got = [r.index for r in week_candidates(recs, base)]
    assert got == [10, 5, 6, 7, 8, 4, 1]  # 0 (today, 100) is not cheaper than the baseline
    infeasible = SimpleNamespace(feasible=False, cost=100.0)
    assert [r.index for r in week_candidates(recs, infeasible)] == [10, 5, 6, 7, 8, 4, 1, 0]
    assert week_candidates(recs[2:3], infeasible) == []


def test_week_check_steps_back_along_the_search_when_the_five_cheapest_all_drain(site_dir):
    """Five candidates cheaper than any other all let the tank fall 0.13 m a day (as
    neighbours of one point do); the run's best is then the incumbent the search had
    before them, which the week accepts."""
    from wdn_control.model.config import OptimizerSettings
    from wdn_control.ops.jobs import RunPlan, _week_checked
    from wdn_control.optimize.journal import Record
    from wdn_control.optimize.optimizer import Trial

    site = load_site(site_dir / "site.toml")
    with Evaluator(site.cfg, site.info) as ev:
        base = ev.baseline()
        drain, keep = np.array([0.8, 1.5]), np.array([2.0, 3.0])
        c_drain, c_keep = ev.evaluate(drain).cost, ev.evaluate(keep).cost
        assert c_drain < c_keep < base.cost
        recs = [Record(0, Trial(tuple(keep), c_keep, True))]
        recs += [Record(i, Trial(tuple(drain), c_drain - i * 1e-3, True)) for i in range(1, 6)]
        chosen, md = _week_checked(site, ev, recs, base, RunPlan(OptimizerSettings()), 0.1)
        assert chosen.index == 0 and md["candidate_rank"] == 6 and md["candidates_checked"] == 6
        assert md["drift_m_per_day"]["T1"] > -0.1
        # past the night's deadline the step back is not taken: the five cheapest are
        # checked as before, and the cheapest stands with the check that refuses it
        chosen, md = _week_checked(site, ev, recs, base, RunPlan(OptimizerSettings()), 0.1,
                                   deadline=time.monotonic() - 1.0)
        assert chosen.index == 5 and md["candidate_rank"] == 1 and md["candidates_checked"] == 5
        assert md["drift_m_per_day"]["T1"] < -0.1
        # before it, the step back is taken
        chosen, md = _week_checked(site, ev, recs, base, RunPlan(OptimizerSettings()), 0.1,
                                   deadline=time.monotonic() + 600.0)
        assert chosen.index == 0 and md["candidates_checked"] == 6
