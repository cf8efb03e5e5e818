"""The evaluator against EPANET 2.3's own energy report and WNTR's simulator.

For each threshold set the INP written by ``evaluate --export-inp`` is run as a file by
EPANET 2.3 (``ENrunproject``), and its *Total Cost* must equal the evaluator's cost
within 0.1 %; the feasibility verdict must match one computed from WNTR's
``EpanetSimulator`` results of the same file (floors calibrated from WNTR's run of the
current control).
"""

from __future__ import annotations

import numpy as np
import pytest
from epanet_reference import epanet_energy_report, without_write_time
from independent import wntr_day, wntr_feasible

from wdn_control.fileio import write_atomic
from wdn_control.ops.jobs import inp_cost

# Net3 order: 10/day/on, 10/night/on, 335/day/on, 335/night/on, then the four off_above.
NET3_CASES = [
    [8.4, 9.6, 4.1, 3.9, 9.9, 9.7, 7.2, 4.0],
    [6.0, 6.0, 4.5, 6.0, 8.0, 8.0, 5.5, 8.0],
    [6.0, 9.5, 3.0, 5.5, 8.0, 10.5, 4.0, 8.5],
    [6.0, 9.5, 4.0, 5.5, 8.0, 10.5, 5.0, 8.5],
    [6.0, 6.0, 4.0, 6.5, 8.0, 8.0, 6.0, 8.5],
    [9.0, 9.0, 5.0, 5.0, 9.6, 9.6, 5.6, 5.6],
]


def _check(site, ev, x, tmp_path, base_day):
    res = ev.evaluate(np.array(x), trace=True)
    inp = write_atomic(tmp_path / "cand.inp", ev.inp_text(np.array(x)).text)
    report = epanet_energy_report(inp)
    assert report.version.startswith("2.3")
    assert report.total_cost == pytest.approx(res.energy_cost, rel=1e-3)
    for p in res.per_scenario[0].run.pumps:  # the same switching: the same hours per pump
        assert report.pump_hours[p.pump] == pytest.approx(p.hours_on, abs=0.01), p.pump
    # the evaluator's own form opened on its own gives the in-memory cost
    assert inp_cost(site, ev.engine_text(np.array(x))) == pytest.approx(res.energy_cost, rel=1e-6)
    cand = wntr_day(inp)
    assert wntr_feasible(cand, base_day, site.cfg.feasibility) == res.feasible, res.reasons
    return res


@pytest.fixture(scope="module")
def demo_base_day(demo_site, demo_eval, tmp_path_factory):
    inp = write_atomic(tmp_path_factory.mktemp("b") / "base.inp", demo_eval.inp_text(None).text)
    return wntr_day(inp)


def test_baseline_matches_epanet_report(demo_site, demo_eval, tmp_path):
    base = demo_eval.baseline()
    inp = write_atomic(tmp_path / "base.inp", demo_eval.inp_text(None).text)
    report = epanet_energy_report(inp)
    assert report.total_cost == pytest.approx(base.energy_cost, rel=1e-3)
    for p in base.per_scenario[0].run.pumps:
        assert report.pump_cost[p.pump] == pytest.approx(p.cost, abs=0.006)
    assert base.feasible


@pytest.mark.parametrize("x", NET3_CASES)
def test_net3_cost_and_verdict(demo_site, demo_eval, demo_base_day, x, tmp_path):
    _check(demo_site, demo_eval, x, tmp_path, demo_base_day)


def test_net3_cases_cover_both_verdicts_and_a_mid_step_close(demo_eval):
    verdicts = [demo_eval.evaluate(np.array(x)).feasible for x in NET3_CASES]
    assert any(verdicts) and not all(verdicts)
    mid_step_close = False
    for x in NET3_CASES:
        tr = demo_eval.evaluate(np.array(x), trace=True).per_scenario[0].run.trace
        closes = tr.times_s[1:][(tr.pump_on[:-1] & ~tr.pump_on[1:]).any(axis=1)]
        mid_step_close |= bool((closes % 3600 != 0).any())
    assert mid_step_close, "no case has a rule closing a pump between hydraulic steps"


def test_demand_charge_against_epanet(demo_site, tmp_path):
    """Demand charge = charge per kW x peak summed pump power (EPANET's manual).

    EPANET 2.3.5's report multiplies the peak by the charge twice (measured: charges of
    1, 2 and 4 per kW give 1, 4 and 16 times the peak); the peak itself, read back from
    its report, equals ours, and its pump costs add up to our energy cost.
    """
    from dataclasses import replace

    from wdn_control.model.config import Period
    from wdn_control.model.site import Site
    from wdn_control.model.tariff import DAY_S
    from wdn_control.simulation.evaluator import Evaluator
    dc = 2.5
    # one whole-day period: the standalone INP is the evaluator's own controls, so the peak
    # is the same instant's (rules checked every 2 s would add 2-s overlaps)
    day = (Period("day", 0, DAY_S),)
    cfg = replace(demo_site.cfg, tariff=replace(demo_site.cfg.tariff, demand_charge=dc),
                  pumps=tuple(replace(p, periods=day) for p in demo_site.cfg.pumps))
    with Evaluator(cfg, demo_site.info) as ev:
        c = NET3_CASES[0]  # its day thresholds
        x = np.array([c[0], c[2], c[4], c[6]])
        assert without_write_time(ev.inp_text(x).text) == without_write_time(ev.engine_text(x).text)
        res = ev.evaluate(x)
        inp = write_atomic(tmp_path / "dc.inp", ev.inp_text(x).text)
        rep = epanet_energy_report(inp)
        run = res.per_scenario[0].run
        peak_kw = run.demand_cost / dc
        assert peak_kw > 0
        assert rep.demand_charge / dc**2 == pytest.approx(peak_kw, abs=0.01)
        assert rep.total_cost - rep.demand_charge == pytest.approx(run.energy_cost, abs=0.02)
        assert res.energy_cost == pytest.approx(run.energy_cost + dc * peak_kw)
        assert inp_cost(Site(cfg, demo_site.info), ev.inp_text(x)) == pytest.approx(res.energy_cost)


NET6_SEEDS = [5, 11, 23]


@pytest.fixture(scope="module")
def net6_base_day(net6_eval, tmp_path_factory):
    inp = write_atomic(tmp_path_factory.mktemp("b6") / "base.inp", net6_eval.inp_text(None).text)
    return wntr_day(inp)


@pytest.mark.slow
def test_net6_cost_and_verdict(net6_site, net6_eval, net6_base_day, tmp_path):
    """Three sets on the paper-scale network: the current control's thresholds region
    and two random ones (a mix of verdicts is checked)."""
    sp = net6_eval.space
    xs = [sp.repair(np.random.default_rng(s).uniform(sp.lower_bounds, sp.upper_bounds), True)
          for s in NET6_SEEDS]
    base = net6_eval.baseline()
    inp = write_atomic(tmp_path / "b.inp", net6_eval.inp_text(None).text)
    assert epanet_energy_report(inp).total_cost == pytest.approx(base.energy_cost, rel=1e-3)
    verdicts = []
    for x in xs:
        res = net6_eval.evaluate(x)
        if not res.completed:
            verdicts.append(None)
            continue
        verdicts.append(_check(net6_site, net6_eval, x, tmp_path, net6_base_day).feasible)
    assert sum(v is not None for v in verdicts) >= 2, verdicts
