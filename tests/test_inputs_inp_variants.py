"""INPs as EPANET 2.3 itself writes them ([LEAKAGE], BACKFLOW ALLOWED, a closed pump as
SPEED 0) and with a Latin-1 title: read, and priced exactly as the original file is by
the tool's evaluator and by EPANET's own energy report."""

from __future__ import annotations

import pytest
from conftest import NET3_INP
from epanet import toolkit as tk
from epanet_reference import epanet_energy_report

from wdn_control.model.network import describe, load_model
from wdn_control.model.site import load_site
from wdn_control.onboard.init import init_site
from wdn_control.ops.jobs import evaluate_job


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
