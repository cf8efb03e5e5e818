"""Problem encoding: names, vector <-> thresholds, grid and c2 repair, rules text."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from wdn_control.formats.rules import clock_text, rule_id, rules_block


def test_names(demo_eval):
    assert demo_eval.space.names == (
        "10/day/on_below", "10/night/on_below", "335/day/on_below", "335/night/on_below",
        "10/day/off_above", "10/night/off_above", "335/day/off_above", "335/night/off_above")


def test_round_trip(demo_eval):
    sp = demo_eval.space
    x = sp.midpoint()
    ts = sp.to_set(x)
    assert ts.get("335", "night").off_above_m == x[7]
    assert ts.get("335", "night").sensor == "40"
    np.testing.assert_array_equal(sp.to_vector(ts), x)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=8, max_size=8), st.booleans())
def test_repair_gives_valid_points(demo_eval, u, discrete):
    sp = demo_eval.space
    x = sp.lower_bounds + np.array(u) * (sp.upper_bounds - sp.lower_bounds)
    y = sp.repair(x, discrete=discrete)
    assert sp.satisfies_c2(y) and sp.in_bounds(y)
    if discrete:
        assert sp.on_grid(y)


def test_clock_text():
    assert clock_text(0) == "12:00 AM" and clock_text(23 * 3600) == "11:00 PM"
    assert clock_text(6 * 3600 + 30 * 60) == "6:30 AM" and clock_text(12 * 3600) == "12:00 PM"


def test_rules_text_night_window(demo_eval):
    sp = demo_eval.space
    text, slots = rules_block(sp, sp.to_set(sp.midpoint()), "LPS")
    # the night (23:00-06:00) is two rules, neither with an OR
    assert f"RULE {rule_id('335', 'night', 'ON1')}\nIF SYSTEM CLOCKTIME >= 11:00 PM\nAND JUNCTION" in text
    assert f"RULE {rule_id('335', 'night', 'ON2')}\nIF SYSTEM CLOCKTIME < 6:00 AM\nAND JUNCTION" in text
    assert f"RULE {rule_id('335', 'day', 'ON')}\nIF SYSTEM CLOCKTIME >= 6:00 AM\nAND SYSTEM CLOCKTIME < 11:00 PM\n" in text
    assert "OR " not in text.replace("ABOVE", "").replace("FOR", "")
    assert "AND LINK 330 STATUS = OPEN" in text  # the bypass opens when 335 stops
    assert sorted({s.coordinate for s in slots}) == list(range(sp.dim))
    night = {s.coordinate for s in slots if "NIGHT" in s.rule_id}
    assert all(s.premise == (2 if s.coordinate in night else 3) for s in slots)
    assert all(sum(s.coordinate == c for s in slots) == 2 for c in night)
