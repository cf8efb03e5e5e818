"""Today's control translated into thresholds must be today's: the same cost and every
pump's hours, or ``init`` and ``check`` name the pump, the difference and why; bypass
links follow their pump only where that reproduces today, and a throttled bypass opens
at today's setting."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import wntr
from epanet_reference import epanet_pump_hours

from wdn_control.formats.rules import controls_block, rules_block
from wdn_control.model.config import DEFAULT_PERIODS, Grid, PumpControl
from wdn_control.model.problem import ThresholdSpace
from wdn_control.onboard.controls import bypass_open_setting
from wdn_control.onboard.replay import Replay, finding

NET6_PLUS = Path(wntr.__file__).resolve().parent / "tests" / "networks_for_testing" / "Net6_plus.inp"


def replay(hours, cost=7154.13, today=7162.33) -> Replay:
    return Replay(np.zeros(2), cost, today, 0.0, "", 0.0, (("reference", ()),), tuple(hours))


def test_a_pump_that_runs_otherwise_is_named_with_its_hours_and_why():
    rep = replay([("P1", 8.11, 13.64), ("P2", 5.0, 5.05)])
    assert not rep.reproduced and rep.differing() == (("P1", 8.11, 13.64),)
    (f,) = finding(rep, {"P1": "its bypass V1 follows its thresholds here"})
    assert f.code == "today_not_reproduced" and f.where == ("P1",)
    assert "costs 7154.13 against today's 7162.33 (-0.11 %)" in f.what
    assert "pump P1 runs 13.64 h against today's 8.11 h (its bypass V1 follows" in f.what
    assert "P2" not in f.what  # 0.05 h: the same hours
    assert finding(replay([("P1", 8.11, 8.15)], cost=7162.40)) == []  # within 0.1 % and 0.1 h
    (g,) = finding(replay([("P1", 8.11, 8.11)], cost=7180.0))  # the cost alone
    assert "(+0.25 %)" in g.what and g.where == ()


def test_a_throttled_bypass_opens_at_todays_setting():
    pumps = (PumpControl("P", "T", DEFAULT_PERIODS[:1], Grid(1.0, 5.0, 0.5), Grid(2.0, 8.0, 0.5),
                         bypass=("V",), sensor_is_tank=True, bypass_open_setting=100.0),)
    sp = ThresholdSpace(pumps)
    ts = sp.to_set(np.array([2.0, 6.0]))
    text, slots = controls_block(sp, ts, "LPS")
    assert "LINK P CLOSED IF NODE T ABOVE 6" in text and "LINK V 100 IF NODE T ABOVE 6" in text
    assert "LINK V CLOSED IF NODE T BELOW 2" in text and len(slots) == 4
    rules, _ = rules_block(sp, ts, "LPS")
    off = rules.split("RULE ")[2]  # the OFF rule: the pump stops, the bypass opens, throttled
    assert "THEN PUMP P STATUS = CLOSED\nAND LINK V SETTING = 100" in off
    plain = ThresholdSpace((PumpControl("P", "T", DEFAULT_PERIODS[:1], Grid(1.0, 5.0, 0.5),
                                        Grid(2.0, 8.0, 0.5), bypass=("V",), sensor_is_tank=True),))
    assert "LINK V OPEN IF NODE T ABOVE 6" in controls_block(plain, ts, "LPS")[0]


def test_todays_bypass_setting_is_read_from_the_controls_on_the_pumps_node():
    """Net6_plus: NEW_VALVE1, a TCV, is given setting 100 by the rule on TANK-3326 (and
    1e9 by a time control, which is not the pump's node's); a pipe bypass has none."""
    wn = wntr.network.WaterNetworkModel(str(NET6_PLUS))
    assert bypass_open_setting(wn, ("NEW_VALVE1",), "TANK-3326") == 100.0
    assert bypass_open_setting(wn, ("NEW_VALVE1",), "TANK-3325") is None
    assert bypass_open_setting(wn, (wn.pipe_name_list[0],), "TANK-3326") is None


@pytest.mark.slow
def test_net6_plus_today_is_reproduced_with_its_bypass_left_to_todays_controls(tmp_path):
    """Tied to PUMP-3829's thresholds, NEW_VALVE1 opened as the pump stopped and drained
    TANK-3326, which today's own rule never does (EPANET: the tank stays at 29.5 ft): the
    pump ran 13.6 h against today's 8.1 h. ``init`` leaves the valve to today's controls
    and says so; today's control as thresholds then costs what today costs and runs every
    pump the same hours, and today's hours are EPANET's own hydraulic loop on the INP itself."""
    from wdn_control.formats.thresholds_csv import read_thresholds_csv
    from wdn_control.model.site import load_site
    from wdn_control.onboard.init import init_site
    from wdn_control.ops.jobs import make_evaluator

    res = init_site(NET6_PLUS, tmp_path / "site.toml")
    pl = {p.pump: p for p in res.proposal.pumps}["PUMP-3829"]
    assert pl.controlled and pl.bypass == ()
    (ch,) = [c for c in res.proposal.choices if c.subject == "pump PUMP-3829 bypass"]
    # init's horizon is the 7 days the gate checks: the hours are their mean day
    assert "NEW_VALVE1" in ch.why and "against today's 1.16 h" in ch.why
    assert not [f for f in res.proposal.diagnosis.findings if f.code == "today_not_reproduced"]
    # the rest on one day (a minute-step EPANET run of the week would take minutes)
    res.path.write_text(res.path.read_text().replace("[objective]\ndays = 7", "[objective]\ndays = 1"))
    site = load_site(res.path)
    with make_evaluator(site) as ev:
        base = ev.baseline()
        got = ev.evaluate(read_thresholds_csv(res.today_csv, ev.space))
    assert abs(got.cost - base.cost) <= 1e-3 * abs(base.cost)
    hb = {p.pump: p.hours_on for p in base.per_scenario[0].run.pumps}
    hg = {p.pump: p.hours_on for p in got.per_scenario[0].run.pumps}
    assert max(abs(hg[p] - hb[p]) for p in hb) <= 0.1
    on_h = epanet_pump_hours(NET6_PLUS, ["PUMP-3829"])["PUMP-3829"]
    assert on_h == pytest.approx(hb["PUMP-3829"], abs=0.1)
