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
