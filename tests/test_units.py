"""US-unit networks are first-class: the same thresholds in metres behave the same on
Net3 (GPM/feet/psi) and on an SI copy of it (LPS/metres)."""

from __future__ import annotations

import numpy as np
import pytest
import wntr
from conftest import NET3_INP, site_text

from wdn_control.model.site import load_site
from wdn_control.model.units import from_metres, to_metres
from wdn_control.simulation.evaluator import Evaluator

CASES = [[8.4, 9.6, 4.1, 3.9, 9.9, 9.7, 7.2, 4.0], [6.0, 9.5, 4.0, 5.5, 8.0, 10.5, 5.0, 8.5]]


@pytest.fixture(scope="module")
def si_site(tmp_path_factory):
    d = tmp_path_factory.mktemp("si")
    wn = wntr.network.WaterNetworkModel(str(NET3_INP))
    wntr.network.write_inpfile(wn, str(d / "Net3_si.inp"), units="LPS")
    (d / "site.toml").write_text(site_text((str(NET3_INP), str(d / "Net3_si.inp"))))
    return load_site(d / "site.toml")


def test_si_copy_is_si(si_site, demo_site):
    assert si_site.info.flow_units == "LPS" and not si_site.info.us_units
    assert demo_site.info.flow_units == "GPM" and demo_site.info.us_units


@pytest.mark.parametrize("x", CASES)
def test_same_thresholds_same_behaviour(si_site, demo_eval, x):
    with Evaluator(si_site.cfg, si_site.info) as si:
        a = demo_eval.evaluate(np.array(x), trace=True)
        b = si.evaluate(np.array(x), trace=True)
        assert a.feasible == b.feasible
        assert a.cost == pytest.approx(b.cost, rel=2e-3)
        ta, tb = a.per_scenario[0].run.trace, b.per_scenario[0].run.trace
        # pumps switch at the same times
        sw_a = ta.times_s[1:][(ta.pump_on[1:] != ta.pump_on[:-1]).any(axis=1)]
        sw_b = tb.times_s[1:][(tb.pump_on[1:] != tb.pump_on[:-1]).any(axis=1)]
        np.testing.assert_array_equal(sw_a, sw_b)
        for sa, sb in zip(a.per_scenario[0].run.tanks, b.per_scenario[0].run.tanks):
            assert sa.end_m == pytest.approx(sb.end_m, abs=0.01)
        # thresholds are written in each file's own pressure unit: the evaluator's
        # controls as they are, the standalone rules less EPANET's 0.001 tolerance
        us, si_ = demo_eval.engine_text(np.array(x)).text, si.engine_text(np.array(x)).text
        assert f"BELOW {from_metres(x[0], 'psi'):.6g}" in us
        assert f"BELOW {x[0]:.6g}" in si_
        assert f"PRESSURE < {from_metres(x[0], 'psi') - 0.001:.6g}" in demo_eval.inp_text(np.array(x)).text
        assert f"PRESSURE < {x[0] - 0.001:.6g}" in si.inp_text(np.array(x)).text


def test_pressure_units_round_trip():
    assert to_metres(from_metres(31.5, "psi"), "psi") == pytest.approx(31.5)
    assert to_metres(1.0, "bar") == pytest.approx(10.1971621, rel=1e-7)
    # WNTR's own factor, which is EPANET's (0.4333 psi per foot of water)
    assert to_metres(100.0, "psi") == pytest.approx(100 * 0.3048 / 0.4333, rel=1e-9)


def test_inp_unit_factors_are_wntrs_to_the_last_bit():
    """The INP unit factors held in ``model/units`` (so that a config or a simulator does
    not import WNTR) against WNTR's own ``to_si``/``from_si``, every flow unit."""
    from wntr.epanet.util import FlowUnits, HydParam, from_si, to_si

    from wdn_control.model.units import inp_units

    for fu in FlowUnits:
        u = inp_units(fu.name)
        got = (u.pressure_m, u.length_m, u.flow_m3s, u.volume_m3)
        want = tuple(float(to_si(fu, 1.0, p)) for p in
                     (HydParam.Pressure, HydParam.Length, HydParam.Flow, HydParam.Volume))
        assert got == want, fu
        assert 1.0 / u.pressure_m == float(from_si(fu, 1.0, HydParam.Pressure)), fu
        assert 1.0 / u.length_m == float(from_si(fu, 1.0, HydParam.Length)), fu
    assert to_metres(1.0, "psi") == float(to_si(FlowUnits.GPM, 1.0, HydParam.Pressure))
    with pytest.raises(ValueError, match="unknown flow unit 'XYZ'"):
        inp_units("XYZ")
