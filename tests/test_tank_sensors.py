"""Tanks as sensors: a tank's "pressure" is its level; rules read ``TANK id LEVEL`` in the
INP's length unit (feet on Net3), and the evaluator switches where EPANET does.

Independent paths: EPANET 2.3 runs the exported INP as a file (its status log gives every
pump switch), WNTR's simulator gives the tank's level, and the translation of today's
level controls is checked against today's control itself.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import wntr
from epanet_reference import epanet_energy_report, epanet_status_log
from independent import wntr_day
from test_export import switches_from_epanet, switches_from_trace

from wdn_control.errors import ConfigError
from wdn_control.export.scada import scada_frame
from wdn_control.fileio import write_atomic
from wdn_control.formats.thresholds_csv import read_thresholds_csv
from wdn_control.model.config import DEFAULT_PERIODS, Grid, Period, PumpControl
from wdn_control.model.network import check_config
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.today import today_point, today_thresholds
from wdn_control.simulation.evaluator import Evaluator

FT = 0.3048
LEVELS = Grid(0.0, 9.0, 0.01)  # Net3's tank 1: 0.0-9.9 m


def tank_cfg(site, **pump):
    """The demo site with pump 335 alone under thresholds on tank 1's level."""
    p = replace(site.cfg.pumps[1], sensor="1", lower=LEVELS, upper=LEVELS, **pump)
    return check_config(replace(site.cfg, pumps=(p,)), site.info)


def test_check_config_accepts_a_tank_sensor(demo_site):
    cfg = tank_cfg(demo_site)
    assert cfg.pumps[0].sensor_is_tank
    assert not check_config(demo_site.cfg, demo_site.info).pumps[0].sensor_is_tank
    high = replace(demo_site.cfg.pumps[1], sensor="1", lower=Grid(11.0, 12.0, 0.5))
    with pytest.raises(ConfigError, match=r"\[\[pumps\]\]\[1\] lower.*above the top level of tank 1"):
        check_config(replace(demo_site.cfg, pumps=(high,)), demo_site.info)
    bad = replace(demo_site.cfg.pumps[1], sensor="nowhere")
    with pytest.raises(ConfigError, match="unknown junction 'nowhere' in Net3.inp, and no tank"):
        check_config(replace(demo_site.cfg, pumps=(bad,)), demo_site.info)


def test_tank_level_rules_switch_where_the_evaluator_says(demo_site, tmp_path):
    """Net3 (US units): tank 1 level rules in feet; EPANET's status log of the exported
    INP has the switches of the evaluator's trace, and WNTR's simulator the same level."""
    cfg = tank_cfg(demo_site)
    with Evaluator(cfg, demo_site.info) as ev:
        names = ev.space.names
        x = np.array([{"335/day/on_below": 5.0, "335/day/off_above": 5.6,
                       "335/night/on_below": 5.3, "335/night/off_above": 6.1}[n] for n in names])
        res = ev.evaluate(x, trace=True)
        text = ev.inp_text(x).text
    inp = write_atomic(tmp_path / "tank.inp", text)
    # feet, less (ON) or plus (OFF) EPANET's 0.001 premise tolerance: switched at the level
    assert f"AND TANK 1 LEVEL < {5.0 / FT - 0.001:.6g}" in text
    assert f"AND TANK 1 LEVEL > {6.1 / FT + 0.001:.6g}" in text
    tr = res.per_scenario[0].run.trace
    got = switches_from_epanet(epanet_status_log(inp), "335")
    # switched by the level (04:37 off above 6.1 m, 22:21 on below 5.0 m), not the clock
    assert len(got) >= 2 and not {t for t, _ in got} & {6 * 3600, 23 * 3600}, got
    # the rules are checked every 2 s; the evaluator's controls switch at the crossing
    mine = switches_from_trace(tr, "335")
    assert [s for _, s in mine] == [s for _, s in got]
    assert all(abs(a - b) <= 2 for (a, _), (b, _) in zip(mine, got)), (mine, got)
    assert epanet_energy_report(inp).total_cost == pytest.approx(res.energy_cost, rel=1e-3)
    # the sensor's trace is the tank's level (head - elevation, m), as WNTR computes it
    level = wntr_day(inp)["levels"]["1"]
    k = tr.sensor_ids.index("1")
    at = {int(t): v for t, v in zip(tr.times_s, tr.sensor_pressure_m[:, k])}
    common = [t for t in level.index if int(t) in at]
    assert len(common) > 20
    assert np.allclose([at[int(t)] for t in common], level.loc[common].values, atol=2e-3)
    assert np.allclose(tr.sensor_pressure_m[:, k], tr.tank_level_m[:, tr.tank_ids.index("1")])


def test_rules_decide_the_status_at_00_00(demo_site, tmp_path):
    """Tank 1 starts at 5.24 m; night thresholds around it decide pump 335 at 00:00, in the
    evaluator and in the exported INP alike (EPANET rules act only after the first step)."""
    cfg = tank_cfg(demo_site)
    start = demo_site.info.tanks[[t.id for t in demo_site.info.tanks].index("1")].init_level_m
    with Evaluator(cfg, demo_site.info) as ev:
        names = ev.space.names
        for night, want in (((start + 1.0, start + 2.0), True),   # below on_below: ON
                            ((start - 2.0, start - 1.0), False)):  # above off_above: OFF
            v = {"335/day/on_below": 4.0, "335/day/off_above": 5.5,
                 "335/night/on_below": night[0], "335/night/off_above": night[1]}
            x = np.array([v[n] for n in names])
            assert ev.start_status(x, ev.scenarios[0]) == {"335": want, "330": not want}
            tr = ev.evaluate(x, trace=True).per_scenario[0].run.trace
            assert bool(tr.pump_on[0, tr.pump_ids.index("335")]) is want
            inp = write_atomic(tmp_path / f"s{want}.inp", ev.inp_text(x).text)
            log = switches_from_epanet(epanet_status_log(inp), "335")
            mine = switches_from_trace(tr, "335")  # the same switches, within a rule step
            assert [s for _, s in mine] == [s for _, s in log]
            assert all(abs(a - b) <= 2 for (a, _), (b, _) in zip(mine, log)), (mine, log)
            wn = wntr.network.WaterNetworkModel(str(inp))
            assert (str(wn.get_link("335").initial_status) == "Open") is want


def test_start_status_hand_cases():
    g = Grid(0.0, 10.0, 0.1)
    space = ThresholdSpace((PumpControl("P", "T", DEFAULT_PERIODS, g, g, ("B",), True),))
    x = np.array([5.0, 3.0, 6.0, 4.0])  # day 5-6, night 3-4 (night in force at 00:00)
    assert space.start_status(x, {"T": 2.9}, {"P": False}) == {"P": True, "B": False}
    assert space.start_status(x, {"T": 4.1}, {"P": True}) == {"P": False, "B": True}
    for today in (True, False):  # inside the band: today's status at 00:00 is kept
        assert space.start_status(x, {"T": 3.5}, {"P": today})["P"] is today
    assert space.start_status(x, {"T": 4.5}, {"P": False}, clock_s=12 * 3600)["P"] is True
    whole = ThresholdSpace((PumpControl("P", "J", (Period("all", 0, 0),), g, g),))
    assert whole.start_status(np.array([1.0, 2.0]), {}, {"P": True}) == {"P": True}


def test_todays_level_control_is_a_point_of_the_space(demo_site):
    """Net3's pump 335 runs on tank 1's level today (17.1 / 19.1 ft): translated, it
    evaluates as today's control does (the evaluator runs it as the same level controls)."""
    wn = wntr.network.WaterNetworkModel(str(demo_site.info.path))
    t = today_thresholds(wn, "335")
    assert (t.sensor, t.sensor_is_tank) == ("1", True)
    assert (t.on_below_m, t.off_above_m) == pytest.approx((17.1 * FT, 19.1 * FT))
    assert today_thresholds(wn, "10") is None  # clock-time controls are no thresholds
    cfg = tank_cfg(demo_site)
    with Evaluator(cfg, demo_site.info) as ev:
        x = today_point(ev.space, wn)
        assert x.tolist() == pytest.approx([17.1 * FT] * 2 + [19.1 * FT] * 2)
        base, res = ev.baseline(), ev.evaluate(x)
    assert res.feasible
    assert res.cost == pytest.approx(base.cost, rel=1e-6)
    b, r = base.per_scenario[0].run, res.per_scenario[0].run
    for pb, pr in zip(b.pumps, r.pumps):
        assert pb.starts == pr.starts and pb.hours_on == pytest.approx(pr.hours_on, abs=1e-3)
    # a site whose sensor is not the one today's control reads has no today's point
    assert today_point(ThresholdSpace(demo_site.cfg.pumps), wn) is None


def test_scada_says_level_for_a_tank(demo_site, tmp_path):
    cfg = tank_cfg(demo_site)
    from wdn_control.records.run import ResultRecord, RunRecord, thresholds_of

    space = ThresholdSpace(cfg.pumps)
    x = np.array([4.0, 6.5, 5.5, 7.4])
    best = ResultRecord("optimised", 1.0, True, None, "mean", ({},), thresholds_of(space, x))
    run = RunRecord("Net3.inp", "abcdef0123", "2026-12-14T02:00:00", "", "discrete", "ei", 1, "EUR",
                    (), "mean", (), best, best, None, site="demo")
    df = scada_frame(run, "psi")  # beside psi a level is in feet, as the US-unit INP has it
    assert set(df["quantity"]) == {"level"} and set(df["unit"]) == {"ft"}
    assert df["switch_on_below"].tolist() == pytest.approx([4.0 / 0.3048, 6.5 / 0.3048], abs=1e-4)
    assert set(scada_frame(run, "bar")["unit"]) == {"m"}
    assert scada_frame(run, "bar")["switch_on_below"].tolist() == [4.0, 6.5]
    p = tmp_path / "scada.csv"
    df.to_csv(p, index=False)
    assert read_thresholds_csv(p, space).tolist() == pytest.approx(x.tolist(), abs=1e-4)  # 4 decimals of ft
    assert set(pd.read_csv(p)["sensor_id"].astype(str)) == {"1"}


def test_pump_closed_in_the_inp_opened_at_00_00_runs(demo_site, tmp_path):
    """Net3's pump 10 is CLOSED in the INP (speed 0); thresholds that start it at 00:00
    start it at speed 1 in memory as in the exported file (EPANET's report agrees)."""
    with Evaluator(demo_site.cfg, demo_site.info) as ev:
        x = np.array([8.4, 9.6, 4.1, 3.9, 9.9, 9.7, 7.2, 4.0])  # 10 night ON below 9.6 m
        assert ev.start_status(x, ev.scenarios[0])["10"] is True
        res = ev.evaluate(x, trace=True)
        inp = write_atomic(tmp_path / "p10.inp", ev.inp_text(x).text)
    tr = res.per_scenario[0].run.trace
    assert tr.pump_kw[0, tr.pump_ids.index("10")] > 10.0  # kW: really pumping
    assert epanet_energy_report(inp).total_cost == pytest.approx(res.energy_cost, rel=1e-3)
