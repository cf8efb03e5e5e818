"""The objective over several consecutive days (``[objective] days``): a weekly network
(Net1 with a 168-h demand pattern, ``sample_networks/net1_week``) evaluated over its
week, the tanks carried from day to day, checked against EPANET's own run of the same
week (levels at the day boundaries, the energy report, the hours ON) and against the
multi-day check that the gate reads; runs of consecutive history days by hand."""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import wntr
from epanet_reference import parse_energy_report, run_file

from wdn_control.formats.thresholds_csv import read_thresholds_csv
from wdn_control.model.config import ObjectiveSettings
from wdn_control.model.demand import DemandScenario
from wdn_control.model.horizon import auto_days, horizon_days
from wdn_control.model.network import describe, load_model
from wdn_control.model.site import load_site
from wdn_control.onboard.init import init_site
from wdn_control.scenarios.history import DailyProfiles
from wdn_control.scenarios.select import build_scenarios, day_patterns, runs_of
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.multiday import multiday_check, week_patterns

ROOT = Path(__file__).resolve().parents[1]
WEEK_INP = ROOT / "sample_networks" / "net1_week" / "Net1_week.inp"
DAY = 86400


@pytest.fixture(scope="module")
def week(tmp_path_factory):
    """``init``'s site for the weekly Net1, and its evaluator."""
    d = tmp_path_factory.mktemp("week")
    shutil.copy(WEEK_INP, d / WEEK_INP.name)
    res = init_site(d / WEEK_INP.name, d / "site.toml")
    site = load_site(d / "site.toml")
    ev = Evaluator(site.cfg, site.info)
    yield site, res, ev, d
    ev.close()


def _epanet_week(text: str, days: int = 7) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """WNTR's EPANET run of an INP text for ``days`` days: tank levels (m) and pump 9's
    status at every report step, and the report times (s)."""
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "w.inp"
        p.write_text(text)
        wn = wntr.network.WaterNetworkModel(str(p))
        wn.options.time.duration = days * DAY
        res = wntr.sim.EpanetSimulator(wn).run_sim(file_prefix=str(Path(tmp) / "x"))
    t = res.node["head"].index.to_numpy(float)
    levels = {k: (res.node["head"][k] - wn.get_node(k).elevation).to_numpy() for k in wn.tank_name_list}
    return levels, res.link["status"]["9"].to_numpy() > 0, t


def _at(trace_t: np.ndarray, v: np.ndarray, when: np.ndarray) -> np.ndarray:
    return np.interp(when, trace_t.astype(float), v)


def test_the_horizon_follows_the_longest_pattern(week, demo_site):
    site, res, ev, _ = week
    assert site.info.demand_pattern_s == {"1": 168 * 3600}
    assert horizon_days(site.cfg, site.info) == 7 and ev.days == 7
    net1 = ROOT / "sample_networks" / "net1" / "Net1.inp"
    assert auto_days(describe(load_model(net1), net1)) == 1  # a daily pattern: one day
    # the demo's history drives Net3's residential pattern; the others are daily: one day,
    # unless the site says otherwise
    assert horizon_days(demo_site.cfg, demo_site.info) == 1
    assert horizon_days(replace(demo_site.cfg, objective=ObjectiveSettings(3)), demo_site.info) == 3
    # init says how it reads the pattern (a note, not a warning) and writes the key
    sev = {f.code: f.severity for f in res.proposal.diagnosis.findings}
    assert sev.get("pattern_days") == "info" and "pattern_length" not in sev
    assert "today_not_reproduced" not in sev  # the replay over the week is today's week
    assert any(c.subject == "objective" and c.choice == "7 consecutive days" for c in res.proposal.choices)
    assert "[objective]\ndays = 7" in res.toml


def test_the_week_carries_the_tanks_as_epanet_runs_it(week):
    """Today's control and a candidate over the week: tank levels at every day boundary
    equal EPANET's own 7-day run (<= 1 cm); the mean day's cost is EPANET's energy report
    (cost per day), the hours ON its usage factor over 7, the starts those of the busiest
    day of EPANET's status series."""
    site, _, ev, _ = week
    days = np.arange(8) * DAY
    base = ev.baseline(trace=True)
    x = np.array([34.0, 38.0, 37.0, 44.0])  # day: ON below 34, OFF above 38; night 37 / 44
    assert ev.space.names[0].endswith("day/on_below")
    cand = ev.evaluate(x, trace=True)
    assert cand.completed and base.completed
    for res, text in ((base, WEEK_INP.read_text()), (cand, ev.inp_text(x).text)):
        run = res.per_scenario[0].run
        assert run.days == 7 and run.trace.times_s[-1] == 7 * DAY
        levels, on, t = _epanet_week(text)
        ours = _at(run.trace.times_s, run.trace.tank_level_m[:, 0], days)
        assert np.abs(ours - np.interp(days, t, levels["2"])).max() <= 0.01
        assert run.tanks[0].end_m == pytest.approx(levels["2"][-1], abs=0.01)
        rise = np.flatnonzero(on[1:] & ~on[:-1]) + 1
        per_day = np.bincount(np.minimum(t[rise] // DAY, 6).astype(int), minlength=7)
        assert run.pumps[0].starts == per_day.max()
    # the candidate's INP as exported (standalone, the horizon long) run by EPANET as a
    # whole: its energy report's cost per day and usage factor
    text = ev.inp_text(x).text
    assert "DURATION             168:00" in text and ", 7 days, tariff" in text
    rep = parse_energy_report(run_file(text), duration_h=168.0)
    c = cand.per_scenario[0]
    assert c.energy_cost == pytest.approx(rep.total_cost, rel=2e-3)
    assert c.run.pumps[0].hours_on == pytest.approx(rep.pump_hours["9"] / 7, abs=0.05)


def test_limits_are_calibrated_on_the_whole_week(week):
    """The tank must end the week no lower than it started or than today's end of the
    week (EPANET's level at 168 h), less the tolerance; today's control is feasible."""
    site, _, ev, _ = week
    lim = ev.limits(ev.scenarios[0])
    levels, _, _ = _epanet_week(WEEK_INP.read_text())
    tol = site.cfg.feasibility.tank_tolerance_m("2")
    want = min(levels["2"][0], levels["2"][-1]) - tol
    assert lim.tank_end_floor_m["2"] == pytest.approx(want, abs=0.01)
    assert ev.baseline().feasible


def test_the_objective_is_what_the_multiday_check_checks(week):
    """Over 7 days of the INP's own week, the objective of a candidate and of today's
    control is the 7-day check's mean daily cost (storage-fair, same semantics)."""
    site, _, ev, d = week
    x = read_thresholds_csv(d / "site_today.csv", ev.space)
    y = np.array([34.0, 38.0, 37.0, 44.0])
    for v in (x, y):
        check = multiday_check(site.cfg, site.info, ev.space, ev.scenarios, v, inp_text=ev.engine_text,
                               storage=ev.storage(ev.scenarios[0]))
        assert check.best.mean_daily_cost == pytest.approx(ev.evaluate(v).cost, rel=1e-6)
        assert check.baseline.mean_daily_cost == pytest.approx(ev.baseline().cost, rel=1e-6)


def test_week_patterns_follow_runs_of_days():
    """Scenarios of several days give each of their days in turn, then cycle (by hand:
    a pattern step of 12 h, two values a day)."""
    text = "[PATTERNS]\nP 1 1\nQ 5 6\n\n[CURVES]\n"
    a = DemandScenario("a", 1.0, {"P": (1.0, 2.0, 3.0, 4.0)})  # two days
    b = DemandScenario("b", 1.0, {"P": (7.0, 8.0)})  # one day
    out = week_patterns(text, (a, b), 5, 43200)
    assert out == {"P": [1.0, 2.0, 3.0, 4.0, 7.0, 8.0, 1.0, 2.0, 3.0, 4.0]}


def _profiles(dates: list[str]) -> DailyProfiles:
    """Two readings a day: day k reads (k + 1, 2 (k + 1))."""
    v = np.array([[k + 1.0, 2.0 * (k + 1)] for k in range(len(dates))])
    return DailyProfiles(tuple(dates), 43200, {"q": v})


def test_scenarios_as_runs_of_consecutive_days():
    from wdn_control.model.config import DemandColumn

    dates = [f"2026-01-{d:02d}" for d in (1, 2, 3, 4, 5, 7, 8, 9, 10)]  # the 6th is missing
    assert runs_of(dates, 0, 3).tolist() == [0, 1, 2, 5, 6]  # no run across the gap
    prof, cols, means = _profiles(dates), [DemandColumn("q", ("P",))], {"P": 1.0}
    sc = build_scenarios(prof, cols, means, "recent", 28, 2, days=3)
    # the latest run, then the latest that ends before it starts
    assert [s.name for s in sc] == ["2026-01-08..2026-01-10", "2026-01-03..2026-01-05"]
    w = slice(0, len(dates))
    want = [v for k in (6, 7, 8) for v in day_patterns(prof, k, cols, means, w)["P"]]
    assert list(sc[0].patterns["P"]) == pytest.approx(want)
    assert len(sc[0].patterns["P"]) == 6 and sum(s.weight for s in sc) == pytest.approx(1.0)
    rep = build_scenarios(prof, cols, means, "representative", 28, 2, days=3)
    assert sum(s.weight for s in rep) == pytest.approx(1.0)
    assert {s.name.split("..")[0] for s in rep} <= {dates[k] for k in (0, 1, 2, 5, 6)}
    with pytest.raises(Exception, match=r"runs of 3 consecutive clean days"):
        build_scenarios(prof, cols, means, "recent", 28, 3, days=3)
