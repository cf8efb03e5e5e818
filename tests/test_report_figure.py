"""The report's plain figures write what plotly's own figure objects write, key for key."""

from __future__ import annotations

import json
import math

import numpy as np
import plotly.graph_objects as go
import plotly.io as pio

from wdn_control.report.figure import Figure
from wdn_control.report.html import Chart, _chart_html, _inert


def _plotly(fig: go.Figure) -> dict:
    d = json.loads(pio.to_json(fig, validate=False))
    d["layout"].pop("template", None)  # plotly's default; the report sets its own
    return d


def test_a_plain_figure_is_plotlys_figure_json():
    g, f = go.Figure(), Figure()
    g.add_trace(go.Scatter(x=[0, 1.5, 3], y=[2.0, None, 4.25], mode="lines", name="pump 1, optimised",
                           line=dict(color="#0072B2", dash="dot", width=2)))
    f.add_trace(x=[0, 1.5, 3], y=[2.0, None, 4.25], mode="lines", name="pump 1, optimised",
                line=dict(color="#0072B2", dash="dot", width=2))
    g.add_trace(go.Scatter(x=[0, 24], y=[0.1, 0.1], yaxis="y2", showlegend=False, mode="lines"))
    f.add_trace(x=[0, 24], y=[0.1, 0.1], yaxis="y2", showlegend=False, mode="lines")
    g.add_hline(y=7.5, line_dash="dash", line_color="#000000", annotation_text="current control")
    f.add_hline(7.5, dash="dash", color="#000000", text="current control")
    g.add_vline(x=10, line_dash="dot", line_color="#555")
    f.add_vline(10, dash="dot", color="#555")
    g.add_shape(type="rect", x0=0, x1=7, y0=0, y1=0.1, xref="x", yref="y2", fillcolor="rgba(1,2,3,0.2)",
                line_width=0, layer="below")
    f.add_shape(type="rect", x0=0, x1=7, y0=0, y1=0.1, xref="x", yref="y2", fillcolor="rgba(1,2,3,0.2)",
                line=dict(width=0), layer="below")
    # update_layout merges: a title set apart from its axis's range, a margin replaced key by key
    g.update_layout(height=320, margin=dict(l=56, r=16), xaxis_title="hour of the day", yaxis_title="m")
    f.update_layout(height=320, margin=dict(l=56, r=16), xaxis=dict(title=dict(text="hour of the day")),
                    yaxis=dict(title=dict(text="m")))
    g.update_xaxes(range=[0, 24], dtick=3)
    f.update_layout(xaxis=dict(range=[0, 24], dtick=3))
    g.update_layout(margin=dict(l=44), yaxis2=dict(overlaying="y", side="right", title="EUR/kWh"))
    f.update_layout(margin=dict(l=44), yaxis2=dict(overlaying="y", side="right", title=dict(text="EUR/kWh")))
    assert f.to_dict() == _plotly(g)


def test_a_figure_is_written_as_strict_json_with_its_text_inert():
    """NaN and infinities are nulls (JSON.parse refuses them; plotly writes them so), numpy
    numbers plain numbers, and a name's markup escaped."""
    assert _inert({"y": [1.0, math.nan, np.float32(2.5), np.int64(3), math.inf], "name": "<b>x</b>"}) == {
        "y": [1.0, None, 2.5, 3, None], "name": "&lt;b&gt;x&lt;/b&gt;"}
    f = Figure()
    f.add_trace(x=np.array([0.0, 1.0]), y=[np.nan, 2.0], name="tank <T1>")
    page = _chart_html(0, Chart(f, "t", "s"))
    data = json.loads(page.split("data-figure='chart-0'>", 1)[1].split("</script>", 1)[0])
    assert data["data"][0]["y"] == [None, 2.0] and data["data"][0]["x"] == [0.0, 1.0]
    assert data["data"][0]["name"] == "tank &lt;T1&gt;"
    assert data["layout"]["template"]["layout"]["plot_bgcolor"] == "white"  # plotly_white
