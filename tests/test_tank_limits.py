"""A threshold at a tank's own limit. A tank fills to its maximum level and never passes
it (EPANET closes its inlet), so a rule ``LEVEL > max`` could hold or not by rounding:
Net6's exported rules ran a pump whose OFF threshold was its tank's maximum for all
seven days, 0.45 % dearer than the evaluator's controls (which EPANET holds within a
second's flow of the level). The standalone rules hold at the full (or empty) tank."""

from __future__ import annotations

import pytest
from conftest import ROOT
from epanet_reference import parse_energy_report, run_file

from wdn_control.formats.rules import RULE_TOL, exact_premise
from wdn_control.model.site import load_site
from wdn_control.onboard.init import init_site
from wdn_control.ops.jobs import make_evaluator

NET1 = ROOT / "sample_networks" / "net1" / "Net1.inp"


def test_exact_premise_by_hand():
    # EPANET holds "x < v" while x <= v + 0.001 and "x > v" while x >= v - 0.001
    assert exact_premise(12.8, below=True) == pytest.approx(12.799)
    assert exact_premise(14.5, below=False) == pytest.approx(14.501)
    # at the tank's maximum (150 ft) the OFF rule holds from 149.999999 ft: at the full tank
    assert exact_premise(150.0, below=False, limit=150.0) - RULE_TOL == pytest.approx(150.0 - 1e-6, abs=1e-9)
    assert exact_premise(150.0004, below=False, limit=150.0) == pytest.approx(150.000999, abs=1e-9)
    # at its minimum (100 ft) the ON rule holds up to 100.000001 ft: at the empty tank
    assert exact_premise(100.0, below=True, limit=100.0) + RULE_TOL == pytest.approx(100.0 + 1e-6, abs=1e-9)
    # away from the limit the limit changes nothing
    assert exact_premise(149.9, below=False, limit=150.0) == pytest.approx(149.901)


@pytest.mark.parametrize("off_ft", [147.3, 146.3])
def test_off_at_the_tanks_maximum_stops_the_pump_in_epanet_as_scored(tmp_path, off_ft):
    """Net1 with tank 2's maximum at 147.3 ft (where EPANET's full tank reads a hair less,
    and a rule ``LEVEL > 147.301``, which holds from 147.3, never held: pump 9 ran all day), pump 9 on tank 2, day
    and night periods (the rules form): OFF above the maximum itself, and 1 ft below it.
    EPANET's run of the exported INP has pump 9 ON for the hours the evaluator scored, at
    the cost it scored."""
    text = NET1.read_text()
    row = " 2               \t850         \t120         \t100         \t150 "
    assert row in text
    inp = tmp_path / "net1_max.inp"
    inp.write_text(text.replace(row, " 2\t850\t120\t100\t147.3 ", 1))
    init_site(inp, tmp_path / "site.toml")
    site = load_site(tmp_path / "site.toml")
    with make_evaluator(site) as ev:
        names = ev.space.names
        x = ev.space.vector_of({n: (110 if n.endswith("on_below") else off_ft) * 0.3048 for n in names})
        assert x is not None and len(names) == 4  # day and night, ON and OFF
        day = ev.evaluate(x).per_scenario[0]
        text = ev.inp_text(x).text
    assert f"TANK 2 LEVEL > {147.300999 if off_ft == 147.3 else 146.301:.10g}\n" in text
    rep = parse_energy_report(run_file(text))
    scored = day.run.pumps[0].hours_on
    assert 6.0 < scored < 20.0 and rep.pump_hours["9"] == pytest.approx(scored, abs=0.05)
    assert rep.total_cost == pytest.approx(day.energy_cost, rel=1e-3)
