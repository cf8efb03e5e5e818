"""Grids init proposes, against hand-computed values (metres)."""

from __future__ import annotations

import pytest

from wdn_control.model.sensors import beside_tank_grids, junction_grids, reachable_pair, tank_grids, through


def test_junction_grid_widens_today_by_half_its_span():
    g = junction_grids(4.0, 6.0)  # span 2 m: step 0.1, middle 5 m
    assert (g.lower.min_m, g.lower.max_m, g.lower.step_m) == (3.0, 5.0, 0.1)
    assert (g.upper.min_m, g.upper.max_m) == (5.0, 7.0)
    big = junction_grids(20.0, 40.0)  # span 20 m > 10 m: step 0.5
    assert big.lower.step_m == 0.5 and (big.lower.min_m, big.upper.max_m) == (10.0, 50.0)
    # today's thresholds stay inside, and nothing goes below 0 m
    t = junction_grids(1.0, 2.0, today=(0.2, 2.9))
    assert t.lower.min_m == 0.2 and t.upper.max_m == pytest.approx(2.9)
    assert junction_grids(0.1, 0.2).lower.min_m == 0.0


def test_tank_grid_is_its_operating_range_inside():
    g = tank_grids(0.03, 9.78)  # Net3 tank 1 (m)
    assert (g.lower.min_m, g.lower.max_m, g.lower.step_m) == (0.1, 9.7, 0.1)
    assert g.upper == g.lower


def test_junction_beside_a_tank_sees_the_tank_range_shifted():
    # Net1: tank 2 holds 30.48-45.72 m; junction 12 reads 45.72 m more
    g = beside_tank_grids(30.48, 45.72, 45.72, (79.29, 88.35), today=(33.528, 42.672))
    assert (g.lower.min_m, g.lower.max_m) == (76.2, pytest.approx(91.4))
    # a junction swinging beyond the shifted range keeps today's range inside
    w = beside_tank_grids(3.0, 5.0, 50.0, (51.0, 60.0))
    assert (w.lower.min_m, w.upper.max_m) == (51.0, 60.0)


def test_grids_pass_through_todays_thresholds():
    # Net6's pump PUMP-3863: ON below 8.65632 m (28.4 ft), OFF above 8.9916 m (29.5 ft), the
    # tank's top level; a 0.1-m grid from 0 has neither, and its top (8.9 m) cuts the OFF off
    g = tank_grids(0.0, 8.9916, pair=(8.65632, 8.9916))
    assert (g.lower.min_m, g.lower.max_m, g.lower.step_m) == (0.05632, 8.95632, 0.1)
    assert (g.upper.min_m, g.upper.max_m) == (0.0916, 8.9916)
    assert 8.65632 in g.lower.values() and 8.9916 in g.upper.values()
    # Net1's tank 2 (100-150 ft): today 110 / 140 ft; inside the range, through both
    n1 = tank_grids(30.48, 45.72, pair=(33.528, 42.672))
    assert (n1.lower.min_m, n1.lower.max_m) == (30.528, 45.628)
    assert (n1.upper.min_m, n1.upper.max_m) == (30.572, 45.672)
    # a junction's grids cover the range around today's pressures, through them, never below 0
    j = junction_grids(1.0, 2.0, pair=(1.23, 1.87))  # span 1 m: lower 0.5-1.5, upper 1.5-2.5
    assert (j.lower.min_m, j.lower.max_m) == (0.43, 1.53)
    assert (j.upper.min_m, j.upper.max_m) == (1.47, 2.57)
    assert through(0.0, 1.0, 0.1, 0.03, outward=True).min_m == 0.03


def test_a_tank_modelled_thousands_of_metres_deep_gets_a_grid_a_site_may_hold():
    """WNTR's conditional_controls_2 has a tank 5000 m deep: at 0.1 m that is 50,001
    levels, which the config reader refuses (MAX_GRID_LEVELS); the step widens to the
    first of 0.2, 0.5, 1, 2, 5, 10 m that keeps the grid within a tenth of it, and a
    grid through today's level still passes through it. Ordinary tanks keep 0.1 m."""
    from wdn_control.model.config.pumps import MAX_GRID_LEVELS

    g = tank_grids(0.0, 5000.0)
    assert g.lower.step_m == 10.0 and (g.lower.max_m - g.lower.min_m) / 10.0 + 1 <= MAX_GRID_LEVELS // 10
    t = tank_grids(0.0, 5000.0, pair=(12.3, 4200.0))
    assert t.lower.step_m == 10.0 and abs((12.3 - t.lower.min_m) / 10.0 % 1) < 1e-9
    assert tank_grids(0.0, 99.0).lower.step_m == 0.1 and tank_grids(0.0, 101.0).lower.step_m == 0.2
    assert junction_grids(0.0, 2000.0).lower.step_m == 5.0  # 2 m: 1,003 levels, over a tenth


def test_a_level_beyond_the_tank_is_moved_to_just_past_its_edge_by_whole_steps():
    """By hand: a tank of 30.48-39.62 m, step 0.1 m. OFF at 42.672 m is 30.52 steps above
    the top: 30 steps down, 39.672 m (0.052 m above the top). ON at 29.0 m is 14.8 steps
    below the bottom: 14 steps up, 30.4 m. A pair within the range is left as it is, and
    so is one whose ON level is above the top (the pump runs whatever the level)."""
    assert reachable_pair((33.528, 42.672), 30.48, 39.624, 0.1) == pytest.approx((33.528, 39.672))
    assert reachable_pair((29.0, 35.0), 30.48, 39.624, 0.1) == pytest.approx((30.4, 35.0))
    assert reachable_pair((33.0, 39.0), 30.48, 39.624, 0.1) == (33.0, 39.0)
    assert reachable_pair((40.0, 41.0), 30.48, 39.624, 0.1) == (40.0, 41.0)
    g = tank_grids(30.48, 39.624, pair=(33.528, 42.672))
    assert g.upper.max_m == pytest.approx(39.672) and g.lower.min_m >= 30.48 - 1e-9
