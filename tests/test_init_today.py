"""``init``'s default site (tank sensors): today's control, translated into its thresholds,
is a point of the space that the optimizer's repair leaves as it is, evaluates as today's
control does, and starts the optimizer from a feasible point.

Independent values: today's thresholds are read from the INP text (Net1:
``LINK 9 OPEN IF NODE 2 BELOW 110`` / ``CLOSED IF ... ABOVE 140``, feet), and today's
control is run by the baseline engine (the INP's own controls, which EPANET times
exactly), against which the translated rules are compared switch by switch.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import forkcli
import numpy as np
import pytest
import wntr
from conftest import ROOT

from wdn_control.model.site import load_site
from wdn_control.model.today import today_point
from wdn_control.onboard.init import init_site
from wdn_control.simulation.evaluator import Evaluator

FT = 0.3048
NET1 = ROOT / "sample_networks" / "net1" / "Net1.inp"
NET6 = Path(wntr.__file__).parent / "library" / "networks" / "Net6.inp"


def _cli(*args):
    return forkcli.run([*args], capture_output=True,
                          text=True, timeout=300, env={**os.environ, "COLUMNS": "200"})


def _point_is_today(cfg_path: Path, on_m: float, off_m: float):
    """Today's point of the site at ``cfg_path``, checked, and its evaluation with the baseline's."""
    site = load_site(cfg_path)
    with Evaluator(site.cfg, site.info) as ev:
        sp = ev.space
        x = today_point(sp, site.info.path)
        assert x is not None
        assert x.tolist() == pytest.approx([on_m] * sp.tau + [off_m] * sp.tau, abs=1e-9)
        # on the grid, inside it and inside the band: the optimizer's repair keeps it as it is
        assert sp.on_grid(x) and sp.in_bounds(x) and sp.satisfies_c2(x)
        assert sp.repair(x, discrete=True).tolist() == pytest.approx(x.tolist(), abs=1e-8)
        return x, ev.baseline(trace=True), ev.evaluate(x, trace=True)


@pytest.mark.slow
def test_default_init_todays_point_is_feasible_and_starts_optimize(tmp_path):
    cfg = tmp_path / "site.toml"
    r = _cli("init", str(NET1), "--out", str(cfg))  # the default: --sensors auto
    assert r.returncode == 0, r.stderr
    pump = tomllib.loads(cfg.read_text())["pumps"][0]
    assert (pump["id"], pump["sensor"]) == ("9", "2")  # tank 2, the node today's control reads
    x, base, res = _point_is_today(cfg, 110 * FT, 140 * FT)
    assert res.feasible, res.per_scenario[0].violations
    assert res.cost == pytest.approx(base.cost, rel=3e-4)
    b, t = base.per_scenario[0].run, res.per_scenario[0].run
    (pb,), (pt,) = b.pumps, t.pumps
    assert pb.starts == pt.starts and pb.hours_on == pytest.approx(pt.hours_on, abs=0.01)
    # today's control is feasible as it is, and a short optimize starts from its point
    r = _cli("evaluate", "--config", str(cfg), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["feasible"] is True, r.stdout + r.stderr
    out = tmp_path / "run"
    r = _cli("optimize", "--config", str(cfg), "--budget", "4", "--out", str(out))
    assert r.returncode == 0, r.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["evaluations"] == 15  # today's point + 10 LHS + 4
    recs = [json.loads(x) for x in (out / "evaluations.jsonl").read_text().splitlines()]
    first = recs[0]
    assert list(first["x"].values()) == pytest.approx(x.tolist(), abs=1e-9)
    assert first["feasible"] is True
    assert run["feasible_evaluations"] >= 1
    # the best is at most today's point's cost (it is in the design, feasible), and rules
    # count as optimised (and are exported) only when they beat today's control
    assert run["best"]["feasible"] is True
    assert run["best"]["cost"] <= first["cost"] + 1e-9
    assert (out / "rules.txt").is_file() == bool(run["improved"])
    if run["improved"]:
        assert run["best"]["cost"] < run["baseline"]["cost"]


@pytest.mark.parametrize("guard", [False, True], ids=["rules", "guarded_rules"])
def test_todays_rules_on_a_tank_are_a_point_of_the_space(tmp_path, guard):
    """Net1 with pump 9's two controls written as two rules (``IF TANK 2 LEVEL BELOW 110
    THEN PUMP 9 STATUS IS OPEN``, ``... ABOVE 140 ... CLOSED``), and the same rules guarded
    by the pump's own status as SCADA-style rules are (``AND PUMP 9 STATUS IS CLOSED``):
    the same thresholds, so today's control is a point of the space as it is with
    controls. EPANET checks rules at its rule step (Net1's default, 6 min) and times
    controls exactly, so the two switch minutes apart; init says so, the starts are the
    same."""
    inp = tmp_path / "Net1_rules.inp"  # written by sample_networks/make_cases.py
    text = (ROOT / "sample_networks" / "net1_rules" / inp.name).read_text()
    assert "LINK 9" not in text and "IF TANK 2 LEVEL BELOW 110\n" in text
    if guard:
        text = text.replace("LEVEL BELOW 110\n", "LEVEL BELOW 110\nAND PUMP 9 STATUS IS CLOSED\n")
        text = text.replace("LEVEL ABOVE 140\n", "LEVEL ABOVE 140\nAND PUMP 9 STATUS = OPEN\n")
    inp.write_text(text)
    assert all(type(c).__name__ == "Rule" for _, c in wntr.network.WaterNetworkModel(str(inp)).controls())
    res = init_site(inp, tmp_path / "site.toml")
    assert res.today_csv is not None
    said = [f.what for f in res.proposal.diagnosis.findings if f.code == "today_not_reproduced"]
    assert said and "checked at EPANET's rule time step (6 min here)" in said[0]
    x, base, r = _point_is_today(res.path, 110 * FT, 140 * FT)
    assert r.feasible, r.per_scenario[0].violations
    (pb,), (pt,) = base.per_scenario[0].run.pumps, r.per_scenario[0].run.pumps
    assert pb.starts == pt.starts and pb.hours_on == pytest.approx(pt.hours_on, abs=0.2)
    assert r.cost == pytest.approx(base.cost, rel=0.02)


def test_a_pump_only_opened_by_a_control_stops_above_the_top(tmp_path):
    """Net1 with ``LINK 9 CLOSED IF NODE 2 ABOVE 140`` removed: the pump is opened below
    110 ft and stops only when EPANET finds tank 2 full. Today's pair is ON below 110 ft,
    OFF one grid step (0.1 m) above the tank's top (150 ft), a level never reached, and it
    runs as today's control does (the baseline engine runs the INP's one control)."""
    inp = tmp_path / "open_only.inp"
    text = NET1.read_text()
    assert "LINK 9 CLOSED IF NODE 2 ABOVE 140" in text
    inp.write_text(text.replace("LINK 9 CLOSED IF NODE 2 ABOVE 140", ""))
    res = init_site(inp, tmp_path / "site.toml")
    assert res.today_csv is not None
    x, base, r = _point_is_today(res.path, 110 * FT, 150 * FT + 0.1)
    assert r.feasible, r.per_scenario[0].violations
    assert r.cost == pytest.approx(base.cost, rel=1e-6)
    (pb,), (pt,) = base.per_scenario[0].run.pumps, r.per_scenario[0].run.pumps
    assert pb.starts == pt.starts and pb.hours_on == pytest.approx(pt.hours_on, abs=0.01)


def test_a_pump_only_closed_by_a_control_never_restarts(tmp_path):
    """WNTR's conditional_controls_1 (``sample_networks``): ``LINK pump1 CLOSED IF NODE
    tank1 ABOVE 50.0`` and no control opens it again. Today's pair is OFF above 50 m, ON
    below the tank's bottom (its minimum, 0 m: a level never below it), so once stopped
    the pump stays stopped, as today; it runs as the baseline engine runs the INP's one
    control."""
    cc1 = ROOT / "sample_networks" / "conditional_controls_1" / "conditional_controls_1.inp"
    assert "LINK pump1 CLOSED IF NODE tank1 ABOVE 50.0" in cc1.read_text()
    res = init_site(cc1, tmp_path / "site.toml")
    assert res.today_csv is not None
    x, base, r = _point_is_today(res.path, 0.0, 50.0)
    assert r.feasible, r.per_scenario[0].violations
    assert r.cost == pytest.approx(base.cost, rel=1e-6, abs=1e-6)
    (pb,), (pt,) = base.per_scenario[0].run.pumps, r.per_scenario[0].run.pumps
    assert pb.starts == pt.starts and pb.hours_on == pytest.approx(pt.hours_on, abs=0.01)
    assert 0.0 < pb.hours_on < 24.0  # it ran, then stopped for good


def test_a_band_narrower_than_the_default_is_kept(tmp_path):
    """Net1 with pump 9 stopped 1 ft above its start level (a 0.3048-m band, narrower than
    the default 0.5 m): init writes today's band, so the point is not pushed apart."""
    inp = tmp_path / "narrow.inp"
    inp.write_text(NET1.read_text().replace("NODE 2 ABOVE 140", "NODE 2 ABOVE 111"))
    res = init_site(inp, tmp_path / "site.toml")
    (pl,) = res.proposal.pumps
    assert pl.min_band_m == pytest.approx(1 * FT, abs=1e-6) and pl.min_band_m <= 1 * FT
    assert tomllib.loads(res.toml)["pumps"][0]["min_band_m"] == pl.min_band_m
    x, base, r = _point_is_today(res.path, 110 * FT, 111 * FT)
    assert r.feasible, r.per_scenario[0].violations
    assert r.cost == pytest.approx(base.cost, rel=1e-3)


@pytest.mark.slow
def test_net6_todays_point_is_feasible_on_the_default_site(tmp_path):
    """Net6's today thresholds are tenths of a foot, 11 of its 19 bands narrower than 0.5 m
    and several at the tank's top level: on init's default site the point is kept as it
    is, and it passes every check -- with the pressure allowance init measured (rules are
    checked each second, today's level controls timed exactly: millimetres apart)."""
    res = init_site(NET6, tmp_path / "site.toml")
    f = tomllib.loads(res.toml)["feasibility"]
    allowance = f.get("pressure_allowance_m", 0.0)
    assert 0.0 <= allowance <= 0.1
    site = load_site(res.path)
    with Evaluator(site.cfg, site.info) as ev:
        x = today_point(ev.space, NET6)
        assert x is not None
        assert ev.space.repair(x, discrete=True).tolist() == pytest.approx(x.tolist(), abs=1e-8)
        base, r = ev.baseline(), ev.evaluate(x)
    assert r.feasible, r.per_scenario[0].violations
    assert r.cost == pytest.approx(base.cost, rel=1e-3)
    # the allowance is no more than the shortfall rounded up to the centimetre
    short = np.max(np.where(base.per_scenario[0].run.junction_min_m < f["service_pressure_m"],
                            base.per_scenario[0].run.junction_min_m - r.per_scenario[0].run.junction_min_m,
                            0.0))
    assert allowance == pytest.approx(np.ceil(max(short, 0.0) / 0.01 - 1e-9) * 0.01, abs=1e-9)


@pytest.mark.slow
def test_kys4_translation_is_todays_control(tmp_path):
    """ky4: pump ~@Pump-1 on tank T-3 (BELOW 90.75 / ABOVE 105.75 ft) is a threshold pair.
    As rules checked every second it once kept tank T-2 empty all day (796.99 against
    395.61 EUR/day); as the evaluator's controls it is today's control: the same cost and
    pump hours, no warning from init or check, and EPANET run by WNTR on both exported
    INPs fills T-2 alike."""
    from wdn_control.onboard.check import check_site

    ky4 = NET6.with_name("ky4.inp")
    res = init_site(ky4, tmp_path / "site.toml")
    assert not [f for f in res.proposal.diagnosis.findings if f.code == "today_point_infeasible"]
    site = load_site(res.path)
    assert "today_point_infeasible" not in [f.code for f in check_site(site).findings]
    with Evaluator(site.cfg, site.info) as ev:
        x = today_point(ev.space, ky4)
        base, r = ev.baseline(), ev.evaluate(x)
        inps = {"today": ev.inp_text(None).text, "rules": ev.inp_text(x).text}
    assert r.energy_cost == pytest.approx(base.energy_cost, rel=1e-3)
    for a, b in zip(r.per_scenario[0].run.pumps, base.per_scenario[0].run.pumps):
        assert a.hours_on == pytest.approx(b.hours_on, abs=0.1), a.pump
    t2 = {}
    for k, text in inps.items():
        p = tmp_path / f"{k}.inp"
        p.write_text(text)
        out = wntr.sim.EpanetSimulator(wntr.network.WaterNetworkModel(str(p))).run_sim(
            file_prefix=str(tmp_path / k))
        t2[k] = float(out.node["pressure"]["T-2"].max())  # a tank's "pressure" is its level
    start = next(t.init_level_m for t in site.info.tanks if t.id == "T-2")
    assert t2["today"] > start + 1.0
    assert t2["rules"] == pytest.approx(t2["today"], abs=0.01)


@pytest.mark.slow
def test_ky4_on_a_junction_sensor_init_says_todays_translation_fails(tmp_path):
    """ky4 with junction sensors: ~@Pump-1's tank thresholds on T-3 become pressures at
    J-375, the junction beside it. Run as the evaluator's controls there, EPANET's own
    loop never has the pump open on the first day (today: 7 h), and the 7 days empty the
    tanks. ``init`` runs that translation, as it does today's tank thresholds, and says it
    fails the site's limits and is not today, naming the sensor and the tank sensor that
    keeps today's control."""
    from epanet_reference import epanet_pump_hours

    from wdn_control.formats.thresholds_csv import read_thresholds_csv

    ky4 = NET6.with_name("ky4.inp")
    res = init_site(ky4, tmp_path / "site.toml", sensors="junction")
    codes = {f.code: f for f in res.proposal.diagnosis.findings}
    bad = codes["today_point_infeasible"]
    assert "J-375" in bad.where and "a tank sensor (init's default) keeps today's control" in bad.todo
    assert "pump ~@Pump-1 runs 0.00 h" in codes["today_not_reproduced"].what
    site = load_site(res.path)
    with Evaluator(site.cfg, site.info) as ev:
        inp = tmp_path / "translated.inp"
        inp.write_text(ev.engine_text(read_thresholds_csv(res.today_csv, ev.space)).text)
    assert epanet_pump_hours(inp, ["~@Pump-1"])["~@Pump-1"] == 0.0
    assert epanet_pump_hours(ky4, ["~@Pump-1"])["~@Pump-1"] > 5.0


def test_a_control_level_above_the_tank_keeps_the_grid_within_the_tank(tmp_path):
    """Net1 with tank 2's maximum cut from 150 to 130 ft: today's ``CLOSED IF NODE 2 ABOVE
    140`` is never reached (the pump stops when EPANET finds the tank full). init warns,
    keeps the grids within one step of the tank's top, and takes today's OFF level as the
    level just above it, which runs as today's control does (the baseline engine runs the
    INP's own 140 ft)."""
    inp = tmp_path / "tight.inp"
    text = NET1.read_text()
    line = next(ln for ln in text.splitlines() if ln.split()[:1] == ["2"] and "150" in ln)
    inp.write_text(text.replace(line, line.replace("150", "130")))
    res = init_site(inp, tmp_path / "site.toml")
    (pl,) = res.proposal.pumps
    top = 130 * FT
    warn = [f for f in res.proposal.diagnosis.findings if f.code == "control_level_out_of_range"]
    assert len(warn) == 1 and "42.67 m (140 ft)" in warn[0].what and "39.62 m (130 ft)" in warn[0].what
    step = pl.grids.upper.step_m
    assert top < pl.grids.upper.max_m <= top + step + 1e-9  # no level far above the top
    on, off = pl.today_m
    assert on == pytest.approx(110 * FT) and top < off <= top + step + 1e-9
    # the same on the lattice of today's level: whole steps below 140 ft
    assert (140 * FT - off) / step == pytest.approx(round((140 * FT - off) / step), abs=1e-6)
    x, base, r = _point_is_today(res.path, 110 * FT, off)
    assert r.feasible, r.per_scenario[0].violations
    assert r.cost == pytest.approx(base.cost, rel=3e-4)
    (pb,), (pt,) = base.per_scenario[0].run.pumps, r.per_scenario[0].run.pumps
    assert pb.starts == pt.starts and pb.hours_on == pytest.approx(pt.hours_on, abs=0.01)


NET3 = Path(wntr.__file__).parent / "library" / "networks" / "Net3.inp"


@pytest.mark.parametrize("inp, pump, on_h", [
    (ROOT / "sample_networks" / "net1_timer" / "Net1_timer.inp", "9", ((20, 14),)),
    (NET3, "10", ((1, 15),)),
    (ROOT / "sample_networks" / "net1_clock_rules" / "Net1_clock_rules.inp", "9", ((20, 14),)),
], ids=["clocktime", "net3_at_time", "clock_rule"])
def test_a_daily_timer_is_a_point_of_the_space(tmp_path, inp, pump, on_h):
    """A pump on a daily timer: Net1_timer's ``LINK 9 OPEN AT CLOCKTIME 8 PM`` / ``CLOSED AT
    CLOCKTIME 2 PM``, Net3's pump 10, opened at 1 h and closed at 15 h of each of its 7
    days (``AT TIME 1``, ``15``, ``25``, ...), and Net1_clock_rules' one rule on the
    clock (``IF SYSTEM CLOCKTIME >= 2 PM AND ... < 8 PM THEN ... CLOSED ELSE ... OPEN``,
    which WNTR alone cannot read). ``init`` splits the tariff's periods at the
    timer's clock times; today's point holds the pump ON in the periods the timer runs it
    (ON below a level above the tank's top) and OFF in the others (ON below a level at or
    under its bottom, OFF a band over it), and it runs as the baseline engine runs the
    INP's own timer: the same cost, starts and hours."""
    text = inp.read_text(encoding="latin-1").upper()
    assert "AT CLOCKTIME" in text or "AT TIME" in text or "SYSTEM CLOCKTIME" in text
    res = init_site(inp, tmp_path / "site.toml")
    assert res.today_csv is not None
    plan = next(p for p in res.proposal.pumps if p.pump == pump)
    assert plan.timer == tuple((a * 3600, b * 3600) for a, b in on_h)
    assert "a daily timer runs it today" in plan.why
    cfg = tomllib.loads(res.path.read_text())
    periods = next(p for p in cfg["pumps"] if p["id"] == pump)["periods"]
    edges = {p["start"] for p in periods}
    assert {f"{a:02d}:00" for ab in on_h for a in ab} <= edges  # split at the timer's times
    site = load_site(res.path)
    with Evaluator(site.cfg, site.info) as ev:
        sp = ev.space
        x = today_point(sp, site.info.path)
        assert x is not None and sp.on_grid(x) and sp.in_bounds(x) and sp.satisfies_c2(x)
        t = next(t for t in site.info.tanks if t.id == plan.sensor)
        for j, q in enumerate(sp.pairs):
            if q.pump != pump:
                continue
            h = q.period.start_s / 3600
            runs = any(a <= h < b if a < b else (h >= a or h < b) for a, b in on_h)
            if runs:  # starts at once (every level is below ON), never stops
                assert x[j] > t.max_level_m
            else:  # never starts (no level is below ON), stops at once
                assert x[j] <= t.min_level_m + 1e-9 and x[j + sp.tau] < t.max_level_m
        base, r = ev.baseline(), ev.evaluate(x)
    assert r.feasible, r.per_scenario[0].violations
    assert r.cost == pytest.approx(base.cost, rel=1e-6)
    for pb, pt in zip(base.per_scenario[0].run.pumps, r.per_scenario[0].run.pumps):
        assert pb.pump == pt.pump and pb.starts == pt.starts
        assert pb.hours_on == pytest.approx(pt.hours_on, abs=0.01)


def _timer_of(tmp_path: Path, controls: str, duration_h: int = 24, rules: str = "") -> tuple | None:
    """``daily_timer`` of pump 9 in Net1 with ``controls`` (and ``rules``) instead of its own."""
    from wdn_control.model.today import daily_timer

    text = NET1.read_text()
    text = text.replace("LINK 9 OPEN IF NODE 2 BELOW 110", controls).replace(
        "LINK 9 CLOSED IF NODE 2 ABOVE 140", "")
    text = text.replace("Duration           \t24:00", f"Duration           \t{duration_h}:00")
    text = text.replace("[RULES]", "[RULES]\n" + rules)
    inp = tmp_path / "t.inp"
    inp.write_text(text)
    wn = wntr.network.WaterNetworkModel(str(inp))
    assert wn.options.time.duration == duration_h * 3600
    return daily_timer(wn, "9")


def test_what_is_a_daily_timer_and_what_is_not(tmp_path):
    """Hand-written controls of Net1's pump 9 (initially open): a clock-time pair is a
    timer (its stretch across midnight one), so are ``AT TIME`` controls that repeat each
    day of a 2-day run; ``AT TIME`` controls on the first day only of that run are not
    (the second day runs otherwise), nor a timer mixed with a level control, nor one
    that opens and closes the pump at the same time."""
    assert _timer_of(tmp_path, "LINK 9 CLOSED AT CLOCKTIME 6 AM\n LINK 9 OPEN AT CLOCKTIME 10 PM") \
        == ((22 * 3600, 6 * 3600),)
    assert _timer_of(tmp_path, "LINK 9 CLOSED AT TIME 2\n LINK 9 OPEN AT TIME 5\n"
                     " LINK 9 CLOSED AT TIME 26\n LINK 9 OPEN AT TIME 29", 48) \
        == ((5 * 3600, 2 * 3600),)
    assert _timer_of(tmp_path, "LINK 9 CLOSED AT TIME 2\n LINK 9 OPEN AT TIME 5", 48) is None
    assert _timer_of(tmp_path, "LINK 9 CLOSED AT CLOCKTIME 6 AM\n LINK 9 OPEN IF NODE 2 BELOW 110") is None
    assert _timer_of(tmp_path, "LINK 9 CLOSED AT CLOCKTIME 6 AM\n LINK 9 OPEN AT CLOCKTIME 6 AM") is None


def test_timer_pair_and_split_periods():
    """The pairs that hold a pump ON or OFF for a whole period, hand-computed on grids of
    0.1 m around a tank of 0.5-4 m, and the tariff's periods split at a timer's times."""
    from wdn_control.model.config import Period
    from wdn_control.model.tariff import PriceBlock, Tariff
    from wdn_control.model.today import timer_pair
    from wdn_control.onboard.plan import PumpPlan, pump_periods

    lower, upper = np.round(np.arange(0.4, 4.15, 0.1), 9), np.round(np.arange(0.5, 4.75, 0.1), 9)
    assert timer_pair(True, lower, upper, 0.5, 0.5, 4.0) == pytest.approx((4.1, 4.6))
    assert timer_pair(False, lower, upper, 0.5, 0.5, 4.0) == pytest.approx((0.5, 1.0))
    assert timer_pair(True, lower[lower <= 4.0], upper, 0.5, 0.5, 4.0) is None  # not above the top
    tariff = Tariff((PriceBlock(0, 7 * 3600, 0.1), PriceBlock(7 * 3600, 23 * 3600, 0.2),
                     PriceBlock(23 * 3600, 86400, 0.1)))
    plan = PumpPlan("P", True, "T", "tank", "", None, timer=((3600, 15 * 3600),))
    got = [(p.name, p.start_s // 3600, p.end_s // 3600) for p in pump_periods(plan, tariff)]
    assert got == [("day0700", 7, 15), ("day1500", 15, 23), ("night2300", 23, 1), ("night0100", 1, 7)]
    assert pump_periods(PumpPlan("P", True, "T", "tank", "", None), tariff) == (
        Period("day", 7 * 3600, 23 * 3600), Period("night", 23 * 3600, 7 * 3600))


def test_speed_settings_that_open_and_close_a_pump_are_todays_pair(tmp_path):
    """Net1's two controls written as speed settings, as some tools save them (D-Town's
    ``LINK PU1 1.0000 IF NODE T1 BELOW 4.0000``): ``LINK 9 1 IF NODE 2 BELOW 110`` and
    ``LINK 9 0 IF NODE 2 ABOVE 140``. EPANET runs a setting of 0 as closed and of 1 as
    open at speed 1, so today's pair is 110 / 140 ft, and it runs as the baseline engine
    runs the INP's own settings. ``info`` calls them controls (a WNTR Control is a
    subclass of its Rule), and rules stay rules."""
    from wdn_control.model.network import describe, load_model

    text = NET1.read_text()
    for old, new in (("LINK 9 OPEN IF NODE 2 BELOW 110", "LINK 9 1.0000 IF NODE 2 BELOW 110"),
                     ("LINK 9 CLOSED IF NODE 2 ABOVE 140", "LINK 9 0 IF NODE 2 ABOVE 140")):
        assert old in text
        text = text.replace(old, new)
    inp = tmp_path / "settings.inp"
    inp.write_text(text)
    assert {c.kind for c in describe(load_model(inp), inp).controls} == {"control"}
    rules = ROOT / "sample_networks" / "net1_rules" / "Net1_rules.inp"
    assert {c.kind for c in describe(load_model(rules), rules).controls if "9" in c.targets} == {"rule"}
    res = init_site(inp, tmp_path / "site.toml")
    assert res.today_csv is not None
    assert not [f for f in res.proposal.diagnosis.findings if f.code == "today_not_reproduced"]
    x, base, r = _point_is_today(res.path, 110 * FT, 140 * FT)
    assert r.feasible, r.per_scenario[0].violations
    assert r.cost == pytest.approx(base.cost, rel=3e-4)
    (pb,), (pt,) = base.per_scenario[0].run.pumps, r.per_scenario[0].run.pumps
    assert pb.starts == pt.starts and pb.hours_on == pytest.approx(pt.hours_on, abs=0.01)


def test_what_is_a_timer_of_rules_and_what_is_not(tmp_path):
    """Hand-written rules on Net1's pump 9 (initially open, its controls removed): a rule
    on the clock with an ELSE is a timer, so are two event rules (``=``) and two range
    rules; a rule that also reads a tank is not, nor two rules that set the pump both
    ways at once, nor a clock time off the minute."""
    def timer(rules: str):
        return _timer_of(tmp_path, "", rules=rules)

    assert timer("RULE A\nIF SYSTEM CLOCKTIME >= 6:00\nAND SYSTEM CLOCKTIME < 22:00\n"
                 "THEN PUMP 9 STATUS IS CLOSED\nELSE PUMP 9 STATUS IS OPEN\n") == ((22 * 3600, 6 * 3600),)
    assert timer("RULE A\nIF SYSTEM CLOCKTIME = 6:00\nTHEN PUMP 9 STATUS IS CLOSED\n\n"
                 "RULE B\nIF SYSTEM CLOCKTIME = 22:00\nTHEN PUMP 9 STATUS IS OPEN\n") == ((22 * 3600, 6 * 3600),)
    assert timer("RULE A\nIF SYSTEM CLOCKTIME >= 22:00\nOR SYSTEM CLOCKTIME < 6:00\n"
                 "THEN PUMP 9 STATUS IS OPEN\n\nRULE B\nIF SYSTEM CLOCKTIME >= 6:00\n"
                 "AND SYSTEM CLOCKTIME < 22:00\nTHEN PUMP 9 STATUS IS CLOSED\n") == ((22 * 3600, 6 * 3600),)
    assert timer("RULE A\nIF SYSTEM CLOCKTIME >= 6:00\nAND TANK 2 LEVEL ABOVE 120\n"
                 "THEN PUMP 9 STATUS IS CLOSED\nELSE PUMP 9 STATUS IS OPEN\n") is None
    assert timer("RULE A\nIF SYSTEM CLOCKTIME >= 6:00\nTHEN PUMP 9 STATUS IS CLOSED\n\n"
                 "RULE B\nIF SYSTEM CLOCKTIME >= 5:00\nTHEN PUMP 9 STATUS IS OPEN\n") is None
    assert timer("RULE A\nIF SYSTEM CLOCKTIME >= 6:00:30\nTHEN PUMP 9 STATUS IS CLOSED\n"
                 "ELSE PUMP 9 STATUS IS OPEN\n") is None


def test_a_timer_in_a_snapshot_inp_is_read_for_the_day_the_tool_runs(tmp_path):
    """A snapshot INP (duration 0) with a clock-time timer: the tool runs it for 24 h, and
    the timer is read for that day."""
    assert _timer_of(tmp_path, "LINK 9 CLOSED AT CLOCKTIME 6 AM\n LINK 9 OPEN AT CLOCKTIME 10 PM", 0) \
        == ((22 * 3600, 6 * 3600),)
