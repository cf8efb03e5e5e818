"""Pumps with a speed pattern. EPANET sets such a pump from its pattern at every hydraulic
step, which re-opens it after every rule that stops it: threshold control drops the
pattern and runs the pump at one speed. The exported INPs must then switch in EPANET
alone as they were scored (EPANET's own energy report), and the gate must refuse an
export that does not."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import wntr
from conftest import ROOT
from epanet import toolkit as tk
from epanet_reference import epanet_steps, parse_energy_report, run_file

from wdn_control.model.network import describe, load_model
from wdn_control.model.site import load_site
from wdn_control.model.today import today_point
from wdn_control.onboard.diagnosis import INFO, WARNING, speed_patterns
from wdn_control.onboard.init import init_site
from wdn_control.ops.gate import gate
from wdn_control.ops.jobs import make_evaluator
from wdn_control.records.run import ResultRecord, RunRecord

ANYTOWN_MP = Path(wntr.__file__).parent / "tests" / "networks_for_testing" / "Anytown_multipointcurves.inp"
NET1 = (ROOT / "sample_networks" / "net1" / "Net1.inp").read_text()


def _net1_with_speed_pattern(tmp_path: Path, values: str, name: str = "net1_speed.inp") -> Path:
    """Net1 whose pump 9 follows speed pattern SPD (its tank-level controls kept)."""
    text, n = re.subn(r"^ 9 +\t9 +\t10 +\tHEAD 1\t;", " 9\t9\t10\tHEAD 1\tPATTERN SPD\t;", NET1, flags=re.M)
    assert n == 1
    text = text.replace("[PATTERNS]\n", f"[PATTERNS]\nSPD\t{values}\n", 1)
    p = tmp_path / name
    p.write_text(text)
    return p


def test_anytown_thresholds_stop_its_pumps_in_epanet_as_scored(tmp_path):
    """WNTR's Anytown with multipoint curves: each of its three pumps has a speed pattern
    of 1.0. Thresholds that stop pump 79 for half the day are scored at 12.14 h ON by the
    evaluator; EPANET's own run of the exported INP agrees on every pump's hours and on
    the cost (with the pattern kept, EPANET ran all three 24 h: the cost of today)."""
    init_site(ANYTOWN_MP, tmp_path / "site.toml")
    site = load_site(tmp_path / "site.toml")
    assert all(p.speed_pattern and p.run_speed == 1.0 for p in site.info.pumps)
    x = np.array([385.9, 382.1, 381.2, 385.3, 381.1, 387.1, 391.8, 390.2, 388.8, 390.7, 396.7, 393.0])
    with make_evaluator(site) as ev:
        assert ev.space.names[2] == "79/day/on_below" and ev.space.names[8] == "79/day/off_above"
        day = ev.evaluate(x).per_scenario[0]
        base = ev.baseline().per_scenario[0]
        text = ev.inp_text(x).text
    rep = parse_energy_report(run_file(text))
    scored = {p.pump: p.hours_on for p in day.run.pumps}
    assert scored["79"] < 20.0 and rep.pump_hours == pytest.approx(scored, abs=0.01)
    assert rep.total_cost == pytest.approx(day.energy_cost, rel=1e-3)
    assert rep.total_cost < base.energy_cost - 100.0  # stopping pump 79 saves, in EPANET too
    assert "PATTERN" not in text[text.index("[PUMPS]"):text.index("[VALVES]")]


def test_a_pump_at_a_constant_speed_runs_at_it_under_thresholds(tmp_path):
    """Net1's pump 9 at speed 0.9 by a constant pattern, today's tank-level controls as the
    thresholds: EPANET's run of the exported INP switches the pump at the hours a hand-
    written Net1 does (pump 9 SPEED 0.9, no pattern, its controls starting it at setting
    0.9), and costs what the evaluator scored."""
    inp = _net1_with_speed_pattern(tmp_path, "0.9\t0.9\t0.9")
    init_site(inp, tmp_path / "site.toml")
    site = load_site(tmp_path / "site.toml")
    assert site.info.pump("9").run_speed == pytest.approx(0.9)
    with make_evaluator(site) as ev:
        x = today_point(ev.space, inp)
        assert x is not None
        day = ev.evaluate(x).per_scenario[0]
        text = ev.inp_text(x).text  # init's day and night periods: the rules form
        engine = ev.engine_text(x).text
    assert "THEN PUMP 9 SETTING = 0.9" in text and "LINK 9 0.9 IF NODE 2 BELOW" in engine
    rep = parse_energy_report(run_file(text))
    assert rep.total_cost == pytest.approx(day.energy_cost, rel=1e-3)
    hand = NET1.replace(" 9               \t9               \t10              \tHEAD 1\t;",
                        " 9\t9\t10\tHEAD 1\tSPEED 0.9\t;", 1)
    hand = hand.replace(" LINK 9 OPEN IF NODE 2 BELOW 110", " LINK 9 0.9 IF NODE 2 BELOW 110", 1)
    assert hand.count("SPEED 0.9") == 1 and "LINK 9 0.9 IF" in hand
    days = re.search(r"^DURATION\s+(\d+):00", text, flags=re.M)  # the site's horizon
    assert days and int(days.group(1)) == 24 * ev.days
    hand = hand.replace(" Duration           \t24:00 ", f" Duration {days.group(1)}:00", 1)
    want = parse_energy_report(run_file(hand.replace("[REPORT]\n", "[REPORT]\n ENERGY YES\n", 1)))
    assert rep.pump_hours["9"] == pytest.approx(want.pump_hours["9"], abs=0.02)
    assert day.run.pumps[0].hours_on == pytest.approx(want.pump_hours["9"], abs=0.02)


def test_speed_patterns_are_told_at_init(tmp_path):
    """A constant pattern is a note; a varying one is a warning that says the pump runs at
    the pattern's highest speed and how to keep the schedule."""
    const = describe(load_model(ANYTOWN_MP), ANYTOWN_MP)
    f = speed_patterns(const)
    assert len(f) == 1 and f[0].severity == INFO and f[0].where == ("78", "79", "80")
    inp = _net1_with_speed_pattern(tmp_path, "0.8\t1.0\t0.9")
    info = describe(load_model(inp), inp)
    assert info.pump("9").run_speed == 1.0 and info.pump("9").speed_min == pytest.approx(0.8)
    (w,) = speed_patterns(info)
    assert w.severity == WARNING and "speeds 0.8 to 1" in w.what and "[[pumps]]" in w.todo


def _run(scored: float | None, exported: float | None, base_cost: float = 100.0,
         best_cost: float = 90.0) -> RunRecord:
    """A run whose best scored ``scored`` (energy) and ``best_cost`` (storage-fair) on
    the reference scenario, against today's ``base_cost`` there."""
    day = {"name": "reference", "energy_cost": scored, "cost": best_cost}
    best = ResultRecord("optimised", best_cost, True, None, "mean", (day,), exported_inp_cost=exported)
    base = ResultRecord("current control", base_cost, True, None, "mean",
                        ({"name": "reference", "energy_cost": base_cost, "cost": base_cost},))
    return RunRecord("n.inp", "h", "t", "s", "discrete", "ei", 1, "EUR", (), "mean", (), base, best, None)


def test_gate_refuses_an_export_that_epanet_runs_at_another_cost():
    """Hand cases. Within 1 % and dearer by less than the saving: passes. 16,468.86
    against 16,011.58 (what the exported INP of WNTR's Anytown cost while its speed
    patterns were kept) is refused, with both figures in the reason; so is an export
    0.5 % dearer than scored where the rules save 0.1 % (Net6 with a rule that never held
    at its tank's top: 7,001.42 against 6,965.60 scored, today 6,980.83)."""
    assert gate(_run(90.0, 90.8), 0.0).passed and gate(_run(90.0, 89.2), 0.0).passed
    assert gate(_run(90.0, None), 0.0).passed and gate(_run(None, 95.0), 0.0).passed
    g = gate(_run(16011.58, 16468.86, 16435.90, 15978.62), 0.0)
    assert not g.passed
    assert "16468.86 EUR/day" in g.reason and "16011.58 (2.9 %)" in g.reason and "reference" in g.reason
    g = gate(_run(6965.60, 7001.42, 6980.83, 6973.36), 0.0)
    assert not g.passed and "35.82 more, which is more than the 7.47 EUR/day" in g.reason
    assert gate(_run(6965.60, 6970.00, 6980.83, 6973.36), 0.0).passed  # 4.40 dearer, 7.47 saved
    assert not gate(_run(0.0, 0.02), 0.0).passed and gate(_run(0.0, 0.005), 0.0).passed
    g = gate(_run(90.0, float("nan")), 0.0)  # EPANET failed on the exported file
    assert not g.passed and "could not run the exported INP" in g.reason


def _epanet_starts_per_day(inp: Path, days: int, pump: str) -> list[int]:
    """Starts of ``pump`` in each day of a ``days``-day run of the INP as it is, counted by
    EPANET's toolkit loop itself (a rise of the pump's power from 0 between two steps)."""
    out, last = [0] * days, None
    for t, _, kw in epanet_steps(inp, [pump], days * 86400, tk.ENERGY):
        on = kw[pump] > 0.0
        if last is False and on and t < days * 86400:
            out[t // 86400] += 1
        last = on
    return out


def test_init_allows_the_starts_of_todays_busiest_day(tmp_path):
    """Net1 with pump 9 on a varying speed pattern: EPANET re-opens it from the pattern,
    and on later days of the week today's control starts it more often than on the
    first. ``init`` sets ``max_starts_per_day`` to twice the busiest day's starts (EPANET's
    own count over the 7 days), so ``check`` finds today's control a feasible baseline."""
    from wdn_control.onboard.check import check_site

    inp = _net1_with_speed_pattern(tmp_path, "0.8\t0.8\t0.9\t1.0\t1.0\t0.9", "net1_vsd.inp")
    per_day = _epanet_starts_per_day(inp, 7, "9")
    assert max(per_day) > per_day[0]  # the first day is not the busiest
    res = init_site(inp, tmp_path / "site.toml")
    assert res.proposal.feasibility.max_starts_per_day == max(6, 2 * max(per_day))
    assert check_site(load_site(tmp_path / "site.toml")).ok
