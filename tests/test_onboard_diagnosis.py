"""Model diagnosis: for each finding, a small INP that has the defect and one that has not.

The INPs are Net3 with one edit each (in tmp_path). Where a figure is reported (how many
junctions, which pump), it is checked against WNTR's own EPANET run of the same file.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from conftest import NET3_INP
from independent import wntr_day

from wdn_control.model.config import Feasibility
from wdn_control.model.network import describe, load_model
from wdn_control.model.tariff import PriceBlock, Tariff
from wdn_control.onboard.diagnosis import (
    FATAL,
    WARNING,
    diagnose,
    time_steps,
    today_infeasible,
)
from wdn_control.onboard.today import run_today
from wdn_control.simulation import feasibility

NET3 = NET3_INP.read_text()


def _write(tmp_path: Path, text: str, name: str = "net.inp") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _diagnose(path: Path, tariff: Tariff | None = None):
    wn = load_model(path)
    info = describe(wn, path)
    return diagnose(wn, info, run_today(info), tariff)


def _edit(pattern: str, new: str, text: str = NET3) -> str:
    out, n = re.subn(pattern, new, text, count=1, flags=re.M)
    assert n == 1, pattern
    return out


@pytest.fixture(scope="module")
def clean():
    """Net3 as shipped: none of the defects below."""
    return {f.code for f in _diagnose(NET3_INP)}


def _by(findings, code):
    return [f for f in findings if f.code == code]


def test_clean_net3_has_no_finding(clean):
    assert clean == set()


def test_zero_speed_pattern(tmp_path, clean):
    text = _edit(r"^ 10 +\tLake +\t10 +\tHEAD 1\t;", " 10\tLake\t10\tHEAD 1\tPATTERN ZERO\t;")
    text = _edit(r"^\[PATTERNS\]\n", "[PATTERNS]\nZERO\t0\t0\t0\n", text)
    f = _by(_diagnose(_write(tmp_path, text)), "zero_speed")
    assert len(f) == 1 and f[0].where == ("10",) and f[0].severity == WARNING
    assert "zero at every step" in f[0].what and f[0].todo
    assert "zero_speed" not in clean


def test_every_pump_at_zero_speed_is_fatal(tmp_path):
    text = _edit(r"^ 10 +\tLake +\t10 +\tHEAD 1\t;", " 10\tLake\t10\tHEAD 1\tPATTERN ZERO\t;")
    text = _edit(r"^ 335 +\t60 +\t61 +\tHEAD 2\t;", " 335\t60\t61\tHEAD 2\tPATTERN ZERO\t;", text)
    text = _edit(r"^\[PATTERNS\]\n", "[PATTERNS]\nZERO\t0\t0\t0\n", text)
    f = _by(_diagnose(_write(tmp_path, text)), "no_pumps")
    assert f and f[0].severity == FATAL


def test_pump_that_never_runs(tmp_path, clean):
    # without its 01:00 start, pump 10 (initially closed) stays off all day
    text = _edit(r"^Link 10 OPEN AT TIME 1\n", "")
    path = _write(tmp_path, text)
    f = _by(_diagnose(path), "never_runs")
    assert len(f) == 1 and f[0].where == ("10",)
    status = wntr_day(_day(path, tmp_path))["status"]  # WNTR's own run agrees
    assert (status["10"] == 0).all() and (status["335"] > 0).any()
    assert "never_runs" not in clean


def _day(path: Path, tmp_path: Path) -> Path:
    """The file set to 24 h, for WNTR's run."""
    return _write(tmp_path, _edit(r"^ Duration +\t.*$", " Duration\t24:00", path.read_text()), "day.inp")


def test_tank_starting_at_its_minimum(tmp_path, clean):
    text = _edit(r"^ 1 +\t131.9 +\t13.1 +\t\.1 ", " 1\t131.9\t.1\t.1 ")
    f = _by(_diagnose(_write(tmp_path, text)), "tank_at_minimum")
    assert len(f) == 1 and f[0].where == ("1",) and f[0].when == "00:00"
    assert "tank_at_minimum" not in clean


def test_snapshot_inp(tmp_path, clean):
    text = _edit(r"^ Duration +\t.*$", " Duration\t0:00")
    f = _by(_diagnose(_write(tmp_path, text)), "snapshot")
    assert len(f) == 1 and "24 h" in f[0].what
    assert "snapshot" not in clean


def test_negative_pressures_and_the_warning_they_raise(tmp_path, clean):
    # junctions 15 and 35 raised 300 ft: far above what the network can lift them to
    text = _edit(r"^ 15 +\t32 ", " 15\t332 ")
    text = _edit(r"^ 35 +\t12.5 ", " 35\t312.5 ", text)
    path = _write(tmp_path, text)
    found = _diagnose(path)
    neg = _by(found, "negative_pressure")
    assert len(neg) == 1
    p = wntr_day(_day(path, tmp_path))["p"]
    expect = sorted(j for j in p.columns if p[j].min() < 0)
    assert set(expect) == {"15", "35"}
    assert neg[0].what.startswith(f"{len(expect)} of ")
    assert set(neg[0].where) == set(expect) and neg[0].when
    warn = _by(found, "epanet_warning")
    assert warn and "warning 6" in warn[0].what and warn[0].when
    assert not {"negative_pressure", "epanet_warning"} & clean


def test_absurd_pipe_diameter(tmp_path, clean):
    text = _edit(r"^ 20 +\t3 +\t20 +\t99 +\t99 ", " 20\t3\t20\t99\t0.0001 ")
    f = _by(_diagnose(_write(tmp_path, text)), "pipe_diameter")
    assert len(f) == 1 and f[0].where == ("20",)
    assert "pipe_diameter" not in clean


def test_nodes_unconnected_to_any_source(tmp_path, clean):
    text = _edit(r"^\[RESERVOIRS\]\n", " X1\t10\t5\t1\t;\n X2\t10\t5\t1\t;\n\n[RESERVOIRS]\n")
    text = _edit(r"^\[PUMPS\]\n", " PX\tX1\tX2\t100\t12\t100\t0\tOpen\t;\n\n[PUMPS]\n", text)
    f = _by(_diagnose(_write(tmp_path, text)), "unconnected")
    assert len(f) == 1 and set(f[0].where) == {"X1", "X2"} and f[0].severity == FATAL
    assert "unconnected" not in clean


def test_pattern_step_and_pattern_length(tmp_path, clean):
    text = _edit(r"^ Pattern Timestep +\t1:00", " Pattern Timestep\t0:07")
    codes = {f.code for f in _diagnose(_write(tmp_path, text))}
    assert {"pattern_step", "pattern_length"} <= codes
    text = _edit(r"^ Pattern Timestep +\t1:00", " Pattern Timestep\t0:30")
    f = _by(_diagnose(_write(tmp_path, text)), "pattern_length")
    assert f and "12 h" in f[0].what  # Net3's 24-value patterns cover 12 h at 30 min
    assert not {"pattern_step", "pattern_length"} & clean


def test_tariff_that_the_pattern_step_cannot_carry_is_fatal():
    info = describe(load_model(NET3_INP), NET3_INP)
    from dataclasses import replace

    two_hours = replace(info, pattern_step_s=7200)
    t = Tariff((PriceBlock(0, 7 * 3600, 0.1), PriceBlock(7 * 3600, 86400, 0.2)))
    assert [f.code for f in time_steps(two_hours, t)] == ["tariff_step"]
    assert time_steps(info, t) == []


def test_unbalanced_stop_is_fatal(tmp_path, clean):
    text = _edit(r"^ Trials +\t40", " Trials\t2")
    text = _edit(r"^ Unbalanced +\tContinue 10", " Unbalanced\tStop", text)
    found = _diagnose(_write(tmp_path, text))
    f = _by(found, "run_failed")
    assert len(f) == 1 and f[0].severity == FATAL and f[0].when
    assert _by(found, "unbalanced_stop")
    assert not {"run_failed", "unbalanced_stop"} & clean


def test_today_infeasible_names_the_checks():
    info = describe(load_model(NET3_INP), NET3_INP)
    today = run_today(info)
    strict = Feasibility(service_pressure_m=1000.0, calibrate=False)
    lim = feasibility.service_limits(info.demand_junctions, strict)
    f = today_infeasible(feasibility.check(today.run, lim))
    assert len(f) == 1 and f[0].severity == FATAL and "min_pressure" not in f[0].what
    assert "below its floor 1000.00 m" in f[0].what
    ok = feasibility.calibrate(today.run, info.demand_junctions, Feasibility())
    assert today_infeasible(feasibility.check(today.run, ok)) == []


def test_today_run_traces_every_node_as_epanet_does(tmp_path):
    """The diagnosis reads pressures and levels that WNTR's run of the same day confirms."""
    info = describe(load_model(NET3_INP), NET3_INP)
    today = run_today(info)
    ref = wntr_day(NET3_INP)
    for j in ("15", "35", "101"):
        assert today.hourly(j)[:24] == pytest.approx(ref["p"][j].values[:24], abs=0.05)
    for t in ("1", "2", "3"):
        lv = ref["levels"][t]
        hourly = today.hourly(t)
        assert np.allclose(hourly[:24], lv.values[:24], atol=0.02)
