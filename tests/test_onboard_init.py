"""``init`` -> ``evaluate`` -> ``optimize`` on networks from WNTR's library and test
networks, and what ``init`` chooses, checked against the INP text and WNTR's own runs.

The end-to-end runs use ``--sensors junction`` (the junction beside the tank a pump's
control reads), which every site config accepts; ``auto`` picks the tank itself.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import tomllib
from pathlib import Path

import forkcli
import numpy as np
import pytest
import wntr
from conftest import NET3_INP, ROOT
from epanet_reference import epanet_energy_report
from independent import wntr_day

from wdn_control.errors import InputError
from wdn_control.model.network import control_actions
from wdn_control.onboard.init import init_site, propose

NET1 = ROOT / "sample_networks" / "net1" / "Net1.inp"
CC1 = ROOT / "sample_networks" / "conditional_controls_1" / "conditional_controls_1.inp"
HISTORY = ROOT / "sample_networks" / "net3" / "history.csv"
WNTR_TESTS = Path(wntr.__file__).parent / "tests" / "networks_for_testing"


def _cli(*args, timeout=300, columns=200):
    env = {**os.environ, "COLUMNS": str(columns)}
    return forkcli.run([*args], capture_output=True,
                          text=True, timeout=timeout, env=env)


@pytest.mark.slow
@pytest.mark.parametrize("inp", [NET1, NET3_INP, CC1], ids=["Net1", "Net3", "conditional_controls_1"])
def test_init_evaluate_optimize(inp, tmp_path):
    cfg = tmp_path / "site" / "site.toml"
    r = _cli("init", str(inp), "--out", str(cfg), "--sensors", "junction")
    assert r.returncode == 0, r.stderr
    assert f"wrote {cfg}" in r.stdout and cfg.is_file()
    # evaluate runs it without edits; today's control is feasible under init's limits
    exported = tmp_path / "today.inp"
    r = _cli("evaluate", "--config", str(cfg), "--json", "--export-inp", str(exported))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["feasible"] is True, d["per_scenario"][0]["violations"]
    # the cost under init's example tariff is what EPANET's own energy report says
    # (its report prints 2 decimals)
    assert epanet_energy_report(exported).total_cost == pytest.approx(d["exported_inp_cost"], rel=1e-3, abs=0.005)
    out = tmp_path / "run"
    r = _cli("optimize", "--config", str(cfg), "--budget", "5", "--out", str(out))
    assert r.returncode == 0, r.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["evaluations"] == 15
    assert run["baseline"]["feasible"] is True
    assert run["baseline"]["cost"] == pytest.approx(d["cost"], rel=1e-9)
    if run["best"] is not None:
        assert run["best"]["feasible"] is True
        # rules are exported only when they beat today's control (the gate, 7 days included)
        assert (out / "rules.txt").is_file() == bool(run["improved"])


def _reads(inp: Path, pump: str) -> set[str]:
    """Nodes today's controls on ``pump`` read, from WNTR's parse of the INP."""
    wn = wntr.network.WaterNetworkModel(str(inp))
    out = set()
    for _, c in wn.controls():
        if any(a.target()[0].name == pump for a in control_actions(c)):
            out |= {o.name for o in c._condition.requires()}
    return out


def test_auto_picks_the_tank_todays_control_reads():
    p = propose(NET1)
    (pl,) = p.pumps
    assert _reads(NET1, "9") == {"2"}  # LINK 9 OPEN IF NODE 2 BELOW 110
    assert pl.controlled and pl.sensor == "2" and pl.sensor_kind == "tank"
    # a tank's grids span its operating range: Net1 tank 2 is 100-150 ft above its bottom
    assert pl.grids.lower.min_m == pytest.approx(100 * 0.3048, abs=0.1)
    assert pl.grids.upper.max_m == pytest.approx(150 * 0.3048, abs=0.1)
    assert "today's control reads tank 2" in pl.why
    # today's thresholds on it, as the INP writes them: BELOW 110 ft, ABOVE 140 ft
    assert pl.today_m == pytest.approx((110 * 0.3048, 140 * 0.3048), abs=1e-4)


@pytest.mark.slow
def test_todays_control_as_a_thresholds_csv(tmp_path):
    cfg = tmp_path / "site.toml"
    res = init_site(NET1, cfg, sensors="junction")
    assert res.today_csv == tmp_path / "site_today.csv"
    r = _cli("evaluate", "--config", str(cfg), "--thresholds", str(res.today_csv), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["label"] == "given thresholds"
    # Net3's pump 10 runs by the clock: no thresholds today, so no CSV
    assert init_site(NET3_INP, tmp_path / "n3.toml", sensors="junction").today_csv is None


def test_junction_sensor_beside_the_tank_and_its_grids_cover_today():
    p = propose(NET3_INP, "junction")
    pl = {x.pump: x for x in p.pumps}["335"]
    wn = wntr.network.WaterNetworkModel(str(NET3_INP))
    beside = {wn.get_link(k).start_node_name for k in wn.get_links_for_node("1")} | \
             {wn.get_link(k).end_node_name for k in wn.get_links_for_node("1")}
    assert _reads(NET3_INP, "335") == {"1"} and pl.sensor in beside and pl.sensor_kind == "junction"
    assert pl.fills == "1" and pl.bypass == ("330",)  # pipe 330 follows the same tank today
    with tempfile.TemporaryDirectory() as tmp:
        wn.options.time.duration = 86400
        res = wntr.sim.EpanetSimulator(wn).run_sim(file_prefix=str(Path(tmp) / "x"))
    s = res.node["pressure"][pl.sensor]
    lo, hi = float(s.min()), float(s.max())
    assert pl.grids.lower.min_m <= lo and pl.grids.upper.max_m >= hi
    assert pl.grids.lower.min_m < pl.grids.upper.max_m


def test_the_tank_a_pump_fills_is_found_hydraulically():
    """Net3's pump 10 is switched by the clock: its tank is the one that misses it most."""
    p = propose(NET3_INP)
    pl = {x.pump: x for x in p.pumps}["10"]
    wn = wntr.network.WaterNetworkModel(str(NET3_INP))
    with tempfile.TemporaryDirectory() as tmp:
        base = wntr_day(NET3_INP)
        for name, c in list(wn.controls()):
            if any(a.target()[0].name == "10" for a in control_actions(c)):
                wn.remove_control(name)
        wn.get_link("10").initial_status = wntr.network.LinkStatus.Closed
        wn.options.time.duration = 86400
        off = Path(tmp) / "off.inp"
        wntr.network.write_inpfile(wn, str(off), units="GPM")
        without = wntr_day(off)
    diff = {t: float(np.abs(base["levels"][t].values - without["levels"][t].values).max())
            for t in ("1", "2", "3")}
    assert pl.sensor == max(diff, key=diff.get) and pl.sensor_kind == "tank"
    assert "fills tank" in pl.why


def test_pumps_without_a_control_are_commented_out(tmp_path):
    # Net3 without the tank-1 controls of pump 335 and pipe 330: 335 runs all day unswitched
    text = "".join(ln for ln in NET3_INP.read_text().splitlines(keepends=True)
                   if not ln.startswith(("Link 335 ", "Link 330 ")))
    inp = tmp_path / "net.inp"
    inp.write_text(text)
    res = init_site(inp, tmp_path / "site.toml", sensors="junction")
    cfg = tomllib.loads(res.toml)
    assert [p["id"] for p in cfg["pumps"]] == ["10"]
    assert '# id = "335"' in res.toml and "Uncomment" in res.toml
    # uncommented, it is a valid pump table
    block = res.toml.split('# id = "335"')[1].split("\n\n")[0]
    plain = "[[pumps]]\nid = \"335\"" + "\n".join(x[2:] for x in block.splitlines())
    assert tomllib.loads(plain)["pumps"][0]["lower"]["step"] > 0


def test_a_network_with_no_control_starts_from_today(tmp_path):
    """Net1 with its [CONTROLS] emptied (``sample_networks/make_cases.py``): pump 9 runs all day and no control switches any
    pump. init still offers it with today's control as thresholds (ON all day, OFF above
    the tank's top), so the first night starts from a known feasible point; run as those
    thresholds it costs and runs what today's control does, and the INP exported for them
    costs in EPANET's own energy report what the tool says."""
    inp = tmp_path / "Net1_no_controls.inp"
    shutil.copy(ROOT / "sample_networks" / "net1_no_controls" / inp.name, inp)
    assert not list(wntr.network.WaterNetworkModel(str(inp)).controls())
    res = init_site(inp, tmp_path / "site.toml")
    assert res.today_csv is not None and res.today_csv.is_file()
    cfg = str(tmp_path / "site.toml")
    base = json.loads(_cli("evaluate", "--config", cfg, "--json").stdout)
    exported = tmp_path / "today_thresholds.inp"
    r = _cli("evaluate", "--config", cfg, "--thresholds", str(res.today_csv), "--json",
             "--export-inp", str(exported))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["feasible"] is True and d["cost"] == pytest.approx(base["cost"], rel=1e-6)
    hours = [(p["pump"], p["hours_on"]) for p in d["per_scenario"][0]["pumps"]]
    assert hours == [(p["pump"], p["hours_on"]) for p in base["per_scenario"][0]["pumps"]]
    assert epanet_energy_report(exported).total_cost == pytest.approx(d["exported_inp_cost"],
                                                                      rel=1e-3, abs=0.005)


@pytest.mark.slow
def test_ids_are_escaped_in_the_toml_and_printed_as_text(tmp_path):
    pid = 'P"\\[bold]9[/bold]'
    text = NET1.read_text().replace(" 9               \t9               \t10", f" {pid}\t9\t10")
    text = text.replace("LINK 9 ", f"LINK {pid} ")
    inp = tmp_path / "n.inp"
    inp.write_text(text)
    cfg = tmp_path / "site.toml"
    r = _cli("init", str(inp), "--out", str(cfg), "--sensors", "junction")
    assert r.returncode == 0, r.stderr
    assert tomllib.loads(cfg.read_text())["pumps"][0]["id"] == pid
    assert pid in r.stdout  # shown as text, not read as rich markup
    r = _cli("evaluate", "--config", str(cfg), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["feasible"] is True


@pytest.mark.slow
def test_history_gives_a_demand_table(tmp_path):
    cfg = tmp_path / "site.toml"
    res = init_site(NET3_INP, cfg, HISTORY, sensors="junction")
    d = tomllib.loads(cfg.read_text())["demand"]
    assert d["timestamp"] == "timestamp"
    assert d["columns"][0]["column"] == "residential_gpm"
    wn = wntr.network.WaterNetworkModel(str(NET3_INP))
    used = {x.pattern_name for j in wn.junction_name_list
            for x in wn.get_node(j).demand_timeseries_list if x.base_value > 0}
    assert set(d["columns"][0]["patterns"]) == used
    assert any(c.subject == "[demand]" for c in res.proposal.choices)
    r = _cli("scenarios", "--config", str(cfg))
    assert r.returncode == 0, r.stderr
    assert "weights sum to 1.000000" in r.stdout


@pytest.mark.slow
def test_init_never_replaces_an_existing_config(tmp_path):
    cfg = tmp_path / "site.toml"
    cfg.write_text("# the operator's edits\n")
    r = _cli("init", str(NET1), "--out", str(cfg))
    assert r.returncode == 2 and "exists" in r.stderr
    assert cfg.read_text() == "# the operator's edits\n"
    assert init_site(NET1, cfg, force=True).path == cfg and "[[pumps]]" in cfg.read_text()


@pytest.mark.slow
def test_history_without_a_flow_column_is_a_clear_error(tmp_path):
    bad = tmp_path / "h.csv"
    bad.write_text("when,pressure_psi,label\n2026-01-01 00:00,50,a\n")
    with pytest.raises(InputError, match="no flow column"):
        init_site(NET3_INP, tmp_path / "site.toml", bad)
    r = _cli("init", str(NET3_INP), "--out", str(tmp_path / "s.toml"), "--history", str(bad))
    assert r.returncode == 2 and "no flow column" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_check_exit_codes(tmp_path):
    r = _cli("check", str(NET3_INP))
    assert r.returncode == 0, r.stdout + r.stderr
    r = _cli("check", str(WNTR_TESTS / "Anytown.inp"))  # every pump at zero speed
    assert r.returncode == 2
    assert "FATAL" in r.stdout and "zero_speed" in r.stdout and "pipe_diameter" in r.stdout
    r = _cli("check", "--config", str(ROOT / "deployments" / "demo" / "site.toml"))
    assert r.returncode == 0, r.stdout + r.stderr
    r = _cli("check")
    assert r.returncode == 2 and "either" in r.stderr
    # a site whose own limits today's control fails (plain 200 m floor): exit 2, per scenario
    from conftest import site_text

    cfg = tmp_path / "site.toml"
    cfg.write_text(site_text(("service_pressure_m = 20.0", "service_pressure_m = 200.0"),
                             ("calibrate = true", "calibrate = false")))
    r = _cli("check", "--config", str(cfg))
    assert r.returncode == 2
    assert r.stdout.count("today_infeasible") == 7 and "on scenario" in r.stdout


@pytest.mark.slow
def test_info_fits_80_columns_and_has_json():
    r = _cli("info", str(NET3_INP), columns=80)
    assert r.returncode == 0, r.stderr
    assert max(len(x) for x in r.stdout.splitlines()) <= 80
    for text in ("Pumps", "Tanks", "335", "fills tank", "diagnosis"):
        assert text in r.stdout
    r = _cli("info", str(NET3_INP), "--json")
    d = json.loads(r.stdout)
    assert {p["pump"] for p in d["plan"]} == {"10", "335"}
    assert d["diagnosis"]["ok"] is True


def test_a_station_is_controlled_whole(tmp_path):
    """Two pumps switched by the same tank with staggered levels (335: 17.1 / 19.1 ft, 10:
    16.1 / 18.1 ft): each that runs today learns thresholds, 10 as the lag of 335; a pump
    that never runs today (WNTR's run) is a standby pump and keeps today's control."""
    text = "".join(ln for ln in NET3_INP.read_text().splitlines(keepends=True)
                   if not ln.startswith("Link 10 "))
    text = text.replace("Link 335 OPEN IF Node 1 BELOW 17.1",
                        "Link 335 OPEN IF Node 1 BELOW 17.1\nLink 10 OPEN IF Node 1 BELOW 16.1\n"
                        "Link 10 CLOSED IF Node 1 ABOVE 18.1")
    inp = tmp_path / "net.inp"
    inp.write_text(text)
    p = propose(inp, "junction")
    status = wntr_day(inp)["status"]  # WNTR's run: hours ON of each pump (hourly steps)
    plans = {x.pump: x for x in p.pumps}
    assert plans["335"].controlled and plans["335"].lag_of is None
    assert (status["10"] > 0).any()  # the lag runs today (4 h of WNTR's hourly steps)
    assert plans["10"].controlled and plans["10"].lag_of == "335"
    # the same station where the lag never starts (its ON level below anything reached)
    inp.write_text(text.replace("Link 10 OPEN IF Node 1 BELOW 16.1", "Link 10 OPEN IF Node 1 BELOW 1.1"))
    assert not (wntr_day(inp)["status"]["10"] > 0).any()
    plans = {x.pump: x for x in propose(inp, "junction").pumps}
    assert plans["335"].controlled and not plans["10"].controlled and "standby" in plans["10"].why


@pytest.mark.slow
def test_the_commented_nightly_table_works_once_uncommented(tmp_path):
    """init writes [nightly] commented out; with the '# ' removed the site loads, the job's
    paths sit beside the site file, and `runs` answers (no night yet) instead of failing on
    a missing table."""
    cfg = tmp_path / "site.toml"
    init_site(NET1, cfg, sensors="junction")
    text = cfg.read_text()
    assert "# [nightly]" in text and "\n[nightly]" not in text
    block = text.split("# [nightly]", 1)[1].split("\n\n", 1)[0]
    on = text.replace("# [nightly]" + block, "[nightly]" + block.replace("\n# ", "\n"))
    cfg.write_text(on)
    from wdn_control.model.site import load_site
    n = load_site(cfg).cfg.nightly
    assert n is not None and n.store == (tmp_path / "runs" / "store.sqlite").resolve()
    assert n.budget == 60 and n.schedule == "0 2 * * *"
    r = _cli("runs", "--config", str(cfg))
    assert "missing table" not in r.stdout + r.stderr and "Traceback" not in r.stderr


def test_init_history_reads_a_semicolon_file_as_the_demand_reader_does(tmp_path):
    """A ;-separated history with decimal commas (a European historian's export): init
    finds its timestamp and flow column, and the [demand] table it writes reads it."""
    import pandas as pd

    src = Path(__file__).parent / "corpus" / "histories" / "five_days.csv"
    hist = tmp_path / "semi.csv"
    pd.read_csv(src).to_csv(hist, sep=";", index=False, decimal=",")
    cfg = tmp_path / "site.toml"
    init_site(NET1, cfg, history=hist, sensors="junction")
    d = tomllib.loads(cfg.read_text())["demand"]
    assert d["timestamp"] == "timestamp"
    assert [c["column"] for c in d["columns"]] == ["residential_gpm"]
    from wdn_control.model.site import load_site
    from wdn_control.ops.jobs import site_profiles
    prof, _ = site_profiles(load_site(cfg))
    assert len(prof.dates) == 5 and "';'" in prof.report.format


def test_periods_follow_the_tariffs_price_changes(tmp_path):
    """By hand: cheap 00:00-07:00 and 23:00-24:00 gives night 23:00-07:00 and day
    07:00-23:00; cheap until 12:00, night 00:00-12:00; a flat tariff, one whole-day
    period. init writes the periods of the tariff it writes."""
    from wdn_control.model.tariff import DAY_S, PriceBlock, Tariff, price_periods

    h = 3600
    tou = Tariff((PriceBlock(0, 7 * h, 0.10), PriceBlock(7 * h, 19 * h, 0.22),
                  PriceBlock(19 * h, 23 * h, 0.16), PriceBlock(23 * h, DAY_S, 0.10)))
    assert price_periods(tou) == (("day", 7 * h, 23 * h), ("night", 23 * h, 7 * h))
    half = Tariff((PriceBlock(0, 12 * h, 0.1), PriceBlock(12 * h, DAY_S, 0.2)))
    assert price_periods(half) == (("day", 12 * h, 0), ("night", 0, 12 * h))
    assert price_periods(Tariff((PriceBlock(0, DAY_S, 0.15),))) == (("all", 0, DAY_S),)
    cfg = tmp_path / "site.toml"
    init_site(NET1, cfg, sensors="junction")
    d = tomllib.loads(cfg.read_text())
    blocks = [(b["start"], b["end"], b["price"]) for b in d["tariff"]["blocks"]]
    cheap = min(p for _, _, p in blocks)
    night = next(p for p in d["pumps"][0]["periods"] if p["name"] == "night")
    assert (night["start"], night["end"]) == (next(s for s, _, p in blocks if p == cheap and s != "00:00"),
                                             next(e for s, e, p in blocks if p == cheap and s == "00:00"))
