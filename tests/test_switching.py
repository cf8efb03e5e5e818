"""When the evaluator switches a pump: hand-computed crossing times, EPANET's own level
controls, periods whose edges fall inside a hydraulic step, and a candidate that makes
EPANET crawl.

The network is built here so that every time is known by hand: a tank of 20 m diameter
(314.16 m²) feeds a 10 L/s demand and is filled through a flow control valve set to
30 L/s while the pump runs, so it drains at 10 L/s and fills at a net 20 L/s. From 5 m,
thresholds 4 / 6 m switch the pump ON when 1 m has drained (31,416 s, 08:43:36) and OFF
when 2 m have been filled (a further 31,416 s, 17:27:12).
"""

from __future__ import annotations

import math
from dataclasses import replace

import forkcli
import numpy as np
import pytest
from epanet_reference import epanet_status_log, without_write_time
from test_export import switches_from_epanet, switches_from_trace

from wdn_control.fileio import write_atomic
from wdn_control.model.site import load_site
from wdn_control.ops.jobs import inp_cost
from wdn_control.simulation.evaluator import Evaluator

AREA = math.pi * 10.0 ** 2  # m²
DEMAND, FILL = 0.010, 0.030  # m³/s
T_ON = 1.0 * AREA / DEMAND  # 5 m -> 4 m draining
T_OFF = T_ON + 2.0 * AREA / (FILL - DEMAND)  # 4 m -> 6 m filling

INP = """[TITLE]
one pump, one tank, known rates
[JUNCTIONS]
J 0 10 FLAT
N 0 0
M 0 0
[RESERVOIRS]
R 0
[TANKS]
T 40 5 0 10 20 0
[PIPES]
P1 T J 100 300 130 0 Open
P2 M T 10 300 130 0 Open
[PUMPS]
PU R N HEAD C1
[VALVES]
V N M 300 FCV 30 0
[CURVES]
C1 30 60
[PATTERNS]
FLAT 1
[CONTROLS]
LINK PU OPEN IF NODE T BELOW {on}
LINK PU CLOSED IF NODE T ABOVE {off}
[STATUS]
PU Closed
[TIMES]
DURATION 24:00
HYDRAULIC TIMESTEP 1:00
PATTERN TIMESTEP 1:00
REPORT TIMESTEP 1:00
[OPTIONS]
UNITS LPS
[REPORT]
[END]
"""

SITE = """[site]
name = "switching"
network = "net.inp"
[tariff]
blocks = [{{ start = "00:00", end = "24:00", price = 0.1 }}]
[feasibility]
service_pressure_m = 0.0
calibrate = true
[[pumps]]
id = "PU"
sensor = "T"
{periods}lower = {{ min = 1.0, max = 9.0, step = 0.5 }}
upper = {{ min = 1.5, max = 9.5, step = 0.5 }}
"""


ALL_DAY = 'periods = [{ name = "all", start = "00:00", end = "24:00" }]\n'


def _site(tmp_path, periods: str = ALL_DAY, on: float = 4.0, off: float = 6.0):
    (tmp_path / "net.inp").write_text(INP.format(on=on, off=off))
    (tmp_path / "site.toml").write_text(SITE.format(periods=periods))
    return load_site(tmp_path / "site.toml")


def _crawling_site(tmp_path):
    """A 2-m-wide tank filled at 6.4 m/h with 1-cm grids: a 1-cm band makes EPANET crawl."""
    small = INP.replace("T 40 5 0 10 20 0", "T 40 5 0 10 2 0")
    (tmp_path / "net.inp").write_text(small.format(on=4.0, off=6.0))
    (tmp_path / "site.toml").write_text(SITE.format(periods=ALL_DAY).replace(
        "step = 0.5 }", "step = 0.01 }").replace("[[pumps]]", "[[pumps]]\nmin_band_m = 0.0"))
    return load_site(tmp_path / "site.toml")


def test_level_thresholds_switch_at_the_hand_computed_second(tmp_path):
    site = _site(tmp_path)
    with Evaluator(site.cfg, site.info) as ev:
        x = np.array([4.0, 6.0])
        res = ev.evaluate(x, trace=True)
        tr = res.per_scenario[0].run.trace
        mine = switches_from_trace(tr, "PU")
        text = ev.inp_text(x).text
        # one whole-day period: the file EPANET runs alone is the evaluator's own controls
        assert without_write_time(text) == without_write_time(ev.engine_text(x).text)
        assert "LINK PU OPEN IF NODE T BELOW 4" in text
    assert [s for _, s in mine] == ["open", "closed"]
    assert mine[0][0] == pytest.approx(T_ON, abs=1) and mine[1][0] == pytest.approx(T_OFF, abs=1)
    # EPANET's own level controls (the INP's, today's control at the same levels)
    today = switches_from_epanet(epanet_status_log(tmp_path / "net.inp"), "PU")
    assert today == mine
    # and the pump's hours are the hand's: ON from T_ON to T_OFF
    assert res.per_scenario[0].run.pumps[0].hours_on == pytest.approx((T_OFF - T_ON) / 3600, abs=1 / 3600)
    assert res.feasible or res.reasons


def test_periods_switch_at_their_edges_inside_a_step(tmp_path):
    """Day 06:30-23:00 (an edge inside the 1-h step) with thresholds that act at once:
    the evaluator switches at 06:30 sharp and at the hand's crossings, and EPANET's run of
    the standalone rules of the same thresholds within two seconds of it."""
    periods = ('periods = [{ name = "day", start = "06:30", end = "23:00" }, '
               '{ name = "night", start = "23:00", end = "06:30" }]\n')
    site = _site(tmp_path, periods)
    with Evaluator(site.cfg, site.info) as ev:
        # night: 1.0 / 9.5 (the pump stays off from 5 m); day: ON below 5.0, OFF above 6.0
        v = {"PU/night/on_below": 1.0, "PU/night/off_above": 9.5,
             "PU/day/on_below": 5.0, "PU/day/off_above": 6.0}
        x = np.array([v[n] for n in ev.space.names])
        res = ev.evaluate(x, trace=True)
        mine = switches_from_trace(res.per_scenario[0].run.trace, "PU")
        inp = write_atomic(tmp_path / "rules.inp", ev.inp_text(x).text)
        exported = inp_cost(site, ev.inp_text(x))
    # by hand: 4.255 m at 06:30 (below 5.0: ON at once), 6.0 m 27,407 s later (OFF), 5.0 m
    # after 31,416 s more of draining (ON, 22:50), then the night's band keeps it ON
    level_at_edge = 5.0 - (6.5 * 3600) * DEMAND / AREA
    t_full = 6.5 * 3600 + (6.0 - level_at_edge) * AREA / (FILL - DEMAND)
    t_again = t_full + 1.0 * AREA / DEMAND
    assert [s for _, s in mine] == ["open", "closed", "open"]
    assert mine[0][0] == 6 * 3600 + 1800
    assert mine[1][0] == pytest.approx(t_full, abs=1) and mine[2][0] == pytest.approx(t_again, abs=1)
    got = switches_from_epanet(epanet_status_log(inp), "PU")
    assert [s for _, s in got] == [s for _, s in mine]
    # each rule switches within a rule step (2 s) of its crossing, and a later switch
    # moves the next crossing by as much: switch k within 2 (k + 1) s
    assert all(abs(a - b) <= 2 * (k + 1) for k, ((a, _), (b, _)) in enumerate(zip(got, mine))), (got, mine)
    assert exported == pytest.approx(res.energy_cost, rel=1e-3)


def test_a_candidate_that_makes_epanet_crawl_is_stopped_with_its_reason(tmp_path):
    """A 1-cm band on a small tank (2 m across, filled at 6.4 m/h): the pump switches every
    few seconds, thousands of hydraulic steps against today's 209 (its 2-m band). It is
    stopped at 20 times today's steps and is infeasible, with the reason; the evaluator
    goes on to the next candidate."""
    site = _crawling_site(tmp_path)
    with Evaluator(site.cfg, site.info) as ev:
        base = ev.baseline().per_scenario[0].run.n_steps
        slow = ev.evaluate(np.array([5.0, 5.01]))
        assert not slow.feasible
        why = slow.per_scenario[0].run.error.text
        assert why == f"simulation too slow: {20 * base} steps, today's control takes {base} on this day"
        assert ev._rules_sim().last_steps == ev.step_limit(ev.scenarios[0])
        ok = ev.evaluate(np.array([4.0, 6.0]))  # the next one runs as usual
        assert ok.completed


def test_a_run_never_depends_on_the_one_before(demo_site, demo_eval):
    """Candidates evaluated in either order give the same numbers (a pump opened at 00:00
    by one candidate must start closed at setting 0 under the next)."""
    sp = demo_eval.space
    xs = [sp.repair(np.random.default_rng(s).uniform(sp.lower_bounds, sp.upper_bounds), True)
          for s in range(12)]
    a = [demo_eval.evaluate(x).cost for x in xs]
    with Evaluator(demo_site.cfg, demo_site.info) as ev:
        b = [ev.evaluate(x).cost for x in xs[::-1]][::-1]
    assert a == pytest.approx(b, rel=1e-9)


@pytest.mark.slow
def test_a_run_with_a_crawling_candidate_finishes(tmp_path):
    """The same crawling candidate as a warm start of a short optimize run: the run ends,
    and its log keeps the candidate as infeasible with the reason."""
    import json

    from wdn_control.ops.jobs import optimize_folder, plan_of

    site = _crawling_site(tmp_path)
    plan = replace(plan_of(site, budget=2, seed=1), warm=(np.array([5.0, 5.01]),))
    out = tmp_path / "run"
    run = optimize_folder(site, out, plan).run
    # the design, the warm start and today's control as thresholds, then the budget
    assert run.evaluations == plan.optimizer.initial_design + 2 + 2
    rows = [json.loads(ln) for ln in (out / "evaluations.jsonl").read_text().splitlines()]
    slow = [r for r in rows if list(r["x"].values()) == [5.0, 5.01]]
    assert slow and not slow[0]["feasible"]
    assert any("simulation too slow" in why for why in slow[0]["reasons"]), slow[0]["reasons"]


@pytest.mark.slow
def test_evaluate_json_of_a_failing_candidate_is_strict_json(tmp_path):
    """`evaluate --json` on the crawling candidate: the failed day's cost is null, never a
    bare NaN that JSON readers refuse."""
    import json

    site = _crawling_site(tmp_path)
    pump = site.cfg.pumps[0].pump
    (tmp_path / "slow.csv").write_text(f"pump,period,on_below_m,off_above_m\n{pump},all,5.0,5.01\n")
    r = forkcli.run(["evaluate", "--config",
                        str(tmp_path / "site.toml"), "--thresholds", str(tmp_path / "slow.csv"),
                        "--json"], capture_output=True, text=True, timeout=300)
    assert "Traceback" not in r.stderr, r.stderr

    def refuse(name):
        raise ValueError(f"bare {name} in JSON")

    d = json.loads(r.stdout, parse_constant=refuse)
    assert d["feasible"] is False
    assert any("simulation too slow" in " ".join(map(str, s.get("violations", []))) or
               s.get("cost") is None for s in d["per_scenario"])
