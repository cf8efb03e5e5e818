"""Rules an operator can run: every pump keeps a switching band (``on_below + band <=
off_above``) in every point ever proposed, in both modes, by construction."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import site_text
from hypothesis import given, settings
from hypothesis import strategies as st

from wdn_control.errors import ConfigError
from wdn_control.model.config import BAND_STEPS, Grid, Period, PumpControl, load_config
from wdn_control.model.problem import ThresholdSpace
from wdn_control.optimize.maximizer import FocusSearch, LocalSearch
from wdn_control.optimize.methods import TrustRegion, make_optimizer
from wdn_control.optimize.optimizer import Trial
from wdn_control.optimize.space import SearchSpace

DAY = (Period("day", 6 * 3600, 23 * 3600), Period("night", 23 * 3600, 6 * 3600))
SLACK = 1e-6  # grid levels such as 5.3 - 4.8 are 0.49999999 m


def banded_space(band_a: float, band_b: float) -> ThresholdSpace:
    """Two pumps whose grids overlap, so that the band binds."""
    return ThresholdSpace((PumpControl("A", "s1", DAY, Grid(2.0, 6.0, 0.5), Grid(3.0, 7.0, 0.5), (), band_a),
                           PumpControl("B", "s2", DAY, Grid(10.0, 14.0, 0.25), Grid(11.0, 15.0, 0.25), (), band_b)))


def bands_kept(space: ThresholdSpace, x: np.ndarray, bands: tuple[float, ...]) -> bool:
    """The band of each pair, checked by hand (pairs: A day, A night, B day, B night)."""
    want = np.repeat(np.maximum(bands, 0.01), 2)
    return bool(np.all(x[space.tau:] - x[:space.tau] >= want - SLACK))


band_a = st.sampled_from([0.0, 0.5, 1.0, 2.5, 4.0])  # A's grids allow at most 7 - 2 = 5 m
band_b = st.floats(0.0, 4.5, allow_nan=False)


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), discrete=st.booleans(), a=band_a, b=band_b,
       acq=st.sampled_from(["ei", "lcb", "random"]), method=st.sampled_from(["paper", "constrained"]))
def test_every_proposal_keeps_the_band(seed, discrete, a, b, acq, method):
    space = SearchSpace(banded_space(a, b), discrete)
    # the band holds by construction: a small forest proposes as validly as the default one
    knobs = {} if acq == "random" else dict(focus=FocusSearch(60, 2, 2), local=LocalSearch(3, 40),
                                            trust=TrustRegion(points=60), n_trees=10)
    opt = make_optimizer(space, acq, seed, 6, method=method, **knobs)
    for _ in range(12):
        p = opt.ask()
        assert bands_kept(space.space, p.x, (a, b)), (p.x, a, b)
        assert space.space.satisfies_c2(p.x) and space.space.in_bounds(p.x)
        if discrete:
            assert space.space.on_grid(p.x)
        gap = p.x[4:] - p.x[:4]
        opt.tell(Trial(tuple(p.x), float(np.sum((p.x - 5.0) ** 2) / 10 + np.sum(1 / gap)), bool(np.all(gap > 1.2)),
                       p.phase, margin=float(np.min(gap) - 1.2)))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), discrete=st.booleans(), a=band_a, b=band_b)
def test_samples_repairs_and_neighbours_keep_the_band(seed, discrete, a, b):
    space = SearchSpace(banded_space(a, b), discrete)
    rng = np.random.default_rng(seed)
    pts = [*space.lhs(30, rng), *space.uniform(30, rng)]
    raw = space.space.lower_bounds + rng.random((30, 8)) * (space.space.upper_bounds - space.space.lower_bounds)
    pts += [space.repair(x) for x in raw]  # any point of the box, e.g. a warm start
    pts += list(space.neighbours(np.array(pts[:3]), 20, rng))
    for x in pts:
        assert bands_kept(space.space, x, (a, b)) and space.valid(x), (x, a, b)


@pytest.mark.parametrize("discrete", [True, False])
def test_repair_by_hand(discrete):
    """Rows repaired at once, against values worked out by hand on A's grids (lower 2-6 m,
    upper 3-7 m, 0.5-m steps): a pair is put on the grid, then its upper threshold is
    raised to the band above the lower one, or, when that is above the grid, the pair
    goes to the top; B's pairs are valid and stay (snapped to B's 0.25-m grid)."""
    b_ok = [10.0, 10.0, 12.0, 12.0]  # B day/night lower, then upper: 2 m apart
    rows = np.array([
        [4.3, 6.0, *b_ok[:2], 4.8, 6.2, *b_ok[2:]],  # A day 4.3/4.8, A night 6.0/6.2
        [1.0, 2.4, *b_ok[:2], 9.0, 2.0, *b_ok[2:]],  # outside the box: clipped first
    ])
    space = SearchSpace(banded_space(1.0, 0.5), discrete)
    got = space.repair_rows(rows)
    if discrete:  # 4.3 -> 4.5, 4.8 -> 5.0 -> 5.5 (band 1 m); 6.0/6.2 -> 6.0/6.0 -> 7.0
        want = [[4.5, 6.0, 10.0, 10.0, 5.5, 7.0, 12.0, 12.0],
                [2.0, 2.5, 10.0, 10.0, 7.0, 3.5, 12.0, 12.0]]
    else:  # 4.8 -> 4.3 + 1 = 5.3; 6.2 -> 7.0 (6.0 + 1 is the top)
        want = [[4.3, 6.0, 10.0, 10.0, 5.3, 7.0, 12.0, 12.0],
                [2.0, 2.4, 10.0, 10.0, 7.0, 3.4, 12.0, 12.0]]
    np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_array_equal(space.repair(rows[0]), got[0])  # one point: the same
    # a band that does not fit above the lower threshold: the pair goes to the top
    wide = SearchSpace(banded_space(2.5, 0.5), discrete)
    x = wide.repair(np.array([6.0, 2.0, 10.0, 10.0, 6.0, 5.0, 12.0, 12.0]))
    np.testing.assert_allclose(x[[0, 4]], [4.5, 7.0], atol=1e-9)  # 7.0 - 2.5, on the grid


def test_satisfies_c2_is_the_band():
    sp = banded_space(1.0, 0.5)
    x = np.array([4.0, 4.0, 12.0, 12.0, 5.0, 5.0, 12.5, 12.5])
    assert sp.satisfies_c2(x)
    x[4] = 4.5  # A/day: 4.0 -> 4.5 is a 0.5-m band, below A's 1.0 m
    assert not sp.satisfies_c2(x) and sp.satisfies_c2(x, band=False)
    assert sp.vector_of(dict(zip(sp.names, x))) is not None  # deployed rules read as they are


def test_default_band_and_a_band_that_does_not_fit(tmp_path):
    p = tmp_path / "site.toml"
    p.write_text(site_text())
    cfg = load_config(p)
    # the demo's grids step 0.1 m: the default band is 5 steps, 0.5 m
    assert [pc.min_band_m for pc in cfg.pumps] == [pytest.approx(BAND_STEPS * 0.1)] * 2
    p.write_text(site_text(('id = "335"', 'id = "335"\nmin_band_m = 1.5')))
    assert load_config(p).pumps[1].min_band_m == 1.5
    p.write_text(site_text(('id = "335"', 'id = "335"\nmin_band_m = 7.5')))  # 2.0 + 7.5 > 9.0
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert "[[pumps]][2] min_band_m" in msg and "at most 7" in msg, msg


@pytest.mark.slow
def test_report_shows_bands_and_starts(demo_report):
    import json
    import re

    from wdn_control.records.run import RunRecord
    from wdn_control.report.html import render_report

    out, run = demo_report
    assert run["limits"]["min_band_m"] == {"10": pytest.approx(0.5), "335": pytest.approx(0.5)}
    for t in run["best"]["thresholds"]:  # the demo's learned rules keep the band
        assert t["off_above_m"] - t["on_below_m"] >= 0.5 - SLACK
    page = render_report(RunRecord.from_json(json.loads((out / "run.json").read_text())))
    table = page.split("id='bands'", 1)[1].split("</table>", 1)[0]
    rows = re.findall(r"<tr>(.*?)</tr>", table.split("<tbody>", 1)[1])
    assert len(rows) == 2 and "≥ 0.50 m" in rows[0]
    starts = max(q["starts"] for s in run["best"]["per_scenario"] for q in s["pumps"] if q["pump"] == "10")
    assert f"<td class=n>{starts}</td>" in rows[0]
