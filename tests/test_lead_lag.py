"""Lead and lag pumps (``[[pumps]] lag_of``): the order between a station's pumps by
hand, its refusals, and a station onboarded whole: ``sample_networks/net1_lag`` (Net1
with a second pump on the same tank, staggered levels) and WNTR's ky4 (a pump that runs
all day with no control), today's control a point of the space that evaluates as today,
checked against EPANET's own energy report of the INP."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import wntr
from epanet_reference import parse_energy_report, run_file

from wdn_control.errors import ConfigError
from wdn_control.formats.thresholds_csv import read_thresholds_csv
from wdn_control.model.config import DEFAULT_PERIODS, Grid, PumpControl
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.site import load_site
from wdn_control.onboard.init import init_site
from wdn_control.optimize.local import coordinate_moves
from wdn_control.optimize.space import SearchSpace
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.multiday import with_duration

ROOT = Path(__file__).resolve().parents[1]
LAG_INP = ROOT / "sample_networks" / "net1_lag" / "Net1_lag.inp"
ONE = (DEFAULT_PERIODS[0].__class__("all", 0, 86400),)


def _pump(pid: str, lag_of: str | None = None, band: float = 1.0) -> PumpControl:
    return PumpControl(pid, "T", ONE, Grid(1.0, 5.0, 1.0), Grid(2.0, 6.0, 1.0), min_band_m=band,
                       sensor_is_tank=True, lag_of=lag_of)


def test_the_order_by_hand():
    """x = [A on, B on, A off, B off]: B (the lag) at or below A (the lead), both ON and OFF."""
    sp = ThresholdSpace((_pump("A"), _pump("B", "A")))
    assert sp.order == ((1, 0),)
    assert sp.satisfies_c2(np.array([3.0, 2.0, 5.0, 4.0]))
    assert sp.satisfies_c2(np.array([3.0, 3.0, 5.0, 5.0]))  # equal: both start together
    assert not sp.satisfies_c2(np.array([3.0, 4.0, 5.0, 6.0]))  # B starts before A
    assert not sp.satisfies_c2(np.array([3.0, 2.0, 4.0, 5.0]))  # B stops after A
    assert sp.satisfies_c2(np.array([3.0, 4.0, 5.0, 6.0]), band=False)  # given rules: any order
    # repair lowers the lag to the highest levels at or below the lead's
    assert sp.repair(np.array([3.0, 4.0, 5.0, 6.0]), True).tolist() == [3.0, 3.0, 5.0, 5.0]
    assert sp.repair(np.array([3.0, 3.0, 4.0, 5.0]), True).tolist() == [3.0, 3.0, 4.0, 4.0]
    # the lag's band of 2 then lowers its ON as well: OFF 3 (the lead's), ON 1
    wide = ThresholdSpace((_pump("A"), _pump("B", "A", band=2.0)))
    assert wide.repair(np.array([2.0, 2.0, 3.0, 6.0]), True).tolist() == [2.0, 1.0, 3.0, 3.0]
    # a chain C -> B -> A is ordered in one pass
    chain = ThresholdSpace((_pump("C", "B"), _pump("A"), _pump("B", "A")))
    x = chain.repair(np.array([5.0, 2.0, 5.0, 6.0, 3.0, 6.0]), True)
    assert chain.satisfies_c2(x) and x.tolist() == [2.0, 2.0, 2.0, 3.0, 3.0, 3.0]


def test_every_proposal_generator_keeps_the_order():
    sp = ThresholdSpace((_pump("A"), _pump("B", "A"), _pump("C", "B")))
    ss = SearchSpace(sp, True)
    rng = np.random.default_rng(3)
    for X in (ss.lhs(300, rng), ss.uniform(300, rng), ss.neighbours(ss.lhs(5, rng), 60, rng),
              ss.repair_rows(rng.uniform(sp.lower_bounds, sp.upper_bounds, (300, sp.dim)))):
        assert all(ss.valid(x) for x in X)
    centre = ss.lhs(1, rng)[0]
    assert all(ss.valid(x) for x in coordinate_moves(ss, centre, 1))


@pytest.fixture(scope="module")
def lag_site(tmp_path_factory):
    d = tmp_path_factory.mktemp("lag")
    shutil.copy(LAG_INP, d / LAG_INP.name)
    res = init_site(d / LAG_INP.name, d / "site.toml")
    return load_site(d / "site.toml"), res, d


def _energy_report(inp: Path, days: int = 1):
    """EPANET's energy report of the INP run for ``days`` days (hours ON: the whole run's)."""
    text = with_duration(inp.read_text().replace("[REPORT]\n", "[REPORT]\n ENERGY YES\n", 1), days * 86400)
    return parse_energy_report(run_file(text), duration_h=24.0 * days)


def test_the_station_is_onboarded_whole_and_today_is_a_point(lag_site):
    """Both pumps run today (EPANET's own report of the INP): both are put under control,
    9B as the lag of 9; today's staggered control is a point of the space, and it runs as
    today: the same cost and each pump's hours within 0.1 h of EPANET's report."""
    site, res, d = lag_site
    rep = _energy_report(LAG_INP)
    assert rep.pump_hours["9"] > 20 and 9 < rep.pump_hours["9B"] < 12  # the lag runs
    week = _energy_report(LAG_INP, 7)  # init's horizon: the 7 days the gate checks
    pumps = {p.pump: p for p in site.cfg.pumps}
    assert set(pumps) == {"9", "9B"} and pumps["9B"].lag_of == "9" and pumps["9"].lag_of is None
    assert 'lag_of = "9"' in res.toml
    with Evaluator(site.cfg, site.info) as ev:
        x = read_thresholds_csv(d / "site_today.csv", ev.space)
        assert ev.space.satisfies_c2(x) and ev.space.on_grid(x) and ev.space.in_bounds(x)
        today, thr = ev.baseline(), ev.evaluate(x)
        assert thr.cost == pytest.approx(today.cost, rel=1e-3)
        hours = {p.pump: p.hours_on for p in thr.per_scenario[0].run.pumps}
        for pid in ("9", "9B"):
            assert hours[pid] == pytest.approx(week.pump_hours[pid] / 7, abs=0.1)


def test_a_short_run_proposes_only_ordered_points(lag_site, tmp_path):
    from wdn_control.model.config import ExecutionSettings
    from wdn_control.ops.jobs import optimize_folder, plan_of

    site, _, _ = lag_site
    site = replace(site, cfg=replace(site.cfg, execution=ExecutionSettings("serial")))
    plan = plan_of(site, budget=6)
    run = optimize_folder(site, tmp_path / "run", plan).run
    sp = ThresholdSpace(site.cfg.pumps)
    import json

    xs = [sp.vector_of(json.loads(x)["x"])
          for x in (tmp_path / "run" / "evaluations.jsonl").read_text().splitlines() if '"x"' in x]
    assert len(xs) >= 16 and all(x is not None and sp.satisfies_c2(x) for x in xs)
    assert run.best is not None


@pytest.mark.parametrize("edit,key,words", [
    ('lag_of = "9"', "lag_of", "unknown pump 'P7'"),
    ('lag_of = "9"', "lag_of", "is the pump itself"),
    ('lag_of = "9"', "lag_of", "loops"),
    ('sensor = "2"  # tank\nlag_of = "9"', "lag_of", "expected the same sensor"),
    ('lag_of = "9"', "lag_of", "do not reach below its lead's"),
    ('lag_of = "9"', "lag_of", "different periods"),
], ids=["unknown", "itself", "loop", "sensor", "grids", "periods"])
def test_lag_of_mistakes(lag_site, tmp_path, edit, key, words):
    site, res, d = lag_site
    text = res.toml
    if words.startswith("unknown"):
        text = text.replace('lag_of = "9"', 'lag_of = "P7"')
    elif words.startswith("is the"):
        text = text.replace('lag_of = "9"', 'lag_of = "9B"')
    elif words == "loops":
        text = text.replace('id = "9"\n', 'id = "9"\nlag_of = "9B"\n', 1)
    elif words.startswith("expected the same"):
        text = text.replace('sensor = "2"  # tank\nlag_of = "9"', 'sensor = "10"\nlag_of = "9"')
    elif words.startswith("do not"):
        i = text.index('id = "9B"')
        text = text[:i] + text[i:].replace("lower = { min = 30.404", "lower = { min = 35.004", 1)
    else:
        i = text.index('id = "9B"')
        text = text[:i] + text[i:].replace('name = "night"', 'name = "cheap"', 1)
    p = d / f"bad_{abs(hash(words))}.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_site(p)
    msg = str(ei.value)
    assert "[[pumps]][" in msg and f"] {key}:" in msg and words in msg, msg


def test_a_pump_with_no_control_that_runs_all_day_leads(tmp_path):
    """ky4 (WNTR): ~@Pump-2 has no control and runs 24 h (199 of 486 EUR/day today); it is
    put under control as its station's lead, ON all day at the top of its grids, and
    ~@Pump-1 (today's tank control) is its lag; today's control is reproduced."""
    src = Path(wntr.__file__).resolve().parent / "library" / "networks" / "ky4.inp"
    shutil.copy(src, tmp_path / "ky4.inp")
    res = init_site(tmp_path / "ky4.inp", tmp_path / "site.toml")
    site = load_site(res.path)
    pumps = {p.pump: p for p in site.cfg.pumps}
    assert set(pumps) == {"~@Pump-1", "~@Pump-2"} and pumps["~@Pump-1"].lag_of == "~@Pump-2"
    assert "today_not_reproduced" not in {f.code for f in res.proposal.diagnosis.findings}
    with Evaluator(site.cfg, site.info) as ev:
        x = read_thresholds_csv(res.today_csv, ev.space)
        assert ev.space.satisfies_c2(x)
        thr, today = ev.evaluate(x), ev.baseline()
        assert thr.cost == pytest.approx(today.cost, rel=1e-3)
        hours = {p.pump: p.hours_on for p in thr.per_scenario[0].run.pumps}
        assert hours["~@Pump-2"] == pytest.approx(24.0, abs=0.01)
