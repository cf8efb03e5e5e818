"""Historical demand: every defect cleaned or rejected as documented; scenarios and the
robust objective."""

from __future__ import annotations

import os

import forkcli
import numpy as np
import pandas as pd
import pytest
from conftest import DEMO

from wdn_control.errors import InputError
from wdn_control.model.config import DemandColumn
from wdn_control.model.demand import DemandScenario
from wdn_control.scenarios.history import read_history
from wdn_control.scenarios.select import build_scenarios
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.results import aggregate


def write(tmp_path, rows, name="h.csv", header="timestamp,flow"):
    p = tmp_path / name
    p.write_text(header + "\n" + "\n".join(f"{t},{v}" for t, v in rows) + "\n")
    return p


def hours(day, values=None, skip=()):
    base = pd.Timestamp(day)
    vals = values if values is not None else [100.0 + h for h in range(24)]
    return [((base + pd.Timedelta(hours=h)).strftime("%Y-%m-%d %H:%M:%S"), vals[h])
            for h in range(24) if h not in skip]


def read(p, tz="Europe/Rome", **kw):
    return read_history(p, "timestamp", ["flow"], tz, 3600, **kw)


def test_clean_day_passes_unchanged(tmp_path):
    pr = read(write(tmp_path, hours("2026-09-01")))
    assert pr.dates == ("2026-09-01",)
    np.testing.assert_allclose(pr.values["flow"][0], 100.0 + np.arange(24))


def test_duplicate_timestamp_keeps_first(tmp_path):
    rows = hours("2026-09-01")
    rows.insert(6, (rows[5][0], 999.0))
    pr = read(write(tmp_path, rows))
    assert pr.report.duplicates == 1 and pr.values["flow"][0][5] == 105.0


def test_short_gap_interpolated_long_gap_drops_day(tmp_path):
    rows = hours("2026-09-01", skip={10}) + hours("2026-09-02", skip={8, 9, 10, 11})
    pr = read(write(tmp_path, rows), max_gap_hours=2)
    assert pr.dates == ("2026-09-01",)
    assert pr.values["flow"][0][10] == pytest.approx(110.0)
    dropped = pr.report.dropped
    assert dropped[0].date == "2026-09-02" and "gap of 4 h" in dropped[0].reason
    assert pr.report.interpolated_steps == 1


@pytest.mark.parametrize("bad", ["", "nan", -5.0, 5000.0])
def test_nan_negative_and_spike_removed(tmp_path, bad):
    vals = [100.0] * 24
    vals[14] = bad
    rows = hours("2026-09-01", vals) + hours("2026-09-02", [100.0] * 24)
    pr = read(write(tmp_path, rows))
    assert pr.values["flow"][0][14] == pytest.approx(100.0)  # removed, then interpolated
    r = pr.report
    assert r.missing + r.negative + r.spikes == 1


def test_spring_forward_23_hour_day(tmp_path):
    # Europe/Rome 2026-03-29: 02:00 does not exist; the historian logs 23 rows
    rows = hours("2026-03-29", skip={2})
    pr = read(write(tmp_path, rows))
    assert pr.dates == ("2026-03-29",) and pr.values["flow"].shape == (1, 24)
    assert pr.values["flow"][0][2] == pytest.approx(102.0)  # the missing wall-clock hour
    assert "23-h day" in pr.report.days[0].reason


def test_fall_back_25_hour_day(tmp_path):
    rows = hours("2026-10-25")
    rows.insert(3, ("2026-10-25 02:00:00", 202.0 + 100))  # 02:00 twice: CEST then CET
    pr = read(write(tmp_path, rows))
    assert pr.values["flow"][0][2] == pytest.approx((102.0 + 302.0) / 2)
    assert "25-h day" in pr.report.days[0].reason and pr.report.duplicates == 0


def test_utc_timestamps_converted(tmp_path):
    base = pd.Timestamp("2026-08-31 22:00", tz="UTC")  # = 2026-09-01 00:00 in Rome (CEST)
    rows = [((base + pd.Timedelta(hours=h)).strftime("%Y-%m-%dT%H:%M:%S+00:00"), 100.0 + h)
            for h in range(24)]
    pr = read(write(tmp_path, rows))
    assert pr.dates == ("2026-09-01",)
    np.testing.assert_allclose(pr.values["flow"][0], 100.0 + np.arange(24))


def test_errors_name_file_row_column(tmp_path):
    with pytest.raises(InputError, match="history file not found"):
        read(tmp_path / "none.csv")
    p = write(tmp_path, hours("2026-09-01"), header="time,flow")
    with pytest.raises(InputError, match=r"missing column 'timestamp'"):
        read(p)
    rows = hours("2026-09-01")
    rows[4] = ("yesterday noon", 1.0)
    with pytest.raises(InputError) as ei:
        read(write(tmp_path, rows, "t.csv"))
    assert "row 5" in str(ei.value) and "'timestamp'" in str(ei.value) and "t.csv" in str(ei.value)
    rows = hours("2026-09-01")
    rows[7] = (rows[7][0], "lots")
    with pytest.raises(InputError, match=r"row 8, column 'flow': expected a number"):
        read(write(tmp_path, rows, "v.csv"))
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00\x01garbage")
    with pytest.raises(InputError, match="not a readable CSV"):
        read(tmp_path / "bin.csv")


def test_sample_history_report(demo_site):
    d = demo_site.cfg.demand
    pr = read_history(d.history, d.timestamp, ["residential_gpm"], d.timezone, 3600)
    r = pr.report
    assert (r.duplicates, r.missing, r.negative, r.spikes) == (1, 1, 1, 1)
    assert [x.date for x in r.dropped] == ["2026-10-07"] and len(pr.dates) == 89


@pytest.mark.parametrize("select,n", [("recent", 5), ("representative", 7)])
def test_weights_and_mapping(demo_site, select, n):
    d = demo_site.cfg.demand
    pr = read_history(d.history, d.timestamp, ["residential_gpm"], d.timezone, 3600)
    m = [DemandColumn("residential_gpm", ("1",))]
    sc = build_scenarios(pr, m, demo_site.info.patterns, select, 28, n)
    assert len(sc) == n and sum(s.weight for s in sc) == pytest.approx(1.0)
    assert len({s.name for s in sc}) == n
    # an average day reproduces the INP's mean multiplier
    q = pr.values["residential_gpm"][-28:]
    k = pr.dates.index(sc[0].name)
    expect = demo_site.info.patterns["1"] * pr.values["residential_gpm"][k] / q.mean()
    np.testing.assert_allclose(sc[0].patterns["1"], expect)
    if select == "recent":
        assert [s.name for s in sc] == list(pr.dates[-5:][::-1])


@pytest.fixture(scope="module")
def three(demo_site):
    d = demo_site.cfg.demand
    pr = read_history(d.history, d.timestamp, ["residential_gpm"], d.timezone, 3600)
    return build_scenarios(pr, [DemandColumn("residential_gpm", ("1",))], demo_site.info.patterns,
                           "representative", 28, 3)


X_SAFE = np.array([8.4, 9.6, 4.1, 3.9, 9.9, 9.7, 7.2, 4.0])
X_TIGHT = np.array([8.7, 9.9, 3.2, 2.6, 8.9, 10.1, 8.8, 4.0])


def test_robust_cost_is_weighted_mean_of_single_runs(demo_site, three):
    with Evaluator(demo_site.cfg, demo_site.info, three) as ev:
        res = ev.evaluate(X_SAFE)
    singles = []
    for s in three:
        with Evaluator(demo_site.cfg, demo_site.info, (DemandScenario(s.name, 1.0, s.patterns),)) as one:
            singles.append(one.evaluate(X_SAFE).cost)
    w = np.array([s.weight for s in three])
    assert res.cost == pytest.approx(float(np.dot(w, singles) / w.sum()), rel=1e-9)
    assert [p.cost for p in res.per_scenario] == pytest.approx(singles, rel=1e-9)


def test_worst_and_cvar(demo_site, three):
    with Evaluator(demo_site.cfg, demo_site.info, three, "worst") as ev:
        r = ev.evaluate(X_SAFE)
        costs = [p.cost for p in r.per_scenario]
        assert r.cost == max(costs)
    assert aggregate(np.array([1.0, 2.0, 3.0, 4.0]), np.ones(4), "cvar:0.5") == pytest.approx(3.5)
    assert aggregate(np.array([1.0, 5.0]), np.array([0.75, 0.25]), "cvar:0.5") == pytest.approx(3.0)


def test_infeasible_on_one_scenario_is_infeasible_and_says_which(demo_site, three):
    with Evaluator(demo_site.cfg, demo_site.info, three) as ev:
        r = ev.evaluate(X_TIGHT)
        verdicts = [p.feasible for p in r.per_scenario]
    assert not r.feasible and not all(verdicts)
    bad = [p.scenario for p in r.per_scenario if not p.feasible]
    assert all(any(reason.startswith(f"{b}: ") for reason in r.reasons) for b in bad)


@pytest.mark.slow
def test_scenarios_command():
    env = {**os.environ, "COLUMNS": "200"}
    r = forkcli.run(["scenarios", "--config", str(DEMO)],
                       capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    for text in ("Demand scenarios", "weights sum to 1.000000", "cleaning report", "2026-10-07",
                 "gap of 5 h", "25-h day"):
        assert text in r.stdout
