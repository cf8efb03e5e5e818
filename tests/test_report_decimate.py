"""A fine trace reaches the report's charts reduced, and the charts draw what it holds: a
pump's ON/OFF exactly, every level's and pressure's extremes, and no more than a chart's
width of samples (a 10-s hydraulic step is 8,640 samples a day per series)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from wdn_control.records.run import RunRecord
from wdn_control.report.decimate import CHART_BUCKETS, change_points, m4
from wdn_control.report.html import fig_pumps, fig_sensors, fig_tanks


def held(times: list[float], values: list[float], at: np.ndarray) -> np.ndarray:
    """A step series' value at each time of ``at`` (held from each sample to the next)."""
    k = np.searchsorted(np.asarray(times, float), at, side="right") - 1
    return np.asarray(values, float)[k]


def test_change_points_draw_the_same_step():
    rng = np.random.default_rng(3)
    t = list(range(0, 86400, 10))
    v = [int(x) for x in (np.cumsum(rng.random(len(t)) < 0.002) % 2)]
    kt, kv = change_points(t, v)
    switches = sum(a != b for a, b in zip(v, v[1:]))
    assert len(kt) == switches + 2 and kt[0] == 0 and kt[-1] == t[-1]
    assert np.array_equal(held(kt, kv, np.asarray(t, float)), np.asarray(v, float))
    assert change_points([0, 5], [1, 1]) == ([0, 5], [1, 1])


def test_m4_keeps_every_bucket_extreme_and_both_ends():
    rng = np.random.default_rng(7)
    n = 86400
    x = list(range(n))
    y = list(np.sin(np.arange(n) / 900.0) * 10 + rng.normal(0, 0.3, n))
    kx, ky = m4(x, y, buckets=500)
    assert len(kx) <= 4 * 500 and kx == sorted(kx)
    assert kx[0] == 0 and kx[-1] == n - 1
    assert min(ky) == min(y) and max(ky) == max(y)
    edges = np.linspace(0, n, 501).astype(int)
    kxa, kya = np.asarray(kx), np.asarray(ky)
    for a, b in zip(edges[:-1], edges[1:]):
        inside = (kxa >= a) & (kxa < b)
        assert kya[inside].min() == min(y[a:b]) and kya[inside].max() == max(y[a:b])
    assert all(y[i] == v for i, v in zip(kx, ky))  # samples of the series, not new values


def test_m4_keeps_gaps_and_leaves_short_series_alone():
    y = [float(i % 7) for i in range(10000)]
    y[5000:5003] = [None, None, None]
    kx, ky = m4(list(range(10000)), y, buckets=100)
    assert [i for i, v in zip(kx, ky) if v is None] == [5000, 5001, 5002]
    assert len(kx) < 10000
    assert m4([0, 1, 2], [1.0, None, 3.0]) == ([0, 1, 2], [1.0, None, 3.0])


def _fine(trace: dict, step_s: int = 10) -> dict:
    """The trace resampled at ``step_s`` (what a 10-s pressure step gives a report)."""
    t = np.asarray(trace["times_s"], float)
    tf = np.arange(0, t[-1] + 1, step_s, dtype=float)
    cont = lambda v: [round(float(a), 4) for a in np.interp(tf, t, np.asarray(v, float))]  # noqa: E731
    return {**trace, "times_s": tf.astype(int).tolist(),
            "pumps": {p: held(list(t), v, tf).astype(int).tolist() for p, v in trace["pumps"].items()},
            "pump_kw": {p: held(list(t), v, tf).tolist() for p, v in trace["pump_kw"].items()},
            "sensors_m": {s: cont(v) for s, v in trace["sensors_m"].items()},
            "tanks_m": {k: cont(v) for k, v in trace["tanks_m"].items()},
            "min_pressure_m": cont(trace["min_pressure_m"])}


def test_charts_of_a_fine_trace_draw_its_switches_and_extremes_with_few_points(demo_report):
    _, run_json = demo_report
    run = RunRecord.from_json(run_json)
    run = replace(run, baseline=replace(run.baseline, trace=_fine(run.baseline.trace)),
                  best=replace(run.best, trace=_fine(run.best.trace)))
    tr = run.best.trace
    n = len(tr["times_s"])
    assert n > 8000
    tanks = {d["name"]: d for d in fig_tanks(run).fig.data}
    for name, series in tr["tanks_m"].items():
        drawn = tanks[f"tank {name}, optimised"]
        assert len(drawn["y"]) <= 4 * CHART_BUCKETS < n
        assert min(drawn["y"]) == min(series) and max(drawn["y"]) == max(series)
        assert drawn["x"][0] == 0 and drawn["x"][-1] == tr["times_s"][-1] / 3600
    for chart in fig_sensors(run):
        for d in chart.fig.data:
            if d["name"].endswith(", optimised") and len(d["x"]) > 5:
                assert len(d["y"]) <= 4 * CHART_BUCKETS
    pumps = {d["name"]: d for d in fig_pumps(run).fig.data}
    hours = np.asarray(tr["times_s"], float) / 3600
    for p, on in tr["pumps"].items():
        d = pumps[f"pump {p}, optimised"]
        switches = sum(a != b for a, b in zip(on, on[1:]))
        assert len(d["x"]) <= 2 * (switches + 2)
        lane = np.asarray(d["y"], float)
        lane -= lane.min() - min(on)  # the lane's OFF level is 0
        # the drawn step, read back at every sample, is the pump's status there
        k = np.searchsorted(np.asarray(d["x"], float), hours, side="right") - 1
        assert np.array_equal(np.round(lane[k], 9), np.asarray(on, float))
