"""INPs as EPANET 2.3 itself writes them ([LEAKAGE], BACKFLOW ALLOWED, a closed pump as
SPEED 0) and with a Latin-1 title: read, and priced exactly as the original file is by
the tool's evaluator and by EPANET's own energy report."""

from __future__ import annotations

import re

import pytest
from conftest import NET3_INP, ROOT
from epanet import toolkit as tk
from epanet_reference import epanet_energy_report

from wdn_control.model.network import describe, load_model
from wdn_control.model.site import load_site
from wdn_control.onboard.init import init_site
from wdn_control.ops.jobs import evaluate_job

NET1_INP = ROOT / "sample_networks" / "net1" / "Net1.inp"


def epanet_saved(src, out):
    """The INP as EPANET 2.3 saves it (its own writer: ENsaveinpfile)."""
    p = tk.createproject()
    tk.open(p, str(src), str(out.with_suffix(".rpt")), "")
    tk.saveinpfile(p, str(out))
    tk.close(p)
    return out


def test_epanet23_save_of_net3_reads_and_costs_what_the_original_costs(tmp_path):
    saved = epanet_saved(NET3_INP, tmp_path / "saved.inp")
    text = saved.read_text()
    assert "[LEAKAGE]" in text and "BACKFLOW ALLOWED" in text and "SPEED 0" in text
    info = describe(load_model(saved), saved)
    orig = describe(load_model(NET3_INP), NET3_INP)
    # pump 10 is closed at the start, as in the original: startable, not a pump of speed 0
    assert {p.id: p.initial_status for p in info.pumps} == {p.id: p.initial_status for p in orig.pumps}
    costs = []
    for name, inp in (("saved", saved), ("orig", NET3_INP)):
        init_site(inp, tmp_path / f"{name}.toml", sensors="junction")
        out = evaluate_job(load_site(tmp_path / f"{name}.toml"), export_inp=tmp_path / f"{name}_x.inp")
        # EPANET's own energy report of what was evaluated agrees with the evaluator
        assert epanet_energy_report(out.exported_inp).total_cost == pytest.approx(
            out.exported_inp_cost, rel=1e-3)
        costs.append((out.result.cost, out.result.energy_cost, out.exported_inp_cost))
    assert costs[0] == pytest.approx(costs[1], rel=1e-9)


def test_latin1_title_is_read_as_epanet_reads_it(tmp_path):
    inp = tmp_path / "latin1.inp"
    raw = NET3_INP.read_bytes().replace(b"[TITLE]\r\n", "[TITLE]\r\nAcquedotto di Città, zona Nord\r\n"
                                        .encode("latin-1"), 1)
    assert b"\xe0" in raw
    inp.write_bytes(raw)
    info = describe(load_model(inp), inp)
    assert [p.id for p in info.pumps] == ["10", "335"]


def test_a_seven_hour_pattern_step_gets_a_tariff_that_evaluates(tmp_path):
    """Net3 with a 7-h pattern step (24 h is no multiple of it): init writes a flat
    tariff, and evaluate prices it as EPANET's own energy report does."""
    text = NET3_INP.read_text()
    assert "Pattern Timestep   \t1:00" in text
    inp = tmp_path / "p7.inp"
    inp.write_text(text.replace("Pattern Timestep   \t1:00", "Pattern Timestep   \t7:00"))
    init_site(inp, tmp_path / "site.toml", sensors="junction")
    out = evaluate_job(load_site(tmp_path / "site.toml"), export_inp=tmp_path / "x.inp")
    assert out.result.completed
    assert epanet_energy_report(out.exported_inp).total_cost == pytest.approx(out.exported_inp_cost, rel=1e-3)


def test_times_are_read_as_epanet_reads_them(tmp_path):
    """Net1 with ``[TIMES]`` written as some tools save them: every step ``0:00`` and the
    start clock time in 24-hour form, ``12:00`` (noon). EPANET takes a zero step as its
    default (1 h for the hydraulic and report steps, the pattern step left at 1 h) and
    12:00 as noon; WNTR alone reads 1-s steps and midnight (every run of the tool would
    then be a run of one-second steps: D-Town, saved so, was killed for memory). The tool
    reads EPANET's values, and an evaluation of today's control takes EPANET's 1-h steps
    and costs what EPANET's own energy report of the file it ran says."""
    from wdn_control.model.inpcompat import read_network

    text = NET1_INP.read_text()
    for key in ("Hydraulic Timestep", "Quality Timestep", "Pattern Timestep", "Report Timestep"):
        text, n = re.subn(rf"^(\s*{key}\s+)\S+", r"\g<1>0:00", text, flags=re.MULTILINE)
        assert n == 1, key
    text, n = re.subn(r"^(\s*Start ClockTime\s+).*$", r"\g<1>12:00", text, flags=re.MULTILINE)
    assert n == 1
    inp = tmp_path / "zero_steps.inp"
    inp.write_text(text)
    p = tk.createproject()  # EPANET's own reading of the file: the reference
    tk.open(p, str(inp), str(tmp_path / "ref.rpt"), "")
    want = {k: tk.gettimeparam(p, getattr(tk, k))
            for k in ("HYDSTEP", "PATTERNSTEP", "REPORTSTEP", "STARTTIME")}
    tk.close(p)
    assert want == {"HYDSTEP": 3600, "PATTERNSTEP": 3600, "REPORTSTEP": 3600, "STARTTIME": 12 * 3600}
    t = read_network(inp).options.time
    assert (t.hydraulic_timestep, t.pattern_timestep, t.report_timestep, t.start_clocktime) == (
        3600, 3600, 3600, 12 * 3600)
    info = describe(load_model(inp), inp)
    assert (info.hydraulic_step_s, info.pattern_step_s) == (3600, 3600)
    init_site(inp, tmp_path / "site.toml")
    out = evaluate_job(load_site(tmp_path / "site.toml"), export_inp=tmp_path / "x.inp")
    assert out.result.completed
    assert epanet_energy_report(out.exported_inp).total_cost == pytest.approx(out.exported_inp_cost, rel=1e-3)
    x = open(out.exported_inp).read()
    assert re.search(r"HYDRAULIC TIMESTEP\s+0?1:00:00", x, flags=re.IGNORECASE), x[x.find("[TIMES]"):][:300]


@pytest.mark.parametrize("controls, rules, on_h", [
    # a rule's 12-hour times: WNTR alone refuses "2 PM" and takes 12:30 AM for 12:30
    ("", "RULE T9\nIF SYSTEM CLOCKTIME >= 12:30 AM\nAND SYSTEM CLOCKTIME < 2 PM\n"
         "THEN PUMP 9 STATUS IS CLOSED\nELSE PUMP 9 STATUS IS OPEN\n", ((14, 0.5),)),
    # a control's decimal 12-hour time: WNTR alone refuses "7.5 AM"
    (" LINK 9 CLOSED AT CLOCKTIME 7.5 AM\n LINK 9 OPEN AT CLOCKTIME 12 PM\n", "", ((12, 7.5),)),
], ids=["rule", "control"])
def test_clock_times_in_12_hour_form_are_read_as_epanet_reads_them(tmp_path, controls, rules, on_h):
    """Net1's pump 9 on a timer written with AM/PM clock times. EPANET's toolkit reads the
    times (the reference); the tool reads the same, takes the pump's timer from them, and
    today's control runs the pump the hours EPANET's own report of the file says."""
    from wdn_control.model.inpcompat import read_network
    from wdn_control.model.today import daily_timer

    text = NET1_INP.read_text().replace(" LINK 9 OPEN IF NODE 2 BELOW 110", controls.rstrip("\n"))
    text = text.replace(" LINK 9 CLOSED IF NODE 2 ABOVE 140", "").replace("[RULES]", "[RULES]\n" + rules)
    text = text.replace("[REPORT]", "[REPORT]\n Energy Yes")  # for EPANET's own energy report
    inp = tmp_path / "clock.inp"
    inp.write_text(text)
    p = tk.createproject()
    tk.open(p, str(inp), str(tmp_path / "ref.rpt"), "")
    if rules:
        want = sorted(tk.getpremise(p, 1, k)[6] for k in (1, 2))
    else:
        want = sorted(tk.getcontrol(p, k)[4] for k in (1, 2))
    tk.close(p)
    assert want == sorted(h * 3600 for h in on_h[0])
    wn = read_network(inp)
    conds = [getattr(c.condition, k) for _, c in wn.controls() for k in ("_condition_1", "_condition_2")] \
        if rules else [c.condition for _, c in wn.controls()]
    got = sorted(float(c._threshold) for c in conds)
    assert got == want
    assert daily_timer(wn, "9") == tuple((int(a * 3600), int(b * 3600)) for a, b in on_h)
    init_site(inp, tmp_path / "site.toml")
    out = evaluate_job(load_site(tmp_path / "site.toml"))
    (pump,) = [q for q in out.result.per_scenario[0].run.pumps if q.pump == "9"]
    ref = epanet_energy_report(inp).pump_hours["9"]
    on = sum((b - a) % 24 for a, b in on_h)
    assert ref == pytest.approx(on, abs=0.05) and pump.hours_on == pytest.approx(ref, abs=0.05)


def test_pressure_driven_options_before_units_are_read_as_epanet_reads_them(tmp_path):
    """Net1 with ``DEMAND MODEL PDA``, ``MINIMUM PRESSURE 0`` and ``REQUIRED PRESSURE 20``
    written at the top of ``[OPTIONS]``, before ``UNITS GPM``. EPANET converts options once
    the file is read (20 psi); WNTR alone fails on them. The tool reads EPANET's values,
    and today's control evaluates and costs what EPANET's own report of the file it ran says."""
    from wdn_control.model.inpcompat import read_network

    text = NET1_INP.read_text().replace(
        "[OPTIONS]", "[OPTIONS]\n DEMAND MODEL PDA\n MINIMUM PRESSURE 0\n REQUIRED PRESSURE 20", 1)
    inp = tmp_path / "pda.inp"
    inp.write_text(text)
    p = tk.createproject()
    tk.open(p, str(inp), str(tmp_path / "ref.rpt"), "")
    model, pmin, preq, pexp = tk.getdemandmodel(p)
    tk.close(p)
    assert (model, pmin, preq) == (tk.PDA, 0.0, 20.0)  # psi
    h = read_network(inp).options.hydraulic
    assert h.demand_model == "PDA"
    # EPANET's psi per foot of water, 0.4333
    assert (h.minimum_pressure, h.required_pressure) == pytest.approx((0.0, 20 / 0.4333 * 0.3048), rel=1e-4)
    init_site(inp, tmp_path / "site.toml")
    out = evaluate_job(load_site(tmp_path / "site.toml"), export_inp=tmp_path / "x.inp")
    assert out.result.completed
    assert epanet_energy_report(out.exported_inp).total_cost == pytest.approx(out.exported_inp_cost, rel=1e-3)
    assert re.search(r"DEMAND MODEL\s+PDA", open(out.exported_inp).read(), flags=re.IGNORECASE)


def _sub(pattern: str, repl: str, text: str) -> str:
    out, n = re.subn(pattern, repl, text, count=1, flags=re.MULTILINE | re.IGNORECASE)
    assert n == 1, pattern
    return out


_NO_9 = (r"^ LINK 9 OPEN IF NODE 2 BELOW 110.*$", r"^ LINK 9 CLOSED IF NODE 2 ABOVE 140.*$")


def _rules(text: str, rules: str) -> str:
    for pat in _NO_9:
        text = _sub(pat, "", text)
    return text.replace("[RULES]", "[RULES]\n" + rules, 1)


# Net1 written as utilities' models write it: each a feature of EPANET's INP format
VARIANTS = {
    "power_pump": lambda t: _sub(r"^ 9\s+9\s+10\s+HEAD 1.*$", " 9 9 10 POWER 75", t),
    "pump_speed_1.2": lambda t: _sub(r"^( 9\s+9\s+10\s+HEAD 1)", r"\1 SPEED 1.2", t),
    "pump_speed_pattern": lambda t: _sub(r"^( 9\s+9\s+10\s+HEAD 1)", r"\1 PATTERN SP", t).replace(
        "[PATTERNS]", "[PATTERNS]\n SP 1 1 1 1 1 1 0.9 0.9 0.9 0.9 1 1", 1),
    "pump_price_and_efficiency": lambda t: t.replace(
        "[ENERGY]", "[ENERGY]\n Pump 9 Price 0.12\n Pump 9 Pattern 1\n Pump 9 Efficiency E9", 1).replace(
        "[CURVES]", "[CURVES]\n E9 0 40\n E9 1000 70\n E9 2000 80\n E9 3000 60", 1),
    "tank_volume_curve": lambda t: _sub(r"^(\s*2\s+850\s+120\s+100\s+150\s+50.5\s+0)\s*", r"\1 VC ", t).replace(
        "[CURVES]", "[CURVES]\n VC 0 0\n VC 200 400000", 1),
    "tank_overflow": lambda t: _sub(r"^(\s*2\s+850\s+120\s+100\s+150\s+50.5\s+0)\s*", r"\1 * YES ", t),
    "pump_closed_at_start": lambda t: t.replace("[STATUS]", "[STATUS]\n 9 Closed", 1),
    "duration_in_days": lambda t: _sub(r"^(\s*Duration\s+)\S+", r"\g<1>1 DAYS", t),
    "step_in_minutes": lambda t: _sub(r"^(\s*Hydraulic Timestep\s+)\S+", r"\g<1>30 MIN", t),
    "start_6_pm": lambda t: _sub(r"^(\s*Start ClockTime\s+).*$", r"\g<1>6 PM", t),
    "pattern_start_6h": lambda t: _sub(r"^(\s*Pattern Start\s+)\S+", r"\g<1>6:00", t),
    "quality_age": lambda t: _sub(r"^(\s*Quality\s+)Chlorine mg/L", r"\g<1>Age", t),
    "unbalanced_continue": lambda t: _sub(r"^(\s*Unbalanced\s+).*$", r"\g<1>Continue 10", t),
    "pda_after_units": lambda t: _sub(r"^(\s*Units\s+GPM)", r"\1\n DEMAND MODEL PDA\n MINIMUM PRESSURE 0\n"
                                      r" REQUIRED PRESSURE 20", t),
    "pda_before_units": lambda t: t.replace("[OPTIONS]", "[OPTIONS]\n DEMAND MODEL PDA\n MINIMUM PRESSURE 0\n"
                                            " REQUIRED PRESSURE 20", 1),
    "lps_units": lambda t: _sub(r"^(\s*Units\s+)GPM", r"\g<1>LPS", t),
    "cmh_units": lambda t: _sub(r"^(\s*Units\s+)GPM", r"\g<1>CMH", t),
    "mgd_units": lambda t: _sub(r"^(\s*Units\s+)GPM", r"\g<1>MGD", t),
    "cfs_units": lambda t: _sub(r"^(\s*Units\s+)GPM", r"\g<1>CFS", t),
    "darcy_weisbach": lambda t: _sub(r"^(\s*Headloss\s+)H-W", r"\g<1>D-W", re.sub(
        r"^(\s*\d+\s+\d+\s+\d+\s+\S+\s+\S+\s+)100(\s)", r"\g<1>0.1\2", t, flags=re.MULTILINE)),
    "emitter": lambda t: t.replace("[EMITTERS]", "[EMITTERS]\n 23 0.5", 1),
    "demand_multiplier": lambda t: _sub(r"^(\s*Demand Multiplier\s+)\S+", r"\g<1>1.1", t),
    "utf8_bom": lambda t: "\ufeff" + t,
    "chezy_manning": lambda t: _sub(r"^(\s*Headloss\s+)H-W", r"\g<1>C-M", re.sub(
        r"^(\s*\d+\s+\d+\s+\d+\s+\S+\s+\S+\s+)100(\s)", r"\g<1>0.012\2", t, flags=re.MULTILINE)),
    "utf8_junction_id": lambda t: re.sub(r"(?m)(^|\s)22(?=\s)", r"\1Zür22", t),
    "check_valve_pipe": lambda t: _sub(r"^( 10\s+10\s+11\s+10530\s+18\s+100\s+0\s+)Open", r"\1CV", t),
    "reservoir_head_pattern": lambda t: _sub(r"^( 9\s+800)\s+", r"\1 RP ", t).replace(
        "[PATTERNS]", "[PATTERNS]\n RP 1 1 0.99 0.99 1 1", 1),
    "three_point_pump_curve": lambda t: _sub(r"^ 1\s+1500\s+250.*$", " 1 0 300\n 1 1500 250\n 1 3000 150", t),
    "timer_at_time_h_mm": lambda t: _sub(_NO_9[0], " LINK 9 OPEN AT TIME 6:30", _sub(
        _NO_9[1], " LINK 9 CLOSED AT TIME 18:00", t)),
    "rules_with_priority": lambda t: _rules(t, "RULE 1\nIF TANK 2 LEVEL BELOW 110\nTHEN PUMP 9 STATUS IS OPEN\n"
                                               "PRIORITY 2\n\nRULE 2\nIF TANK 2 LEVEL ABOVE 140\nTHEN PUMP 9 "
                                               "STATUS IS CLOSED\nPRIORITY 1\n"),
    "clock_rule_across_midnight": lambda t: _rules(t, "RULE 1\nIF SYSTEM CLOCKTIME >= 10 PM\nOR SYSTEM "
                                                      "CLOCKTIME < 6 AM\nTHEN PUMP 9 STATUS IS OPEN\n"
                                                      "ELSE PUMP 9 STATUS IS CLOSED\n"),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_inp_variants_onboard_and_cost_what_epanet_reports(tmp_path, name):
    """Net1 with one feature of the INP format changed: ``init`` reads it with today's
    control as a point of the space, today's control evaluates, and the INP the tool
    writes of that day costs what EPANET's own energy report of that file says."""
    inp = tmp_path / f"{name}.inp"
    inp.write_text(VARIANTS[name](NET1_INP.read_text().replace("\r\n", "\n")))
    res = init_site(inp, tmp_path / "site.toml")
    assert res.today_csv is not None
    out = evaluate_job(load_site(tmp_path / "site.toml"), export_inp=tmp_path / "x.inp")
    assert out.result.completed and out.result.feasible, out.result.reasons
    assert epanet_energy_report(out.exported_inp).total_cost == pytest.approx(out.exported_inp_cost, rel=1e-3)


def test_a_byte_order_mark_is_read_as_epanet_reads_it(tmp_path):
    """Net1 saved with a UTF-8 byte order mark (what Windows editors write): EPANET skips
    it, WNTR alone fails on ``[TITLE]``. The tool reads the file, and the INP it writes
    names the file it read, not a temporary copy."""
    import wntr

    from wdn_control.model.inpcompat import read_network

    inp = tmp_path / "bom.inp"
    inp.write_bytes(b"\xef\xbb\xbf" + NET1_INP.read_bytes())
    with pytest.raises(Exception, match="syntax error"):
        wntr.network.WaterNetworkModel(str(inp))
    p = tk.createproject()
    tk.open(p, str(inp), str(tmp_path / "ref.rpt"), "")
    n_nodes = tk.getcount(p, tk.NODECOUNT)
    tk.close(p)
    wn = read_network(inp)
    assert wn.num_nodes == n_nodes and wn.name == str(inp)
    wntr.network.write_inpfile(wn, str(tmp_path / "out.inp"))
    assert (tmp_path / "out.inp").read_text().splitlines()[0] == f"; Filename: {inp}"


@pytest.mark.parametrize("units, pressure, refused", [
    ("GPM", "PSI", False), ("LPS", "METERS", False), ("GPM", "KPA", True), ("LPS", "KPA", True),
    ("LPS", "BAR", True), ("CMH", "FEET", True), ("GPM", "METERS", True)])
def test_pressure_units_other_than_the_flow_units_own_are_refused_with_their_line(
        tmp_path, units, pressure, refused):
    """``[OPTIONS] PRESSURE``: EPANET reads pressures (and PRV settings, pressure
    controls) in that unit, while the tool reads and writes psi beside US flow units and
    metres beside SI ones. The flow units' own unit reads as before; any other is
    refused, naming the file, the line and the unit expected, with exit 2 and no
    traceback."""
    import forkcli
    from conftest import clear_error

    from wdn_control.errors import NetworkError

    text = _sub(r"^(\s*Units\s+)GPM", rf"\g<1>{units}\n PRESSURE {pressure}", NET1_INP.read_text())
    inp = tmp_path / "net.inp"
    inp.write_text(text)
    p = tk.createproject()
    tk.open(p, str(inp), str(tmp_path / "ref.rpt"), "")
    epanet_unit = int(tk.getoption(p, tk.PRESS_UNITS))
    tk.close(p)
    assert epanet_unit == {"PSI": tk.PSI, "METERS": tk.METERS, "KPA": tk.KPA, "BAR": tk.BAR,
                           "FEET": tk.FEET}[pressure]  # EPANET takes the line as written
    line = text.splitlines().index(f" PRESSURE {pressure}") + 1
    if not refused:
        assert load_model(inp).num_nodes == 11
        return
    with pytest.raises(NetworkError, match=rf"line {line}: PRESSURE {pressure} in \[OPTIONS\]"):
        load_model(inp)
    own = "PSI" if units == "GPM" else "METERS"
    r = forkcli.run(["info", str(inp)], capture_output=True, text=True)
    clear_error(r, str(inp), f"line {line}", f"expects PRESSURE {own}")
