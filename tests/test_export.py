"""Exports do in EPANET exactly what the optimizer evaluated.

Independent path: EPANET 2.3 runs ``rules.inp`` as a file (``ENrunproject``); its energy
report gives the cost and its status log gives every pump switch with its time.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace

import forkcli
import numpy as np
import pandas as pd
import pytest
from conftest import shared_folder
from epanet_reference import epanet_energy_report, epanet_status_log, without_write_time

from wdn_control.export.files import write_exports
from wdn_control.export.scada import COLUMNS
from wdn_control.fileio import write_atomic
from wdn_control.formats.thresholds_csv import read_thresholds_csv
from wdn_control.model.config import Grid, Period
from wdn_control.model.site import Site
from wdn_control.model.units import to_metres
from wdn_control.ops.jobs import optimize_folder, plan_of
from wdn_control.records.run import RunRecord
from wdn_control.simulation.evaluator import Evaluator


def switches_from_trace(tr, pump):
    i = tr.pump_ids.index(pump)
    on = tr.pump_on[:, i]
    ch = np.flatnonzero(on[1:] != on[:-1]) + 1
    return [(int(tr.times_s[k]), "open" if on[k] else "closed") for k in ch]


def switches_from_epanet(log, pump):
    return [(c.time_s, c.new) for c in log if c.kind == "Pump" and c.link == pump]


def check_run_folder(site, out):
    run = json.loads((out / "run.json").read_text())
    rep = epanet_energy_report(out / "rules.inp")
    assert rep.version.startswith("2.3")
    assert rep.total_cost == pytest.approx(run["best"]["exported_inp_cost"], rel=1e-3)
    # the INP holds the first scenario's demand; its rules switch within 2 s of the
    # evaluator's controls
    day = run["best"]["per_scenario"][0]
    assert run["best"]["exported_inp_cost"] == pytest.approx(day["energy_cost"], rel=1e-3)
    # the figure every comparison uses is the energy cost plus the stored water's value
    assert day["cost"] == pytest.approx(day["energy_cost"] + day["storage_value"], abs=1e-5)
    text = (out / "rules.inp").read_text()
    assert "ENERGY     YES" in text and "GLOBAL PATTERN         WDN_TARIFF" in text
    assert (out / "rules.txt").read_text().split("\n", 1)[1].strip() in text
    from wdn_control.ops.jobs import make_evaluator
    with make_evaluator(site) as ev:
        x = read_thresholds_csv(out / "scada.csv", ev.space)
        tr = ev.evaluate(x, trace=True).per_scenario[0].run.trace
    log = epanet_status_log(out / "rules.inp")
    sensor = {t["pump"]: t["sensor"] for t in run["best"]["thresholds"]}
    for q in sensor:
        a, b = switches_from_epanet(log, q), switches_from_trace(tr, q)
        # the same switches; the SCADA file's thresholds are rounded to 0.1 mm, which on a
        # filling tank moves a switch by a second or two, and rules are checked every 2 s
        # with EPANET's premise tolerance (1 mm): on a tank that barely moves, that is more
        # seconds, so a switch more than 5 s off must be within 2 mm of level of the other
        assert [s for _, s in a] == [s for _, s in b], q
        dt = np.abs(np.array([t for t, _ in a]) - np.array([t for t, _ in b]))
        k = tr.sensor_ids.index(sensor[q])
        rate = np.abs(np.gradient(tr.sensor_pressure_m[:, k], tr.times_s))  # m/s
        at = np.searchsorted(tr.times_s, [t for t, _ in b]).clip(0, len(tr.times_s) - 1)
        level_off = dt * np.maximum(rate[at], rate[(at - 1).clip(0)])
        assert ((dt <= 5) | (level_off <= 2e-3)).all(), (q, dt, level_off)
    return run


@pytest.fixture(scope="module")
def demo_out(demo_site, tmp_path_factory):
    """A short optimisation of the demo, run once for every worker; the tests read it."""
    def build(d):
        optimize_folder(demo_site, d / "run", plan_of(demo_site, budget=15, seed=2))

    return shared_folder(tmp_path_factory, "export_demo_out", build) / "run"


@pytest.mark.slow
def test_net3_exports_match_epanet(demo_site, demo_out):
    run = check_run_folder(demo_site, demo_out)
    assert "psi" in (demo_out / "rules.txt").read_text()
    assert run["best"]["feasible"]


@pytest.mark.slow
def test_net6_exports_match_epanet(net6_site, net6_eval, tmp_path):
    from wdn_control.model.today import today_point

    sp = net6_eval.space
    # today's level controls, moved: a feasible warm-start point cheaper than today, so
    # that the short run has a best and exports it (today's own point is narrower than the
    # default switching band, so repair moves it; 0.6 m steps find one within 40 draws)
    x = today_point(sp, net6_site.info.path)
    assert net6_eval.evaluate(x).feasible
    rng = np.random.default_rng(5)
    base = net6_eval.baseline().cost
    for _ in range(40):
        y = sp.repair(x + rng.normal(0.0, 0.6, x.shape), True)
        r = net6_eval.evaluate(y)
        if r.feasible and r.cost < base:
            break
    else:
        pytest.fail("no feasible Net6 point cheaper than today near today's in 40 draws")
    out = tmp_path / "run6"
    one_day = Site(replace(net6_site.cfg, demand=None), net6_site.info)  # the INP's own day
    run = optimize_folder(one_day, out, replace(plan_of(one_day, budget=0, seed=1), warm=(y,))).run
    if not run.improved:  # cheaper on the day but not over the week: exported on request,
        write_exports(one_day, run, out)  # as `wdn-control export --run` does
    check_run_folder(one_day, out)


def test_night_window_across_midnight(demo_site, tmp_path):
    """Pump 335 forced ON by its night rules and OFF by its day rules, night = 23:30-02:00:
    EPANET switches it ON at 23:30 and OFF at 02:00, and the evaluator agrees."""
    cfg = demo_site.cfg
    wide = Grid(0.0, 200.0, 0.1)
    p335 = replace(cfg.pumps[1], periods=(Period("day", 2 * 3600, 23 * 3600 + 1800),
                                          Period("night", 23 * 3600 + 1800, 2 * 3600)),
                   lower=wide, upper=wide)
    cfg = replace(cfg, pumps=(cfg.pumps[0], p335))

    with Evaluator(cfg, demo_site.info) as ev:
        names = ev.space.names
        x = np.array([{"10/day/on_below": 8.4, "10/night/on_below": 9.6, "10/day/off_above": 9.9,
                       "10/night/off_above": 9.7, "335/day/on_below": 0.1, "335/day/off_above": 0.2,
                       "335/night/on_below": 150.0, "335/night/off_above": 160.0}[n] for n in names])
        res = ev.evaluate(x, trace=True)
        inp = write_atomic(tmp_path / "night.inp", ev.inp_text(x).text)
    text = inp.read_text()
    assert "IF SYSTEM CLOCKTIME >= 11:30 PM\nAND TANK" in text or "IF SYSTEM CLOCKTIME >= 11:30 PM\nAND JUNCTION" in text
    assert "IF SYSTEM CLOCKTIME < 2:00 AM\nAND" in text and "\nOR " not in text
    got = switches_from_epanet(epanet_status_log(inp), "335")
    # open at the start (the INP's initial status), closed at 02:00, open again at 23:30
    assert got == [(2 * 3600, "closed"), (23 * 3600 + 1800, "open")]
    assert switches_from_trace(res.per_scenario[0].run.trace, "335") == got


def _premises(rule_text):
    """[(joiner, clause)] of one rule's IF part: joiner '' for the IF line."""
    out = []
    for line in rule_text.splitlines():
        word, _, rest = line.strip().partition(" ")
        if word in ("IF", "AND", "OR") and not out or word in ("AND", "OR") and out:
            out.append(("" if word == "IF" else word, rest))
        elif word == "THEN":
            break
    return out


def _holds(clause, clock_s, value, status):
    """A premise on a state: the clock (s), the sensor's value, the pump's status."""
    import operator
    ops = {"<": operator.lt, ">": operator.gt, ">=": operator.ge, "<=": operator.le, "=": operator.eq}
    parts = clause.split()
    if parts[:2] == ["SYSTEM", "CLOCKTIME"]:
        h, m = map(int, parts[3].split(":"))
        t = (h % 12 + (12 if parts[4] == "PM" else 0)) * 3600 + m * 60
        return ops[parts[2]](clock_s, t)
    if parts[0] in ("JUNCTION", "TANK"):
        return ops[parts[3]](value, float(parts[4]))
    return ops[parts[3]](status, parts[4])


def test_rule_text_reads_the_same_under_and_before_or(demo_site, tmp_path):
    """rules.txt of a site whose night runs across midnight: a PLC that binds AND before
    OR switches where EPANET's left-to-right reading does, at every clock time, sensor
    value and pump status."""
    with Evaluator(demo_site.cfg, demo_site.info) as ev:
        text = ev.inp_text(ev.space.midpoint()).text
    rules = [r for r in text.split("RULE ")[1:] if "CLOCKTIME" in r]
    assert rules and any("11:00 PM" in r for r in rules)
    for r in rules:
        prem = _premises(r)
        value_at = float(prem[-2][1].split()[-1])  # the threshold premise
        for clock in range(0, 86400, 900):
            for value in (value_at - 1.0, value_at + 1.0):
                for status in ("OPEN", "CLOSED"):
                    truth = [_holds(c, clock, value, status) for _, c in prem]
                    left = truth[0]
                    for (j, _), t in zip(prem[1:], truth[1:]):
                        left = (left and t) if j == "AND" else (left or t)
                    groups, cur = [], [truth[0]]
                    for (j, _), t in zip(prem[1:], truth[1:]):
                        if j == "OR":
                            groups.append(cur)
                            cur = [t]
                        else:
                            cur.append(t)
                    strict = any(all(g) for g in groups + [cur])
                    assert left == strict, (r.splitlines()[0], clock, value, status)


@pytest.mark.parametrize("unit", ["m", "bar", "psi"])
def test_scada_csv_round_trip(demo_site, demo_out, unit, tmp_path):
    run = json.loads((demo_out / "run.json").read_text())
    from wdn_control.export.scada import scada_csv
    p = tmp_path / f"scada_{unit}.csv"
    p.write_text(scada_csv(RunRecord.from_json(run), unit), encoding="utf-8")
    df = pd.read_csv(p)
    assert list(df.columns) == COLUMNS
    assert (df["unit"] == unit).all() and (df["quantity"] == "pressure").all()
    assert len(df) == len(run["best"]["thresholds"])
    pd.to_datetime(df["valid_from"], format="ISO8601")
    for t in run["best"]["thresholds"]:
        row = df[(df.pump_id.astype(str) == t["pump"]) & (df.period == t["period"])].iloc[0]
        assert to_metres(row.switch_on_below, unit) == pytest.approx(t["on_below_m"], abs=1e-3)
        assert to_metres(row.switch_off_above, unit) == pytest.approx(t["off_above_m"], abs=1e-3)
        assert row.start == t["start"] and row.end == t["end"]


def _cli(*args):
    env = {**os.environ, "COLUMNS": "200"}
    return forkcli.run([*args], capture_output=True,
                          text=True, timeout=300, env=env)


@pytest.mark.slow
@pytest.mark.parametrize("fmt,name", [("rules", "rules.txt"), ("inp", "rules.inp"), ("scada", "scada.csv")])
def test_export_command(demo_out, fmt, name, tmp_path):
    target = tmp_path / f"x_{name}"
    r = _cli("export", "--run", str(demo_out), "--format", fmt, "--out", str(target))
    assert r.returncode == 0, r.stderr
    assert without_write_time(target.read_text()) == without_write_time((demo_out / name).read_text())


@pytest.mark.slow
def test_export_scada_in_psi(demo_out, tmp_path):
    r = _cli("export", "--run", str(demo_out), "--format", "scada", "--unit", "psi",
             "--out", str(tmp_path / "s.csv"))
    assert r.returncode == 0, r.stderr
    assert set(pd.read_csv(tmp_path / "s.csv")["unit"]) == {"psi"}


@pytest.mark.slow
@pytest.mark.parametrize("case", ["no_run_json", "corrupt", "not_a_dir", "missing_key"])
def test_export_bad_run_folder(tmp_path, case):
    d = tmp_path / "run"
    if case != "not_a_dir":
        d.mkdir()
    if case == "corrupt":
        (d / "run.json").write_text('{"network": "Net3.inp", "best": ')
    if case == "missing_key":
        (d / "run.json").write_text('{"network": "Net3.inp"}')
    r = _cli("export", "--run", str(d), "--format", "rules")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert str(d) in r.stderr
    expect = {"no_run_json": "missing", "corrupt": "not valid JSON", "not_a_dir": "no such run folder",
              "missing_key": "missing key"}[case]
    assert expect in r.stderr, r.stderr
