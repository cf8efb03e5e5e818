"""The report decides: the recommendation first, the limits behind "safe", energy and cost
per tariff period with the tariff behind the pump chart, no cloud button, a printable page
and a phone-width page; each checked in a real headless Chromium (and the PDF's text with
poppler's pdftotext) against numbers obtained independently of the report's code."""

from __future__ import annotations

import base64
import gzip
import json
import os
import re
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import wntr
from conftest import NET3_INP, REQUIRE_BROWSER, dump_dom, site_text
from test_report import _markup

from wdn_control.errors import ConfigError
from wdn_control.export.scada import scada_frame
from wdn_control.model.config import load_config
from wdn_control.records.run import RunRecord
from wdn_control.report.economics import contrast_ratio, period_breakdown, saving_range
from wdn_control.report.html import PLOTLY_CONFIG, _fmt, render_report
from wdn_control.simulation.delivery import delivered_m3

LAYOUT_JS = Path(__file__).with_name("report_layout.js")


def _record(run: dict, **changes) -> RunRecord:
    return replace(RunRecord.from_json(run), **changes)


def _text(fragment: str) -> str:
    """Visible text of an HTML fragment (tags dropped, entities of the page's own kind)."""
    t = re.sub(r"<[^>]+>", " ", fragment)
    return re.sub(r"\s+", " ", t.replace("&amp;", "&").replace("&lt;", "<").replace("&gt;", ">")).strip()


def _table_rows(dom: str, tid: str) -> list[list[str]]:
    table = dom.split(f'id="{tid}"', 1)[1].split("</table>", 1)[0]
    body = table.split("<tbody>", 1)[1]
    return [[_text(c) for c in re.findall(r"<td[^>]*>(.*?)</td>", r, re.S)]
            for r in re.findall(r"<tr>(.*?)</tr>", body, re.S)]


# -- in the browser --------------------------------------------------------------------------
@pytest.mark.slow
def test_recommendation_limits_periods_and_tariff_in_dom(demo_dom, demo_report, demo_site):
    out, run = demo_report
    dom = demo_dom
    # the first thing on the page is the decision, with the night it is valid from
    first = dom.split("<main>", 1)[1]
    assert first.lstrip().startswith('<div class="decision ok" id="recommendation"')
    rec = _text(first.split("</div>", 1)[0])
    assert rec.startswith("Recommendation: DEPLOY"), rec
    # a run of optimize deployed nothing itself: the hint is what to load back, no command
    assert f"valid from {run['created_at'][:10]}" in rec and "go back, load the control" in rec
    # the limits, from the site's own [feasibility] table
    f = demo_site.cfg.feasibility
    limits = _table_rows(dom, "limits")
    assert limits[0][1].startswith(f"≥ {f.service_pressure_m:.1f} m")
    # calibrated: min(start, today's end) less the tolerance, as the check applies it
    assert limits[1][1] == f"≥ (start, or today's end if lower) − {f.tank_end_tolerance_m:.2f} m"
    assert limits[2][1] == f"≥ minimum + {f.tank_min_margin_m:.2f} m"
    assert limits[3][1] == f"≤ {f.max_starts_per_day}"
    # ... beside the closest the rules came: the lowest pressure of every scenario
    low = min(s["min_pressure"]["value_m"] for s in run["best"]["per_scenario"])
    assert limits[0][2] == f"{low:.2f} m"
    # per tariff period: one row per price, and the whole day is what the simulator
    # charged on the reference day (EPANET's own sum, not the report's arithmetic)
    rows = _table_rows(dom, "periods")
    prices = sorted({b["price"] for b in run["tariff"]["blocks"]})
    assert [float(r[1]) for r in rows[:-1]] == prices
    day = rows[-1]
    for col, res in ((4, run["baseline"]), (5, run["best"])):
        assert day[col] == _fmt(res["per_scenario"][0]["energy_cost"])
        assert abs(sum(float(r[col].replace(",", "")) for r in rows[:-1])
                   - res["per_scenario"][0]["energy_cost"]) < 0.03
    assert day[3] == _fmt(run["best"]["per_scenario"][0]["energy_kwh"], 0)
    # the tariff is a trace of the pump chart (its legend entry is in the chart's SVG)
    pump_chart = dom.split('id="chart-0"', 1)[1].split('class="chart"', 1)[0]
    assert 'class="main-svg"' in pump_chart and "tariff, EUR/kWh" in pump_chart
    assert ">ON<" in pump_chart and ">OFF<" in pump_chart  # lanes labelled
    # the multi-day check, as run.json has it, with its tank chart
    md = _table_rows(dom, "multiday")
    assert md[0] == ["mean daily cost", f"{_fmt(run['multiday']['baseline_mean_cost'])} EUR",
                     f"{_fmt(run['multiday']['best_mean_cost'])} EUR"]
    m = run["multiday"]
    assert md[1] == ["of which stored water at the end, per day",
                     f"{m['baseline_storage_value'] / 7:+,.2f} EUR", f"{m['best_storage_value'] / 7:+,.2f} EUR"]
    assert md[2] == ["day 1 energy cost", f"{_fmt(m['baseline_daily_cost'][0])} EUR", f"{_fmt(m['best_daily_cost'][0])} EUR"]
    assert len(md) == 2 + m["days"] + len(m["drift_m_per_day"])
    assert f"<h3>Tank levels over {run['multiday']['days']} consecutive days" in dom
    # the costs are storage-fair, and the page says so with the energy bills beside them
    st = _table_rows(dom, "storage")
    assert [r[0] for r in st] == ["1", "2", "3", "all tanks"]
    assert st[-1][4:6] == [f"{run['baseline']['storage_value']:+,.2f}", f"{run['best']['storage_value']:+,.2f}"]
    assert (f"{_fmt(run['baseline']['energy_cost'])} → {_fmt(run['best']['energy_cost'])}"
            in _text(dom.split('id="storage-fair"', 1)[1].split("</p>", 1)[0]))
    assert run["baseline"]["cost"] == pytest.approx(run["baseline"]["energy_cost"] + run["baseline"]["storage_value"],
                                                    abs=1e-4)
    # synthetic demand flagged; every chart has a text alternative and a summary
    assert 'id="synthetic"' in dom
    n = dom.count('class="chart"')
    assert dom.count('role="img" aria-label="') == n and dom.count('class="summary"') == n
    assert dom.count("<caption>") == dom.count("<table")


@pytest.mark.slow
def test_held_night_offers_nothing_to_load(chromium, demo_report, tmp_path):
    """A night the gate held: no thresholds table "to load", HELD where it would be, the
    rules in force listed instead, and the candidate's cards shown as held."""
    from wdn_control.records.run import GateRecord

    _, run = demo_report
    deployed = RunRecord.from_json(run).best
    rec = _record(run, gate=GateRecord(False, "7-day check: 232.07 against 229.21 EUR/day", 7),
                  baseline=replace(RunRecord.from_json(run).baseline, label="deployed rules (run 6)",
                                   thresholds=deployed.thresholds))
    page = tmp_path / "held.html"
    page.write_text(render_report(rec), encoding="utf-8")
    dom = dump_dom(chromium, page, tmp_path)
    assert 'id="thresholds"' not in dom and "what the operator loads" not in dom
    assert "HELD: nothing to load" in _text(dom.split('id="held"', 1)[1].split("</p>", 1)[0] + "</p>") \
        or "HELD: nothing to load" in _text(dom)
    kept = _table_rows(dom, "in-force")
    assert [r[0] for r in kept] == [t.pump for t in deployed.thresholds]
    assert [float(r[5]) for r in kept] == pytest.approx([t.on_below_m for t in deployed.thresholds], abs=1e-4)
    cards = _text(dom.split('class="cards"', 1)[1].split("</div></div></div>", 1)[0])
    assert "Held candidate (not deployed)" in cards and "Saving per day if deployed (held)" in cards
    assert 'class="v good"' not in dom.split('class="cards"', 1)[1].split("<h2", 1)[0]


@pytest.mark.slow
def test_no_element_offers_sending_to_a_cloud(demo_dom):
    dom = _markup(demo_dom)
    # the toolbar is there (the check could not pass on a page without it) ...
    assert dom.count('data-title="Download plot as a PNG"') >= 4
    # ... and offers neither plotly's cloud export nor a link to its chart studio
    for word in ("cloud", "chart studio", "chart-studio", "plot.ly", "share", "edit chart"):
        assert word not in dom.lower(), word
    assert PLOTLY_CONFIG["showSendToCloud"] is False and PLOTLY_CONFIG["displaylogo"] is False


def _pdftotext() -> str:
    exe = shutil.which("pdftotext")
    if exe is None:
        why = "no pdftotext (apt-get install poppler-utils): the printed report is not read"
        if os.environ.get(REQUIRE_BROWSER) == "1":
            pytest.fail(why, pytrace=False)
        pytest.skip(why)
    return exe


@pytest.mark.slow
def test_printed_thresholds_table_keeps_its_last_column(chromium, demo_report, tmp_path):
    pdftotext = _pdftotext()
    out, run = demo_report
    pdf = tmp_path / "report.pdf"
    r = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--no-pdf-header-footer",
                        f"--user-data-dir={tmp_path / 'chrome'}", "--virtual-time-budget=10000",
                        f"--print-to-pdf={pdf}", (out / "report.html").as_uri()],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0 and pdf.is_file(), r.stderr[-2000:]
    text = subprocess.run([pdftotext, "-layout", str(pdf), "-"], capture_output=True, text=True,
                          check=True).stdout
    pages = text.split("\f")
    page = next(p for p in pages if "Thresholds as exported" in p)
    table = page.split("Thresholds as exported", 1)[1]
    header = table.splitlines()[2]
    assert header.rstrip().endswith("currency"), header  # the last column, not cut
    rows = [ln for ln in table.splitlines() if ln.startswith(run["site"])]
    n = len(run["best"]["thresholds"])
    assert len(rows) == n and all(ln.rstrip().endswith(run["currency"]) for ln in rows), rows
    # whole: the table is on one page, and the toolbars do not print
    assert sum("Thresholds as exported" in p for p in pages) == 1
    assert "Download plot" not in text


@pytest.mark.slow
def test_phone_width_hides_no_column_and_cuts_no_chart_title(chromium, demo_report, tmp_path):
    """At 390 CSS px (the report in a 390-px frame: headless windows are at least 500 px
    wide), every table column is there (scrolling inside its wrapper if it is wider) and
    every chart title and chart fits the screen; the screenshot is docs/report_deployed_390.png."""
    out, _ = demo_report
    page = tmp_path / "report.html"
    page.write_text((out / "report.html").read_text().replace(
        "</body>", f"<script>{LAYOUT_JS.read_text()}</script></body>"))
    frame = tmp_path / "frame.html"
    frame.write_text("<!DOCTYPE html><html><body style='margin:0'><iframe src='report.html' "
                     "style='border:0;width:390px;height:2400px;display:block'></iframe>"
                     "<pre id='layout'></pre><script>addEventListener('message',function(e){"
                     "document.getElementById('layout').textContent=e.data;});</script></body></html>")
    dom = dump_dom(chromium, frame, tmp_path, "--window-size=390,2400")
    facts = json.loads(_text(dom.split('<pre id="layout">', 1)[1].split("</pre>", 1)[0]))
    vw = facts["viewport"]
    assert 360 <= vw <= 390 and facts["page"] <= vw  # the page itself never scrolls sideways
    assert len(facts["tables"]) >= 8
    for t in facts["tables"]:
        assert t["hidden"] == 0, t
        assert t["fits"] or t["scrolls"], t
        assert t["wrapRight"] <= vw, t
    assert len(facts["titles"]) >= 4
    for h in facts["titles"]:
        assert not h["cut"] and h["left"] >= 0 and h["right"] <= vw, h
    assert facts["svgs"] and max(facts["svgs"]) <= vw


# -- the page's content, without a browser ---------------------------------------------------
def test_plotly_is_inlined_compressed_and_intact(demo_report):
    from plotly.offline import get_plotlyjs

    out, _ = demo_report
    text = (out / "report.html").read_text()
    blob = re.search(r"<script type='application/octet-stream' id='plotly-gz'>([^<]*)</script>", text).group(1)
    assert gzip.decompress(base64.b64decode(blob)).decode() == get_plotlyjs()
    assert len(text.encode()) < 0.5 * len(get_plotlyjs().encode())  # under half of plotly.js alone


def test_line_colours_have_contrast_and_styles(demo_report):
    assert abs(contrast_ratio("#767676") - 4.54) < 0.01  # WCAG's reference grey
    assert abs(contrast_ratio("#000000") - 21.0) < 1e-9
    out, _ = demo_report
    text = (out / "report.html").read_text()
    figs = [json.loads(m) for m in re.findall(r"<script type='application/json' data-figure='[^']+'>(.*?)</script>",
                                              text, re.S)]
    lines = [tr["line"] for f in figs for tr in f["data"] if tr.get("line", {}).get("color")]
    assert len(lines) > 10
    for ln in lines:
        assert contrast_ratio(ln["color"]) >= 3.0, ln
    # current and optimised differ by line style, not only by colour
    pumps = figs[0]["data"]
    assert {t["line"].get("dash") for t in pumps if "current" in t["name"]} == {"dot"}
    assert {t["line"].get("dash") for t in pumps if "optimised" in t["name"]} == {"solid"}


def test_saving_per_year_is_a_range_over_the_scenarios(demo_report):
    _, run = demo_report
    page = render_report(RunRecord.from_json(run))
    s = [b["cost"] - o["cost"] for b, o in zip(run["baseline"]["per_scenario"], run["best"]["per_scenario"])]
    shown = re.search(r"<span id='saving-year-range'>([^<]*)</span>", page).group(1)
    assert shown == f"{_fmt(365 * min(s), 0)} – {_fmt(365 * max(s), 0)}"
    w = [b["weight"] for b in run["baseline"]["per_scenario"]]
    rng = saving_range(RunRecord.from_json(run).baseline, RunRecord.from_json(run).best)
    assert abs(rng.per_year - 365 * np.dot(s, w) / sum(w)) < 1e-6
    assert abs(rng.mean_day - run["savings"]["per_day"]) < 1e-3  # the objective is the weighted mean


def test_period_breakdown_by_hand():
    """Two pumps, a step across a block edge: 2 kW from 06:00 to 08:00 at 0.1 then 0.3."""
    tariff = {"blocks": [{"start": "00:00", "end": "07:00", "price": 0.1},
                         {"start": "07:00", "end": "24:00", "price": 0.3}], "start_clock_s": 0}
    trace = {"times_s": [0, 6 * 3600, 8 * 3600, 86400],
             "pump_kw": {"a": [0.0, 1.5, 0.0, 0.0], "b": [0.0, 0.5, 0.0, 0.0]}}
    cheap, dear = period_breakdown(trace, tariff)
    assert (cheap.kwh, dear.kwh) == (2.0, 2.0) and abs(cheap.cost - 0.2) < 1e-12 and abs(dear.cost - 0.6) < 1e-12
    # a simulation that starts at 22:00 clock time: 0-1 h is 22:00-23:00 (dear)
    shifted = period_breakdown({"times_s": [0, 3600, 86400], "pump_kw": {"a": [1.0, 0.0, 0.0]}},
                               {**tariff, "start_clock_s": 22 * 3600})
    assert shifted[1].kwh == 1.0 and shifted[0].kwh == 0.0
    # one step held for two whole days (1 kW), started at 05:00: each day 7 h cheap and
    # 17 h dear, whichever day an edge falls in
    two = period_breakdown({"times_s": [0, 2 * 86400], "pump_kw": {"a": [1.0, 0.0]}},
                           {**tariff, "start_clock_s": 5 * 3600})
    assert abs(two[0].kwh - 7.0) < 1e-9 and abs(two[1].kwh - 17.0) < 1e-9
    # a 10-s trace of a day (8,640 steps) splits as its hourly equivalent
    fine = period_breakdown({"times_s": list(range(0, 86401, 10)),
                             "pump_kw": {"a": [1.0 if 5 * 360 <= k < 9 * 360 else 0.0 for k in range(8641)]}},
                            tariff)
    assert abs(fine[0].kwh - 2.0) < 1e-9 and abs(fine[1].kwh - 2.0) < 1e-9


def test_valid_from_is_the_night(demo_report):
    _, run = demo_report
    rec = _record(run, created_at="2026-12-13T23:05:00Z", night="2026-12-14")
    assert set(scada_frame(rec, "m")["valid_from"]) == {"2026-12-14"}
    page = render_report(rec)
    assert "valid from 2026-12-14" in page
    plain = _record(run, created_at="2026-12-13T23:05:00Z", night="")
    assert set(scada_frame(plain, "m")["valid_from"]) == {"2026-12-13"}


def test_hold_and_trend_and_co2(demo_report):
    from wdn_control.records.run import GateRecord

    _, run = demo_report
    rec = _record(run, gate=GateRecord(False, "kept the deployed rules: not cheaper by 1 %", 7),
                  trend=({"night": "2026-12-12", "run_id": 5, "baseline_cost": 500.0, "best_cost": 400.0,
                          "gate_passed": True},),
                  tariff={**run["tariff"], "co2_kg_per_kwh": 0.25}, synthetic_demand=False)
    page = render_report(rec)
    assert "<strong>Recommendation: HOLD</strong>" in page and "not cheaper by 1 %" in page
    assert "id='synthetic'" not in page
    trend = page.split("id='trend'", 1)[1].split("</table>", 1)[0]
    assert "2026-12-12" in trend and "100.00" in trend and "tonight" in trend
    co2 = re.search(r"<span id='co2-avoided'>([^<]*)</span>", page).group(1)
    assert co2 == _fmt((run["baseline"]["energy_kwh"] - run["best"]["energy_kwh"]) * 0.25, 0)


def test_delivered_volume_matches_wntr(tmp_path):
    """The day's delivered volume equals the junction demands EPANET computes (WNTR's
    EpanetSimulator, hourly: Net3's pattern step) summed over the day."""
    wn = wntr.network.WaterNetworkModel(str(NET3_INP))
    wn.options.time.duration = 86400
    res = wntr.sim.EpanetSimulator(wn).run_sim(file_prefix=str(tmp_path / "x"))
    d = res.node["demand"][wn.junction_name_list]
    want = float(d[d.index < 86400].sum().sum() * 3600)
    got = delivered_m3(NET3_INP, {"ref": {}})["ref"]
    assert abs(got - want) / want < 1e-4, (got, want)
    # a scenario that doubles pattern 1 adds exactly that pattern's volume again
    p1 = wn.get_pattern("1").multipliers
    twice = delivered_m3(NET3_INP, {"x": {"1": [2 * v for v in p1]}})["x"]
    base1 = sum(dm.base_value for _, j in wn.junctions() for dm in j.demand_timeseries_list
                if dm.pattern_name == "1")
    assert abs(twice - got - base1 * sum(p1) * 3600) < 1e-6 * got


def test_config_keys_co2_and_synthetic(tmp_path):
    p = tmp_path / "site.toml"
    p.write_text(site_text(("demand_charge = 0.0", "demand_charge = 0.0\nco2_kg_per_kwh = 0.25")))
    cfg = load_config(p)
    assert cfg.tariff.co2_kg_per_kwh == 0.25 and cfg.demand.synthetic is True
    p.write_text(site_text(("demand_charge = 0.0", "demand_charge = 0.0\nco2_kg_per_kwh = -1")))
    with pytest.raises(ConfigError, match=r"co2_kg_per_kwh.*>= 0"):
        load_config(p)
    p.write_text(site_text(("synthetic = true", 'synthetic = "yes"')))
    with pytest.raises(ConfigError, match=r"synthetic.*true or false"):
        load_config(p)


def test_saving_split_by_hand(demo_report):
    """100 kWh at 0.10 and 100 at 0.20 (30.00) against 150 at 0.10 and 20 at 0.20
    (19.00): 11.00 saved; 30 kWh fewer at the mean price 0.15 is 4.50, the timing 6.50.
    The report says it in words computed from the run, not a fixed sentence."""
    from wdn_control.report.economics import Period, PeriodUse, saving_split

    cheap, dear = Period(0.10, ((0, 7 * 3600),)), Period(0.20, ((7 * 3600, 86400),))
    s = saving_split([PeriodUse(cheap, 100, 10.0), PeriodUse(dear, 100, 20.0)],
                     [PeriodUse(cheap, 150, 15.0), PeriodUse(dear, 20, 4.0)])
    assert (s.saving, s.energy, s.timing) == pytest.approx((11.0, 4.5, 6.5))
    _, run = demo_report
    page = render_report(RunRecord.from_json(run))
    assert "moving pumping into cheaper hours" not in page
    story = _text(page.split("id='saving-split'>", 1)[1].split("</p>", 1)[0])
    assert "kWh" in story and ("cheaper hours" in story or "dearer hours" in story or "no gain" in story)


PAYLOAD = ("<img src=x onerror=\"document.title='pwned'\"><script>document.title='pwned'</script>"
           "<b>bold</b>")
TEXT_KEYS = {"site", "network", "currency", "label", "name", "reason", "improved_reason",
             "objective", "optimizer", "message", "subject", "valid_from", "night"}


def _poisoned(v, key=""):
    """Every text field of a run.json with the payload appended (keys left alone)."""
    if isinstance(v, dict):
        return {k: _poisoned(x, k) for k, x in v.items()}
    if isinstance(v, list):
        return [_poisoned(x, key) for x in v]
    return v + PAYLOAD if isinstance(v, str) and key in TEXT_KEYS else v


@pytest.mark.slow
def test_a_payload_in_every_text_field_never_runs(chromium, demo_report, tmp_path):
    """The site, network, currency, labels, scenario names, reasons and messages of a run
    all carry an <img onerror> and a <script>: in Chromium nothing runs (the title stays,
    no payload element exists), and the text is shown as text."""
    from wdn_control.records.run import GateRecord

    _, run = demo_report
    rec = replace(RunRecord.from_json(_poisoned(run)), gate=GateRecord(False, "held" + PAYLOAD, 3),
                  trend=({"night": "2026-12-12" + PAYLOAD, "run_id": 2, "baseline_cost": 500.0,
                          "best_cost": 400.0, "gate_passed": True},))
    assert PAYLOAD in rec.currency and PAYLOAD in rec.site and PAYLOAD in rec.baseline.label
    page = tmp_path / "poisoned.html"
    page.write_text(render_report(rec), encoding="utf-8")
    dom = dump_dom(chromium, page, tmp_path)
    title = re.search(r"<title>(.*?)</title>", dom, re.S).group(1)
    assert "pwned" not in title.replace("document.title='pwned'", "")
    assert '<img src="x"' not in dom and "<script>document.title" not in dom
    assert "&lt;img src=x" in dom  # shown as text


def test_one_table_labels_every_cost_against_the_headline(demo_report):
    """The headline (the gate's figure, scada.csv's expected cost), the energy bill, the
    stored water, the reference day, the 7-day mean and the year, each with its label, as
    run.json holds them."""
    from wdn_control.export.scada import scada_frame

    _, run = demo_report
    rec = RunRecord.from_json(run)
    page = render_report(rec)
    table = page.split("id='figures'", 1)[1].split("</table>", 1)[0]
    rows = [[_text(c) for c in re.findall(r"<td[^>]*>(.*?)</td>", r, re.S)]
            for r in re.findall(r"<tr>(.*?)</tr>", table.split("<tbody>", 1)[1], re.S)]
    by = {r[0].split(" (")[0].split(":")[0]: r for r in rows}
    head = by["the headline"]
    assert head[1:3] == [_fmt(run["baseline"]["cost"]), _fmt(run["best"]["cost"])]
    assert float(head[2]) == pytest.approx(scada_frame(rec, "m")["expected_cost_per_day"].iloc[0], abs=0.006)
    assert by["of which the energy bill"][1:3] == [_fmt(run["baseline"]["energy_cost"]),
                                                   _fmt(run["best"]["energy_cost"])]
    md = run["multiday"]
    week = next(r for r in rows if r[0].startswith("mean day of the 7-day check"))
    assert week[1:3] == [_fmt(md["baseline_mean_cost"]), _fmt(md["best_mean_cost"])]
    year = next(r for r in rows if r[0].startswith("per year"))
    assert year[3] == _fmt(run["savings"]["per_year"], 0)
    assert "365 × the saving per day above" in page


def test_pump_use_table_is_the_days_record(demo_report):
    """Hours on, kWh and energy cost per pump on the reference day, before and after, as
    the run's day detail has them (the simulator's own per-pump sums)."""
    _, run = demo_report
    page = render_report(RunRecord.from_json(run))
    table = page.split("id='pump-use'", 1)[1].split("</table>", 1)[0]
    rows = [[_text(c) for c in re.findall(r"<td[^>]*>(.*?)</td>", r, re.S)]
            for r in re.findall(r"<tr>(.*?)</tr>", table.split("<tbody>", 1)[1], re.S)]
    for r in rows:
        b = next(p for p in run["baseline"]["per_scenario"][0]["pumps"] if p["pump"] == r[0])
        o = next(p for p in run["best"]["per_scenario"][0]["pumps"] if p["pump"] == r[0])
        assert r[1:] == [_fmt(b["hours_on"], 1), _fmt(o["hours_on"], 1), _fmt(b["energy_kwh"], 0),
                         _fmt(o["energy_kwh"], 0), _fmt(b["cost"]), _fmt(o["cost"])]
    assert {r[0] for r in rows} == {p["pump"] for p in run["best"]["per_scenario"][0]["pumps"]}


def _strings(v, key=""):
    """Every (key, string) of a figure's JSON."""
    if isinstance(v, dict):
        for k, x in v.items():
            yield from _strings(x, k)
    elif isinstance(v, list):
        for x in v:
            yield from _strings(x, key)
    elif isinstance(v, str):
        yield key, v


def test_ids_and_labels_reach_the_charts_as_text_not_plotly_markup(demo_report):
    """plotly renders <b>, <br>, <a href> in trace names, axis titles and annotations
    (its "pseudo-HTML"): a pump or tank id, a label or a currency written so must reach it
    escaped, to be shown as written. Here every text field of a run, the pump and tank ids
    too, carries the payload and ``<b>``."""
    _, run = demo_report
    ids = ({t["pump"] for t in run["best"]["thresholds"]}
           | {t["tank"] for t in run["baseline"]["per_scenario"][0]["tanks"]})
    text = json.dumps(_poisoned(run))
    for i in ids:  # the ids, wherever they are, keys of the traces included
        text = text.replace(json.dumps(i), json.dumps(i + PAYLOAD))
    page = render_report(RunRecord.from_json(json.loads(text)))
    figs = [json.loads(m) for m in re.findall(
        r"<script type='application/json' data-figure='chart-\d+'>(.*?)</script>", page, re.S)]
    assert len(figs) >= 4
    texts = [(k, v) for f in figs for k, v in _strings(f) if k in ("name", "text", "ticktext")]
    poisoned = [v for _, v in texts if "pwned" in v]
    assert any("pump 10" in v for v in poisoned) and any("tank 1" in v for v in poisoned)
    assert any(k == "text" for k, v in texts if "pwned" in v)  # an annotation or a title
    for _, v in texts:
        assert "<" not in v and ">" not in v, v
    assert any("&lt;b&gt;" in v for v in poisoned)
