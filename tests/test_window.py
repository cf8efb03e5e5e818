"""A night's window and the fleet's estimate, by hand: when a window closes (across
midnight and a change of clock), the night's deadline it gives, the timeline of a fleet's
nights with each kind of cut, and the Dask priority of a batch."""

from __future__ import annotations

import logging
import threading
from datetime import datetime, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

import pytest

from wdn_control.model.config import NightlySettings, NightWindow
from wdn_control.ops.execution import priority
from wdn_control.ops.fleet import Planned, fit
from wdn_control.ops.window import night_deadline_s, seconds_left, window_close

ROME = ZoneInfo("Europe/Rome")
W = NightWindow(23 * 3600, 5 * 3600)  # 23:00-05:00


def _n(window: NightWindow | None, deadline_min: float = 60.0) -> NightlySettings:
    p = Path(".")
    return NightlySettings(p, p, p, p, timezone="Europe/Rome", deadline_minutes=deadline_min, window=window)


def at(*a: int) -> datetime:
    return datetime(*a, tzinfo=ROME)


def test_the_window_closes_on_the_next_morning():
    assert W.text() == "23:00-05:00"
    assert window_close(W, at(2026, 12, 22, 23, 30)) == at(2026, 12, 23, 5, 0)
    assert window_close(W, at(2026, 12, 23, 4, 59)) == at(2026, 12, 23, 5, 0)  # opened yesterday
    assert window_close(W, at(2026, 12, 22, 23, 0)) == at(2026, 12, 23, 5, 0)  # opens: inside
    assert window_close(W, at(2026, 12, 23, 5, 0)) is None  # closed: outside
    assert window_close(W, at(2026, 12, 22, 14, 0)) is None
    day = NightWindow(1 * 3600, 4 * 3600)  # within one day
    assert window_close(day, at(2026, 12, 22, 2, 0)) == at(2026, 12, 22, 4, 0)
    assert window_close(day, at(2026, 12, 22, 0, 30)) is None
    assert window_close(NightWindow(0, 86400), at(2026, 12, 22, 13, 0)) == at(2026, 12, 23, 0, 0)


def test_a_change_of_clock_inside_the_window_counts_real_seconds():
    # 25 October 2026: Rome's clocks go back at 03:00 CEST to 02:00 CET, so the night
    # 23:00-05:00 lasts 7 real hours
    n = _n(W, deadline_min=24 * 60)
    now = at(2026, 10, 24, 23, 0)
    assert seconds_left(n, now) == pytest.approx(7 * 3600)
    spring = at(2026, 3, 28, 23, 0)  # 29 March: 02:00 becomes 03:00, 5 real hours
    assert seconds_left(n, spring) == pytest.approx(5 * 3600)


def test_the_deadline_is_the_window_close_when_it_comes_first():
    assert night_deadline_s(_n(W, 60.0), at(2026, 12, 23, 4, 30)) == pytest.approx(1800.0)
    assert night_deadline_s(_n(W, 60.0), at(2026, 12, 22, 23, 0)) == pytest.approx(3600.0)
    # started by hand outside its window: its deadline alone
    assert night_deadline_s(_n(W, 60.0), at(2026, 12, 22, 14, 0)) == pytest.approx(3600.0)
    assert night_deadline_s(_n(None, 45.0), at(2026, 12, 23, 4, 30)) == pytest.approx(2700.0)
    assert seconds_left(_n(None), at(2026, 12, 23, 4, 30)) is None


def test_the_fleet_timeline_by_hand():
    t0 = at(2026, 12, 22, 23, 0)
    h = timedelta(hours=1)
    f = fit([
        Planned("a", 100, 36.0, t0, t0 + 6 * h),            # 1 h: 23:00-00:00
        Planned("b", 300, 36.0, t0, t0 + 3 * h),            # from 00:00, 3 h needed, cut at 02:00
        Planned("c", 10, 36.0, t0 + h, t0 + 2 * h),         # b runs until 02:00: not started
        Planned("d", 50, 36.0, t0 + 4 * h, t0 + 6 * h),     # opens 03:00, free: 03:00-03:30
        Planned("e", 10, None, t0, t0 + 6 * h),             # never measured
        Planned("f", 10, 36.0, t0, None),                   # scheduled outside its window
    ])
    by = {s.site: s for s in f.sites}
    assert by["a"].status == "fits" and by["a"].begins == t0 and by["a"].ends == t0 + h
    assert by["b"].status == "cut" and by["b"].begins == t0 + h and by["b"].ends == t0 + 3 * h
    assert by["b"].done == 200  # 2 h at 36 s an evaluation
    assert by["c"].status == "not started"
    assert by["d"].status == "fits" and by["d"].begins == t0 + 4 * h
    assert by["d"].ends == t0 + 4 * h + timedelta(seconds=1800)
    assert by["e"].status == "not estimated" and by["f"].status == "outside its window"
    assert f.cut == ("b", "f", "c") and not f.fits  # in the order the nights open
    assert "3 site(s) cut (b, f, c)" in f.summary()
    assert "after about 200 of 300 evaluations" in by["b"].line()
    assert fit([Planned("a", 100, 36.0, t0, t0 + 6 * h)]).fits
    assert "not estimated" in fit([Planned("e", 10, None, t0, t0 + h)]).summary()
    assert "not estimated" in fit([]).summary()


def test_the_nearest_deadline_runs_first_on_a_shared_cluster():
    assert priority(100.0) > priority(200.0) > priority(None)


def test_the_service_starts_no_night_outside_its_window(tmp_path, caplog):
    """The scheduler's job at 14:00 for a 23:00-05:00 window: not started, said in the log
    (the site's night is never called: no store is made)."""
    from conftest import site_text

    from wdn_control.model.site import load_site
    from wdn_control.ops.service import night_job

    p = tmp_path / "site.toml"
    text = site_text()
    p.write_text(text[:text.index("[nightly]")] + f"""
[nightly]
store = "{(tmp_path / 's.sqlite').as_posix()}"
timezone = "Europe/Rome"
window_start = "23:00"
window_end = "05:00"
""")
    site = load_site(p)
    assert site.cfg.nightly.window == W
    called = []
    job = night_job(site, threading.Event(), {"ok": 0}, clock=lambda: at(2026, 12, 22, 14, 0),
                    run=lambda *a, **k: called.append(1))
    with caplog.at_level(logging.WARNING, "wdn_control"):
        job()
    assert not called and not (tmp_path / "s.sqlite").exists()
    assert "night not started: it is 14:00 (Europe/Rome), outside its window 23:00-05:00" in caplog.text
    # the estimate: scheduled at 14:00 it will not start; by hand it has its deadline alone
    from wdn_control.ops.fleet import planned

    two = at(2026, 12, 22, 14, 0)
    assert planned(site, two, 1.0).closes is None
    assert planned(site, two, 1.0, scheduled=False).closes == two + timedelta(minutes=60)
    late = at(2026, 12, 23, 4, 30)  # inside: the close, half an hour on, comes first
    assert planned(site, late, 1.0).closes == at(2026, 12, 23, 5, 0)
