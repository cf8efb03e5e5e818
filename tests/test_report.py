"""The HTML report, opened in a real headless Chromium: every chart rendered, no script
error, headline numbers equal to run.json, and no network resource referenced."""

from __future__ import annotations

import re

import forkcli
import pytest

from wdn_control.records.run import RunRecord
from wdn_control.report.html import _fmt


@pytest.mark.slow
def test_report_renders_in_chromium(demo_dom, demo_report):
    out, run = demo_report
    dom = demo_dom
    n_sensors = len({t["sensor"] for t in run["best"]["thresholds"]})
    # pump timeline, one per sensor, tanks, tanks over the multi-day check, best seen
    expected = 4 + n_sensors
    assert f'data-charts="{expected}"' in dom
    for i in range(expected):
        block = dom.split(f'id="chart-{i}"', 1)[1].split('class="chart"', 1)[0]
        assert 'class="main-svg"' in block, f"chart {i} has no plotly SVG"
    errors = re.search(r'<pre id="js-errors"[^>]*>(.*?)</pre>', dom, re.S).group(1)
    assert errors.strip() == "", errors
    def shown(i):
        return re.search(rf'<span id="{i}">([^<]*)</span>', dom).group(1)
    assert shown("cost-current") == _fmt(run["baseline"]["cost"])
    assert shown("cost-optimised") == _fmt(run["best"]["cost"])
    assert shown("saving-day") == _fmt(run["savings"]["per_day"])
    assert shown("saving-year") == _fmt(run["savings"]["per_year"], 0)
    assert shown("saving-percent") == _fmt(run["savings"]["percent"], 1)
    # the thresholds table is the SCADA export, row for row
    rows = (out / "scada.csv").read_text().strip().splitlines()[1:]
    table = dom.split('id="thresholds"', 1)[1].split("</table>", 1)[0]
    assert table.count("<tr>") == len(rows) + 1


NETWORK_REF = r"""(?:src|href)\s*=\s*["']?(?:https?:)?//"""


def _markup(text: str) -> str:
    """The page without script bodies (plotly.js holds URL strings it never loads here)."""
    return re.sub(r"<script\b[^>]*>.*?</script>", "<script></script>", text, flags=re.S | re.I)


def test_report_is_self_contained(demo_report):
    out, _ = demo_report
    text = (out / "report.html").read_text()
    assert "<script src" not in text.lower() and "<link" not in text.lower()
    assert not re.search(NETWORK_REF, _markup(text), re.I)
    assert "Plotly.newPlot" in text and len(text) > 1_000_000  # plotly.js is inlined


@pytest.mark.slow
def test_report_stays_self_contained_in_chromium(demo_dom):
    dom = demo_dom  # after the scripts ran
    assert not re.search(NETWORK_REF, _markup(dom), re.I)


@pytest.mark.slow
def test_report_command(demo_report, tmp_path):
    out, _ = demo_report
    target = tmp_path / "r.html"
    r = forkcli.run(["report", "--run", str(out), "--out",
                        str(target), "--unit", "psi"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "psi" in target.read_text()
    bad = forkcli.run(["report", "--run", str(tmp_path / "none")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "no such run folder" in bad.stderr and "Traceback" not in bad.stderr


def test_baseline_and_method_named_as_run(demo_report):
    """A nightly run's baseline is the deployed rules, and a random-search run is not
    called RF-SMBO: the page says what was compared and how it was found."""
    from wdn_control.report.html import render_report

    _, run = demo_report
    page = render_report(RunRecord.from_json(run))
    assert "Current control" in page and "RF-SMBO, ei" in page
    nightly = {**run, "acquisition": "random",
               "baseline": {**run["baseline"], "label": "deployed rules (run 3)"}}
    page = render_report(RunRecord.from_json(nightly))
    assert "Deployed rules (run 3)" in page and "Current control" not in page
    assert "random search, discrete" in page and "RF-SMBO" not in page
