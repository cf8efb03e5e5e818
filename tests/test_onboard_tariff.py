"""``init``'s tariff: the INP's own ``[ENERGY]`` prices where they are one daily tariff for
every pump, the example tariff otherwise.

Independent values: the blocks are worked out by hand from the price patterns, and the
cost of today's control under the imported tariff is EPANET's own energy report of the
same INP (its pump cost per day).
"""

from __future__ import annotations

import json
import os
import tomllib

import forkcli
import pytest
import wntr
from conftest import ROOT
from epanet_reference import epanet_energy_report

from wdn_control.model.network import describe
from wdn_control.model.tariff import PriceBlock
from wdn_control.onboard.init import init_site
from wdn_control.onboard.tariff import daily_blocks, inp_tariff

NET1 = ROOT / "sample_networks" / "net1" / "Net1.inp"
H = 3600


def test_a_flat_price_is_one_block():
    assert daily_blocks(0.2, (), 3600, 0) == (PriceBlock(0, 86400, 0.2),)
    assert daily_blocks(0.2, (0.5,), 7200, 0) == (PriceBlock(0, 86400, 0.1),)


def test_a_daily_pattern_becomes_clock_blocks():
    # 12 values at 2 h: 0.5 for 00-06 and 22-24, 1.2 in between
    m = (0.5, 0.5, 0.5, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 0.5)
    assert daily_blocks(0.25, m, 2 * H, 0) == (
        PriceBlock(0, 6 * H, 0.125), PriceBlock(6 * H, 22 * H, 0.3), PriceBlock(22 * H, 24 * H, 0.125))
    # the same pattern started at 06:00 (start clock time less pattern start): period 0
    # is 06:00-08:00, so the cheap periods are 06-12 and 04-06
    assert daily_blocks(0.25, m, 2 * H, 6 * H) == (
        PriceBlock(0, 4 * H, 0.3), PriceBlock(4 * H, 12 * H, 0.125), PriceBlock(12 * H, 24 * H, 0.3))


def test_a_pattern_shorter_or_longer_than_a_day():
    # 12 h long, repeated twice a day
    assert daily_blocks(1.0, (1, 2, 2, 1, 1, 1), 2 * H, 0) == (
        PriceBlock(0, 2 * H, 1.0), PriceBlock(2 * H, 6 * H, 2.0), PriceBlock(6 * H, 14 * H, 1.0),
        PriceBlock(14 * H, 18 * H, 2.0), PriceBlock(18 * H, 24 * H, 1.0))
    two_same_days = (1.0,) * 6 + (2.0,) * 6
    assert daily_blocks(1.0, two_same_days * 2, 2 * H, 0) == daily_blocks(1.0, two_same_days, 2 * H, 0)
    # a week whose days differ is not one day's tariff; nor a 5-h pattern
    assert daily_blocks(1.0, two_same_days + (3.0,) * 12, 2 * H, 0) is None
    assert daily_blocks(1.0, (1, 2, 3, 4, 5), H, 0) is None


def _priced(tmp_path, price="0.25", charge="1.5", pump_line=""):
    text = NET1.read_text()
    for old in (" Global Price       \t0.0\n", " Demand Charge      \t0.0\n", "[PATTERNS]\n", "[REPORT]\n"):
        assert old in text
    text = text.replace(" Global Price       \t0.0\n",
                        f" Global Price       \t{price}\n Global Pattern     \tPRICE\n{pump_line}")
    text = text.replace(" Demand Charge      \t0.0\n", f" Demand Charge      \t{charge}\n")
    text = text.replace("[PATTERNS]\n", "[PATTERNS]\n PRICE \t0.5\t0.5\t0.5\t1.2\t1.2\t1.2\n"
                        " PRICE \t1.2\t1.2\t1.2\t1.2\t1.2\t0.5\n", 1)
    inp = tmp_path / "net1_priced.inp"
    inp.write_text(text.replace("[REPORT]\n", "[REPORT]\n Energy Yes\n"))
    return inp


def test_init_takes_the_inps_prices_and_costs_today_as_epanet_does(tmp_path):
    inp = _priced(tmp_path)
    res = init_site(inp, tmp_path / "site.toml")
    cfg = tomllib.loads(res.toml)
    assert cfg["tariff"]["blocks"] == [
        {"start": "00:00", "end": "06:00", "price": 0.125},
        {"start": "06:00", "end": "22:00", "price": 0.3},
        {"start": "22:00", "end": "24:00", "price": 0.125}]
    assert cfg["tariff"]["demand_charge"] == 1.5
    assert "the INP's own [ENERGY] prices" in res.toml
    # today's control over the INP's own 24 h: the pump's cost is EPANET's
    (tmp_path / "site.toml").write_text(res.toml.replace("\ndays = 7", "\ndays = 1"))
    r = forkcli.run(["evaluate", "--config", str(tmp_path / "site.toml"), "--json"],
                    capture_output=True, text=True, timeout=300, env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0, r.stderr
    (pump,) = json.loads(r.stdout)["per_scenario"][0]["pumps"]
    rep = epanet_energy_report(inp)
    assert pump["cost"] == pytest.approx(rep.pump_cost["9"], abs=0.006)


def test_no_price_or_prices_per_pump_keep_the_example(tmp_path):
    wn = wntr.network.WaterNetworkModel(str(NET1))
    tariff, why = inp_tariff(wn, describe(wn, NET1))
    assert tariff is None and "prices no energy" in why
    res = init_site(NET1, tmp_path / "net1.toml")
    assert "an EXAMPLE time-of-use tariff" in res.toml
    # a second pump priced on its own: one tariff a site cannot hold both
    inp = _priced(tmp_path, pump_line=" Pump 9B Price 0.4\n")
    text = inp.read_text().replace(" 9               \t9               \t10              \tHEAD 1\t;\n",
                                   " 9               \t9               \t10              \tHEAD 1\t;\n"
                                   " 9B              \t9               \t10              \tHEAD 1\t;\n")
    inp.write_text(text)
    wn = wntr.network.WaterNetworkModel(str(inp))
    assert wn.get_link("9B").energy_price is not None
    tariff, why = inp_tariff(wn, describe(wn, inp))
    assert tariff is None and "prices its pumps differently" in why
