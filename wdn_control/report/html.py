"""The manager's report: one self-contained HTML file that states the decision.

The page opens offline (from a mail attachment or a USB stick): plotly.js is inlined,
gzip-compressed and base64-encoded (1.96 MB instead of 4.8 MB), and unpacked by the
browser's own ``DecompressionStream`` before the charts are drawn; a browser without it
says so where the charts would be. Every number and curve comes from the run's record
(``run.json``); :mod:`wdn_control.report.economics` does the arithmetic. Headline figures
carry element ids (``recommendation``, ``cost-current``, ``cost-optimised``,
``saving-day``, ``saving-year``, ``saving-year-range``, ``saving-percent``) so that a
test can read them back from the rendered page.

Order: the decision (deploy / hold, why, from when, how to roll back), the saving and the
limits that "safe" means, energy and cost per tariff period, the cost per scenario, the
trend over earlier nights, the charts (pumps over the tariff, pressures at the sensors,
tanks), the thresholds as exported; the appendix holds the engineer's details (the
optimiser's convergence, the safety margins per scenario, provenance).
"""

from __future__ import annotations

import base64
import gzip
import html
import json
import math
import pkgutil
import re
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from plotly.offline import get_plotlyjs

from wdn_control.errors import WdnError
from wdn_control.export.scada import scada_frame
from wdn_control.fileio import check_output, write_atomic
from wdn_control.model.site import check_target, load_site
from wdn_control.model.units import from_metres, inp_pressure_unit
from wdn_control.optimize.limits import limit_name
from wdn_control.optimize.sources import describe_sources
from wdn_control.records.run import (
    GateRecord,
    ResultRecord,
    RunRecord,
    ThresholdRecord,
    read_run,
)
from wdn_control.report.decimate import change_points, m4
from wdn_control.report.economics import (
    CURRENT,
    OFF_LINE,
    ON_LINE,
    OPTIMISED,
    TANK_COLOURS,
    co2_avoided_kg,
    decision,
    kwh_per_m3,
    period_breakdown,
    saving_range,
    saving_split,
    storage_by_tank,
    tightest,
)
from wdn_control.report.figure import Figure

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0;color:#1d2733;background:#f5f7fa}
main{max-width:1180px;margin:0 auto;padding:20px}
h1{font-size:24px;margin:14px 0 4px} h2{font-size:19px;margin:28px 0 8px;border-bottom:1px solid #c5ccd6;padding-bottom:4px}
h3{font-size:15px;margin:4px 6px 2px;overflow-wrap:anywhere}
.sub{color:#4a5866;margin:0 0 14px}
.decision{padding:12px 16px;border-radius:8px;margin:0 0 10px;font-size:16px;line-height:1.45}
.decision.ok{background:#e3f4e8;border-left:6px solid #157a3c} .decision.no{background:#fdecea;border-left:6px solid #b42318}
.decision strong{font-size:19px}
.flag{background:#fff4d6;border-left:6px solid #8a5a00;padding:8px 14px;border-radius:6px;margin:8px 0}
.cards{display:grid;grid-template-columns:repeat(auto-fit,minmax(170px,1fr));gap:10px}
.card{background:#fff;border-radius:8px;padding:12px 14px;box-shadow:0 1px 3px rgba(0,0,0,.08)}
.card .k{color:#4a5866;font-size:13px} .card .v{font-size:22px;font-weight:600;margin-top:4px}
.card .r{color:#4a5866;font-size:12px;margin-top:2px}
.good{color:#157a3c} .bad{color:#b42318}
.table-wrap{overflow-x:auto;-webkit-overflow-scrolling:touch;margin:6px 0 10px;max-width:100%}
table{border-collapse:collapse;background:#fff;font-size:13px;min-width:100%}
caption{caption-side:top;text-align:left;font-size:13px;color:#4a5866;padding:4px 0;position:sticky;left:0;max-width:calc(100vw - 28px)}
th,td{border:1px solid #dde3ea;padding:5px 8px;text-align:left;vertical-align:top}
td.n{text-align:right;white-space:nowrap} td.k{white-space:nowrap} th{background:#eef2f6}
.chart{background:#fff;border-radius:8px;margin:10px 0;padding:6px}
.chart .summary{margin:2px 8px 6px;font-size:13px;color:#36434f}
.nocharts{color:#b42318;padding:8px}
#appendix{margin-top:36px;border-top:3px double #c5ccd6}
small{color:#4a5866}
@media (max-width:600px){main{padding:10px} h1{font-size:20px} .decision{font-size:15px} th,td{min-width:6.5em} td.n{min-width:0}}
@page{size:A4;margin:12mm}
@media print{
 body{background:#fff} main{max-width:none;padding:0}
 .modebar,.modebar-container,#js-errors{display:none!important}
 .chart{break-inside:avoid;page-break-inside:avoid;width:100%!important;box-shadow:none;padding:0}
 .table-wrap{overflow:visible} table{font-size:7.5pt;width:100%;min-width:0;break-inside:avoid;page-break-inside:avoid}
 th,td,td.n,td.k{white-space:normal;overflow-wrap:break-word;padding:2px 3px}
 thead{display:table-header-group} h2{break-after:avoid}
 .card{box-shadow:none;border:1px solid #c5ccd6}
}
"""

GUARD = """<script>window.__wdnErrors=[];window.addEventListener('error',function(e){
window.__wdnErrors.push(String(e.message||e));var p=document.getElementById('js-errors');
if(p){p.textContent=window.__wdnErrors.join('\\n');}});</script>"""

# Unpack plotly.js, draw every chart, then say how many were drawn (tests read it). A
# print lays the charts out at the width of an A4 page less its margins (CSS px).
PRINT_WIDTH_PX = 700
LOADER = """<script>(function(){
function done(){var n=document.querySelectorAll('.js-plotly-plot').length;
document.body.setAttribute('data-charts',String(n));
var p=document.getElementById('js-errors');if(p){p.textContent=(window.__wdnErrors||[]).join('\\n');}}
function draw(){var figs=document.querySelectorAll('script[data-figure]');var all=[];
figs.forEach(function(s){var f=JSON.parse(s.textContent);var d=document.getElementById(s.getAttribute('data-figure'));
all.push(Plotly.newPlot(d,f.data,f.layout,CONFIG));});
function each(f){document.querySelectorAll('.js-plotly-plot').forEach(f);}
function toPrint(){each(function(d){Plotly.relayout(d,{width:PRINT_W});});}
function toScreen(){each(function(d){Plotly.relayout(d,{width:null,autosize:true});});}
window.addEventListener('beforeprint',toPrint);window.addEventListener('afterprint',toScreen);
if(window.matchMedia){window.matchMedia('print').addListener(function(m){if(m.matches){toPrint();}else{toScreen();}});}
Promise.all(all).then(done,function(e){window.__wdnErrors.push(String(e));done();});}
var b64=document.getElementById('plotly-gz');
if(!b64){done();return;}
if(typeof DecompressionStream==='undefined'){document.querySelectorAll('.plot').forEach(function(d){
d.innerHTML='<p class="nocharts">This browser cannot unpack the charts (it lacks DecompressionStream); open the file in a current Chrome, Edge, Firefox or Safari. The tables hold every figure.</p>';});done();return;}
var bin=atob(b64.textContent.trim());var u=new Uint8Array(bin.length);for(var i=0;i<bin.length;i++){u[i]=bin.charCodeAt(i);}
new Response(new Blob([u]).stream().pipeThrough(new DecompressionStream('gzip'))).text().then(function(code){
var s=document.createElement('script');s.textContent=code;document.head.appendChild(s);draw();},
function(e){window.__wdnErrors.push('plotly.js: '+e);done();});})();</script>"""

# no cloud: plotly's "Edit in Chart Studio" / "Send data to cloud" are off and removed
PLOTLY_CONFIG = {"displaylogo": False, "showSendToCloud": False, "showEditInChartStudio": False,
                 "showLink": False, "modeBarButtonsToRemove": ["sendDataToCloud", "editInChartStudio",
                                                               "lasso2d", "select2d"],
                 "responsive": True}


@lru_cache(maxsize=1)
def plotly_gz_b64() -> str:
    """plotly.js, gzip-compressed, base64 (deterministic: no time stamp in the header).
    Level 6, zlib's default: 4 kB more than level 9 on 1.9 MB, in three quarters of its time."""
    return base64.b64encode(gzip.compress(get_plotlyjs().encode("utf-8"), 6, mtime=0)).decode("ascii")


def _fmt(v: float | None, nd: int = 2) -> str:
    return "-" if v is None else f"{v:,.{nd}f}"


def _signed(v: float | None, nd: int = 2) -> str:
    return "-" if v is None else f"{v:+,.{nd}f}"


def _step(times: list[int], values: list[float]) -> tuple[list[float], list[float]]:
    """A piecewise-constant series as x/y pairs (hours)."""
    xs, ys = [], []
    for i, (t, v) in enumerate(zip(times, values)):
        xs.append(t / 3600)
        ys.append(v)
        nxt = times[i + 1] / 3600 if i + 1 < len(times) else None
        if nxt is not None:
            xs.append(nxt)
            ys.append(v)
    return xs, ys


@dataclass(frozen=True)
class Chart:
    """A figure with its title (HTML, so it wraps on a phone), its text alternative and a
    one-sentence summary shown under it."""

    fig: Figure
    title: str
    summary: str


def _layout(fig: Figure, ytitle: str, height: int = 320, xtitle: str = "hour of the day") -> Figure:
    fig.update_layout(height=height, margin=dict(l=56, r=16, t=16, b=40), xaxis=dict(title=dict(text=xtitle)),
                      yaxis=dict(title=dict(text=ytitle)),
                      legend=dict(orientation="h", y=-0.22, yanchor="top", x=0))
    if xtitle.startswith("hour"):
        fig.update_layout(xaxis=dict(range=[0, 24], dtick=3))
    return fig


def fig_best_seen(runs: list[RunRecord], currency: str) -> Chart:
    fig = Figure()
    styles = ("solid", "dash", "dot", "dashdot")
    colours = (OPTIMISED, CURRENT, ON_LINE, OFF_LINE)
    for i, run in enumerate(runs):
        ys = list(run.best_seen)
        fig.add_trace(x=list(range(1, len(ys) + 1)), y=ys, mode="lines",
                      line=dict(color=colours[i % 4], dash=styles[i % 4], width=2),
                      name=f"best safe cost, {run.acquisition} ({run.mode})")
    base = runs[0].baseline
    fig.add_hline(base.cost, dash="dash", color=OFF_LINE, text=base.label)
    fig.add_vline(runs[0].initial_design, dash="dot", color="#555")
    _layout(fig, f"{currency} per day", xtitle="simulations run")
    seen = [v for v in runs[0].best_seen if v is not None]
    summary = (f"The best safe cost found fell from {_fmt(seen[0])} to {_fmt(seen[-1])} {currency}/day "
               f"over {len(runs[0].best_seen)} simulations; the {base.label} costs {_fmt(base.cost)}."
               if seen else "No safe candidate was found.")
    return Chart(fig, "Best cost found against simulations run", summary)


def _tariff_steps(run: RunRecord) -> tuple[list[float], list[float]]:
    xs, ys = [], []
    start = float(run.tariff.get("start_clock_s", 0)) / 3600
    for b in run.tariff.get("blocks") or ():
        h = lambda s: int(s[:2]) + int(s[3:]) / 60  # noqa: E731
        a, e = (h(b["start"]) - start) % 24, (h(b["end"]) - start) % 24 or 24
        xs += [a, e]
        ys += [b["price"], b["price"]]
    order = sorted(range(0, len(xs), 2), key=lambda i: xs[i])
    return [x for i in order for x in xs[i:i + 2]], [y for i in order for y in ys[i:i + 2]]


def _ref_day(run: RunRecord) -> str:
    """What the reference scenario's per-day figures are: its day, or the mean day of its
    consecutive days."""
    return ("the reference day" if run.horizon_days == 1
            else f"the mean day of the reference {run.horizon_days} days")


def _ref_days(run: RunRecord) -> str:
    return "the reference day" if run.horizon_days == 1 else f"the reference {run.horizon_days} days"


def _first_day(run: RunRecord) -> str:
    """What a chart of one day shows: the reference day, or the first of its days."""
    return ("the reference day" if run.horizon_days == 1
            else f"the first of the reference {run.horizon_days} days (the multi-day chart shows them all)")


def fig_pumps(run: RunRecord) -> Chart:
    """Each pump in two lanes (current, optimised) labelled OFF/ON, over the tariff."""
    assert run.best is not None
    bt, ot = run.baseline.trace, run.best.trace
    pumps = list(dict.fromkeys(t.pump for t in run.best.thresholds))
    fig = Figure()
    tx, ty = _tariff_steps(run)
    ticks, text, notes = [], [], []
    lanes = [(p, tr, lab, col, dash) for p in pumps
             for tr, lab, col, dash in ((bt, run.baseline.label, CURRENT, "dot"), (ot, "optimised", OPTIMISED, "solid"))]
    n = len(lanes)
    for k, (p, tr, lab, col, dash) in enumerate(lanes):
        y0 = 1.7 * (n - 1 - k)
        ct, cv = change_points(tr["times_s"], tr["pumps"][p])
        xs, ys = _step(ct, [y0 + v for v in cv])
        fig.add_trace(x=xs, y=ys, mode="lines", name=f"pump {p}, {lab}",
                      line=dict(color=col, dash=dash, width=2.5))
        ticks += [y0, y0 + 1]
        text += ["OFF", "ON"]
        notes.append(dict(x=0.1, y=y0 + 1.18, xref="x", yref="y", text=f"pump {p}, {lab}",
                          showarrow=False, xanchor="left", yanchor="bottom", font=dict(size=11, color="#1d2733")))
    if tx:
        top = max(ty) * 1.15 or 1.0
        for i in range(0, len(tx), 2):  # the tariff as shaded bands behind the lanes
            fig.add_shape(type="rect", x0=tx[i], x1=tx[i + 1], y0=0, y1=ty[i], xref="x", yref="y2",
                          fillcolor="rgba(86,180,233,0.22)", line=dict(width=0), layer="below")
        fig.add_trace(x=tx, y=ty, yaxis="y2", mode="lines", name=f"tariff, {run.currency}/kWh",
                      line=dict(color="#555555", width=1.2, dash="longdash"))
        fig.update_layout(yaxis2=dict(overlaying="y", side="right", range=[0, top], showgrid=False,
                                      title=dict(text=f"{run.currency}/kWh"), tickvals=sorted(set(ty)),
                                      tickformat=".2f"))
    fig.update_layout(annotations=notes)
    fig.update_layout(yaxis=dict(tickvals=ticks, ticktext=text, range=[-0.3, 1.7 * (n - 1) + 1.6]))
    _layout(fig, "", height=170 + 62 * n)
    fig.update_layout(margin=dict(l=44, r=56, t=16, b=40))
    uses = {lab: period_breakdown(tr, run.tariff) for lab, tr in (("base", bt), ("best", ot))} if tx else {}
    if uses:
        cheap = uses["best"][0].period

        def share(u):
            tot = sum(x.kwh for x in u)
            return 100 * u[0].kwh / tot if tot else 0.0

        summary = (f"On {_ref_day(run)} {_fmt(share(uses['best']), 0)} % of the optimised pumping energy "
                   f"falls in the cheapest tariff period ({_fmt(cheap.price, 3)} {run.currency}/kWh, "
                   f"{cheap.label}), against {_fmt(share(uses['base']), 0)} % under the {run.baseline.label}.")
    else:
        summary = f"Pump ON/OFF over {_first_day(run)}, current against optimised."
    return Chart(fig, f"Pumps ON/OFF over {_first_day(run)}, with the tariff behind", summary)


def _window_line(t: ThresholdRecord, v: float) -> tuple[list[float | None], list[float | None]]:
    h = lambda s: int(s[:2]) + int(s[3:]) / 60  # noqa: E731
    a, b = h(t.start), h(t.end)
    if a < b:
        return [a, b], [v, v]
    return [a, 24, None, 0, b], [v, v, None, v, v]  # across midnight


def fig_sensors(run: RunRecord) -> list[Chart]:
    assert run.best is not None
    bt, ot = run.baseline.trace, run.best.trace
    out = []
    by_sensor: dict[str, list[ThresholdRecord]] = {}
    for t in run.best.thresholds:
        by_sensor.setdefault(t.sensor, []).append(t)
    for s, ths in by_sensor.items():
        fig = Figure()
        level = ths[0].quantity == "level"  # a tank sensor: its level, m above its bottom
        what = "level" if level else "pressure"
        for tr, name, col, dash in ((bt, run.baseline.label, CURRENT, "dot"), (ot, "optimised", OPTIMISED, "solid")):
            xs, ys = m4([t / 3600 for t in tr["times_s"]], tr["sensors_m"][s])
            fig.add_trace(x=xs, y=ys, mode="lines", name=f"{what}, {name}",
                          line=dict(color=col, dash=dash, width=2))
        for t in ths:
            for v, col, dash, side in ((t.on_below_m, ON_LINE, "dash", "ON below"),
                                       (t.off_above_m, OFF_LINE, "dashdot", "OFF above")):
                xs, ys = _window_line(t, v)
                fig.add_trace(x=xs, y=ys, mode="lines", line=dict(color=col, dash=dash, width=1.6),
                              name=f"{t.pump} {t.period}: {side} {v:.2f} m")
        vals = [v for v in ot["sensors_m"][s] if v is not None]
        rules = "; ".join(f"pump {t.pump} ({t.period}, {t.start}–{t.end}) switches ON below "
                          f"{t.on_below_m:.2f} m and OFF above {t.off_above_m:.2f} m" for t in ths)
        where = f"the level of tank {s}" if level else f"the pressure at sensor {s}"
        summary = (f"Under the optimised rules {where} stays between "
                   f"{_fmt(min(vals))} and {_fmt(max(vals))} m; {rules}.")
        out.append(Chart(_layout(fig, "m above tank bottom" if level else "m of head"),
                         f"Level of tank {s} and its switching thresholds" if level
                         else f"Pressure at sensor {s} and its switching thresholds", summary))
    return out


def fig_tanks(run: RunRecord) -> Chart:
    assert run.best is not None
    bt, ot = run.baseline.trace, run.best.trace
    tanks = run.best.per_scenario[0]["tanks"]
    btanks = {t["tank"]: t for t in run.baseline.per_scenario[0]["tanks"]}
    fig = Figure()
    for i, t in enumerate(tanks[:12]):
        c = TANK_COLOURS[i % len(TANK_COLOURS)]
        name = t["tank"]
        for tr, lab, dash in ((bt, run.baseline.label, "dot"), (ot, "optimised", "solid")):
            xs, ys = m4([x / 3600 for x in tr["times_s"]], tr["tanks_m"][name])
            fig.add_trace(x=xs, y=ys, mode="lines", line=dict(color=c, dash=dash, width=2), name=f"tank {name}, {lab}")
        fig.add_trace(x=[0, 24], y=[t["start_m"]] * 2, mode="lines", showlegend=False,
                      line=dict(color=c, width=1, dash="dashdot"), name=f"tank {name} start")
        fig.add_trace(x=[0, 24], y=[t["min_limit_m"]] * 2, mode="lines", showlegend=False,
                      line=dict(color=c, width=1, dash="longdash"), name=f"tank {name} minimum")
    ends = "; ".join(f"tank {t['tank']} ends {_signed(t['end_m'] - t['start_m'])} m from its start "
                     f"({_signed(btanks[t['tank']]['end_m'] - btanks[t['tank']]['start_m'])} m under the "
                     f"{run.baseline.label})" for t in tanks if t["tank"] in btanks)
    return Chart(_layout(fig, "m above tank bottom", height=420),
                 f"Tank levels over {_first_day(run)} (dotted: current; solid: optimised; dash-dot: "
                 "start level; long dash: minimum)", f"Over {_ref_days(run)} {ends}.")


def fig_multiday(run: RunRecord) -> Chart:
    """Tank levels over the multi-day check, the baseline against the rules."""
    md = run.multiday
    hours = md["times_h"]
    fig = Figure()
    for i, (tank, v) in enumerate(md["tanks_m"].items()):
        c = TANK_COLOURS[i % len(TANK_COLOURS)]
        for ys, lab, dash in ((v["baseline"], md.get("baseline_label", "current control"), "dot"),
                              (v["best"], "optimised", "solid")):
            if ys:
                xs, ys = m4([h / 24 for h in hours], ys)
                fig.add_trace(x=xs, y=ys, mode="lines",
                              line=dict(color=c, dash=dash, width=1.8), name=f"tank {tank}, {lab}")
    _layout(fig, "m above tank bottom", height=380, xtitle="day")
    fig.update_layout(xaxis=dict(dtick=1))
    drift = md.get("drift_m_per_day") or {}
    worst = min(drift, key=drift.get) if drift else None
    summary = (f"Over {md['days']} consecutive days the rules cost {_fmt(md.get('best_mean_cost'))} "
               f"{run.currency}/day on average against {_fmt(md.get('baseline_mean_cost'))}; the fastest "
               f"falling tank under the rules is tank {worst} at {_signed(drift[worst], 3)} m/day."
               if worst is not None else "")
    return Chart(fig, f"Tank levels over {md['days']} consecutive days (dotted: current; solid: optimised)",
                 summary)


def _multiday(run: RunRecord) -> str:
    md = run.multiday
    if not md:
        return ""
    cur, base = run.currency, md.get("baseline_label", run.baseline.label)
    bd, od = md.get("baseline_drift_m_per_day") or {}, md.get("drift_m_per_day") or {}
    rows = [["mean daily cost", f"{_fmt(md.get('baseline_mean_cost'))} {cur}", f"{_fmt(md.get('best_mean_cost'))} {cur}"]]
    days = md.get("days") or 1
    sb, so = md.get("baseline_storage_value"), md.get("best_storage_value")
    if sb is not None and so is not None and (sb or so):
        rows.append(["of which stored water at the end, per day", f"{_signed(sb / days)} {cur}",
                     f"{_signed(so / days)} {cur}"])
    for d, (b, o) in enumerate(zip(md.get("baseline_daily_cost") or (), md.get("best_daily_cost") or ()), 1):
        rows.append([f"day {d} energy cost", f"{_fmt(b)} {cur}", f"{_fmt(o)} {cur}"])
    for tank in od:
        rows.append([f"tank {tank} drift", f"{_signed(bd.get(tank), 3)} m/day", f"{_signed(od[tank], 3)} m/day"])
    conv = md.get("controls_converted_to_clocktime") or 0
    note = (f"<p><small>{conv} control(s) of the INP written AT TIME (elapsed time, once) were run as "
            "AT CLOCKTIME (every day) for this check.</small></p>" if conv else "")
    return (f"<h2>Multi-day check ({md.get('days')} days, tanks carried over)</h2>" + _table(
        ["", base, "optimised"], rows, "multiday",
        f"Both controls run for {md.get('days')} consecutive days (the scenarios in turn) without resetting "
        "the tanks; the mean daily cost is the days' energy plus the water the tanks end the week short of "
        "their start (storage-fair); drift is the least-squares slope of each tank's level at the start of "
        "every day.") + note)


_NUMBER = re.compile(r"^[-+−≥≤]?\s?[\d,.]+( [a-zA-Z/³%]+)?$")


def _cell_class(text: str) -> str:
    """Numbers right-aligned, short tokens (dates, ids) kept on one line."""
    if _NUMBER.match(text):
        return " class=n"
    return " class=k" if len(text) <= 16 and " " not in text else ""


def _table(headers: list[str], rows: list[list[Any]], tid: str, caption: str) -> str:
    """A table with its caption, in a wrapper that scrolls sideways on a narrow screen
    (no column is ever hidden)."""
    h = "".join(f"<th scope='col'>{html.escape(str(x)).replace('_', '_<wbr>')}</th>" for x in headers)
    body = "".join("<tr>" + "".join(f"<td{_cell_class(str(c))}>{html.escape(str(c))}</td>"
                                    for c in r) + "</tr>" for r in rows)
    return (f"<div class='table-wrap' role='region' tabindex='0' aria-label='{html.escape(caption, quote=True)}'>"
            f"<table id='{html.escape(tid, quote=True)}'><caption>{html.escape(caption)}</caption>"
            f"<thead><tr>{h}</tr></thead><tbody>{body}</tbody></table></div>")


@lru_cache(maxsize=1)
def _template() -> dict[str, Any]:
    """plotly's "plotly_white" template as JSON, read once from plotly's package data (where
    plotly reads its templates) and set on each figure as it is written."""
    return json.loads(pkgutil.get_data("plotly", "package_data/templates/plotly_white.json"))


# the strings of a figure plotly reads as its own markup (<b>, <br>, <a href>, ...): trace
# names, titles, annotations, hover and tick text
_PLOTLY_TEXT = frozenset({"name", "text", "hovertext", "ticktext"})


def _inert(v: Any, key: str = "") -> Any:
    """A figure as strict JSON values, with every id, label and currency in its text
    escaped, so that plotly shows it as written (it decodes ``&lt;``, ``&gt;`` and
    ``&amp;``). A number that is not finite is null (a gap in its line), as plotly writes
    it: ``JSON.parse`` refuses NaN."""
    if isinstance(v, dict):
        return {k: _inert(x, k) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_inert(x, key) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return html.escape(v, quote=False) if isinstance(v, str) and key in _PLOTLY_TEXT else v


def _chart_html(i: int, c: Chart) -> str:
    fig = _inert(c.fig.to_dict())
    fig["layout"]["template"] = _template()
    data = json.dumps(fig, separators=(",", ":")).replace("<", "\\u003c")  # never closes the script
    label = html.escape(f"{c.title}. {c.summary}", quote=True)
    return (f"<figure class='chart' id='figure-{i}'><h3>{html.escape(c.title)}</h3>"
            f"<div class='plot' role='img' aria-label='{label}'><div id='chart-{i}' "
            f"style='height:{int(fig['layout'].get('height', 320))}px;width:100%'></div></div>"
            f"<script type='application/json' data-figure='chart-{i}'>{data}</script>"
            f"<p class='summary'>{html.escape(c.summary)}</p></figure>")


def _decision(run: RunRecord) -> str:
    d = decision(run)
    what = ("the new pump rules" if d.deploy else "the current rules: do not load the new ones")
    return (f"<div class='decision {'ok' if d.deploy else 'no'}' id='recommendation' role='status'>"
            f"<strong>Recommendation: {d.word}</strong> {what}"
            f"{f', valid from {html.escape(d.valid_from)}' if d.deploy else ''}. "
            f"<span id='why'>Why: {html.escape(d.why)}.</span> "
            f"<span id='rollback'>{html.escape(d.rollback[:1].upper() + d.rollback[1:])}.</span></div>")


def _held(run: RunRecord, unit: str) -> str:
    """Where a deployed night lists the thresholds to load: HELD, nothing to load, and the
    rules the operator keeps (the deployed ones, or today's own control)."""
    base = run.baseline
    head = (f"<h2 id='held'>HELD: nothing to load</h2><p class='decision no'>This night's "
            f"candidate was refused ({html.escape(decision(run).why)}); no rules were "
            f"exported. Keep the {html.escape(base.label)} in force")
    if not base.thresholds:
        return head + ": the network's own controls, as they are today.</p>"
    rows = [[t.pump, t.sensor, t.period, t.start, t.end,
             _fmt(from_metres(t.on_below_m, "m" if t.quantity == "level" else unit), 4),
             _fmt(from_metres(t.off_above_m, "m" if t.quantity == "level" else unit), 4),
             "m" if t.quantity == "level" else unit] for t in base.thresholds]
    return head + ":</p>" + _table(
        ["pump", "sensor", "period", "start", "end", "switch on below", "switch off above", "unit"],
        rows, "in-force", "The rules in force, which stay loaded: nothing to change tonight.")


def _cards(run: RunRecord) -> str:
    base, best, cur = run.baseline, run.best, html.escape(run.currency)
    sv, rng = run.savings, saving_range(base, best) if best is not None else None
    assert sv is not None and best is not None
    label = base.label[:1].upper() + base.label[1:]
    e_b, e_o = kwh_per_m3(run, base), kwh_per_m3(run, best)
    # a held night's candidate is shown as held: not as a saving the site makes
    held = not decision(run).deploy
    good = "" if held else "good"
    if_ = " if deployed (held)" if held else ""
    cards = [(html.escape(label), f"<span id='cost-current'>{_fmt(base.cost)}</span> {cur}/day", "", ""),
             ("Held candidate (not deployed)" if held else "Optimised",
              f"<span id='cost-optimised'>{_fmt(best.cost)}</span> {cur}/day", good, ""),
             ("Saving per day" + if_, f"<span id='saving-day'>{_fmt(sv.per_day)}</span> {cur}", good,
              f"<span id='saving-percent'>{_fmt(sv.percent, 1)}</span> % of today's cost"),
             ("Saving per year" + if_, f"<span id='saving-year'>{_fmt(sv.per_year, 0)}</span> {cur}", good,
              "365 × the saving per day above"
              + (f"; range <span id='saving-year-range'>{_fmt(rng.low_year, 0)} – {_fmt(rng.high_year, 0)}</span>"
                 f" {cur} (every day like the scenario saving least / most)" if rng else "")),
             ("Energy per day", f"{_fmt(base.energy_kwh, 0)} → <span id='kwh-optimised'>{_fmt(best.energy_kwh, 0)}</span> kWh",
              "", "weighted over the scenarios")]
    if e_b is not None and e_o is not None:
        cards.append(("Energy per m³ delivered", f"{_fmt(e_b, 3)} → <span id='kwh-per-m3'>{_fmt(e_o, 3)}</span> kWh/m³",
                      "", "pump energy / water delivered to the junctions"))
    co2 = co2_avoided_kg(run)
    if co2 is not None:
        cards.append(("CO₂ avoided", f"<span id='co2-avoided'>{_fmt(co2, 0)}</span> kg/day", "good" if co2 >= 0 else "bad",
                      f"{_fmt(co2 * 365 / 1000, 1)} t/year at {run.tariff['co2_kg_per_kwh']} kg/kWh"))
    return "<div class='cards'>" + "".join(
        f"<div class='card'><div class='k'>{k}</div><div class='v {c}'>{v}</div>"
        f"{f'<div class=r>{r}</div>' if r else ''}</div>" for k, v, c, r in cards) + "</div>"


def _figures(run: RunRecord, base: ResultRecord, best: ResultRecord) -> str:
    """Every cost figure of the report in one table, each labelled against the headline
    (the storage-fair weighted mean over the demand scenarios, which the optimizer and the
    gate decided on, and scada.csv's expected cost)."""
    n = len(best.per_scenario)

    def row(what, b, o):
        return [what, _fmt(b), _fmt(o), _fmt(b - o) if b is not None and o is not None else "-"]

    rows = [row(f"the headline: storage-fair cost, weighted mean of the {n} demand scenario(s) "
                "(what the gate decided on; scada.csv's expected cost)", base.cost, best.cost),
            row("of which the energy bill (EPANET's energy report, same days)", base.energy_cost,
                best.energy_cost),
            row("of which the stored water the tanks end the day short (+) or ahead (−)",
                base.storage_value, best.storage_value)]
    if base.per_scenario and best.per_scenario and n > 1:
        rows.append(row(f"{_ref_day(run)} alone ({best.per_scenario[0]['name']}; rules.inp's day)",
                        base.per_scenario[0].get("cost"), best.per_scenario[0].get("cost")))
    md = run.multiday or {}
    if md.get("best_mean_cost") is not None:
        rows.append(row(f"mean day of the {md.get('days')}-day check (tanks carried over)",
                        md.get("baseline_mean_cost"), md.get("best_mean_cost")))
    sv = run.savings
    if sv is not None:
        rows.append(["per year: 365 × the headline's saving per day", "", "", _fmt(sv.per_year, 0)])
    cur = run.currency
    return ("<h2>The figures, and what each one is</h2>" + _table(
        ["figure", f"{base.label} {cur}/day",
         f"{'optimised' if decision(run).deploy else 'held candidate'} {cur}/day", f"saving {cur}/day"], rows,
        "figures", "Every cost in this report against the headline, the one figure the decision rests on."))


def _storage(run: RunRecord, base: ResultRecord, best: ResultRecord) -> str:
    """The stored water behind the storage-fair costs: per tank, what each control leaves
    in it at the end of the day and what that is worth."""
    tb, to = storage_by_tank(base), {t.tank: t for t in storage_by_tank(best)}
    if not tb or base.energy_cost is None or best.energy_cost is None:
        return ""
    cur = run.currency
    rows = []
    for b in tb:
        o = to.get(b.tank)
        rows.append([b.tank, _signed(b.volume_change_m3, 0), _signed(o.volume_change_m3 if o else None, 0),
                     _fmt(b.value_per_m3, 4), _signed(b.value), _signed(o.value if o else None),
                     ", ".join(b.pumps) or "-"])
    rows.append(["all tanks", "", "", "", _signed(base.storage_value), _signed(best.storage_value), ""])
    raw = base.energy_cost - best.energy_cost
    return (f"<h2>Stored water: the costs are storage-fair</h2><p id='storage-fair'>Every cost above is the "
            f"energy bill plus the value of the water the tanks end the day short of their start (a m³ is "
            f"priced at what its filling pumps spend on it today, at the cheapest tariff price; water "
            f"added is a credit). Energy bills alone: <span id='energy-current'>{_fmt(base.energy_cost)}</span>"
            f" → <span id='energy-optimised'>{_fmt(best.energy_cost)}</span> {html.escape(cur)}/day (saving "
            f"{_fmt(raw)}); the stored water changes the saving by {_signed(base.storage_value - best.storage_value if best.storage_value is not None and base.storage_value is not None else None)}"
            f" {html.escape(cur)}/day.</p>" + _table(
                ["tank", f"m³ at day's end vs start, {base.label}", "m³, optimised", f"{cur} per m³",
                 f"value {cur}, {base.label}", f"value {cur}, optimised", "filling pumps"], rows, "storage",
                "Per tank, weighted over the scenarios: the volume each control leaves in it at the end "
                "of the day against its start, and its value (positive: still to be pumped, added to "
                "the cost)."))


def _limits(run: RunRecord, best: ResultRecord) -> str:
    """What "safe" means, each limit beside the closest the new rules came on any scenario."""
    lim, tb, tt = run.limits, tightest(run.baseline), tightest(best)
    if not lim:
        return ""
    cal = bool(lim.get("calibrate"))
    rows = [["service pressure at every demand junction",
             f"≥ {_fmt(lim['service_pressure_m'], 1)} m" + (" (or, where today's control is already below "
                                                           f"it, no lower than today − {_fmt(lim.get('pressure_allowance_m'), 1)} m)" if cal else ""),
             f"{_fmt(tt.pressure_m)} m", tt.pressure_where, f"{_fmt(tb.pressure_m)} m"],
            ["tank level at the end of the day",
             (f"≥ (start, or today's end if lower) − {_fmt(lim['tank_end_tolerance_m'], 2)} m" if cal
              else f"≥ start − {_fmt(lim['tank_end_tolerance_m'], 2)} m"),
             f"{_signed(tt.tank_end_m)} m", tt.tank_end_where, f"{_signed(tb.tank_end_m)} m"],
            ["tank level at all times", f"≥ minimum + {_fmt(lim['tank_min_margin_m'], 2)} m",
             f"minimum + {_fmt(tt.tank_margin_m)} m", tt.tank_margin_where, f"minimum + {_fmt(tb.tank_margin_m)} m"]]
    if lim.get("max_starts_per_day") is not None:
        rows.append(["pump starts per day", f"≤ {lim['max_starts_per_day']}", str(tt.starts), tt.starts_where,
                     str(tb.starts)])
    n = len(best.per_scenario)
    return ("<h2>What “safe” means</h2>" + _table(
        ["limit", "required", "closest, optimised", "where (worst of all scenarios)", f"closest, {run.baseline.label}"],
        rows, "limits", f"The limits every candidate was checked against on each of the {n} demand scenarios, "
                        "and the closest the new rules and the current control came to each (worst scenario)."))


def _limits_cost(run: RunRecord) -> str:
    """What each limit that alone refused candidates kept from the run (run.json's
    ``limits_cost``): the limits that cost money, the costliest first."""
    rows, free = [], 0
    cur = run.currency
    for c in run.limits_cost:
        saving, best = c.get("saving"), c.get("best_cost")
        if saving is None or saving <= 0:
            free += 1
            continue
        unit = "starts" if c["check"] == "pump_starts" else "m"
        nd = 0 if unit == "starts" else 2
        rows.append([limit_name(c["check"], c["subject"]),
                     f"{_fmt(c['limit'], nd)} {unit}", str(c["candidates"]),
                     f"{_fmt(c['shortfall'], nd)} {unit}", f"{_fmt(c['cost'])} {cur}/day",
                     f"{_fmt(saving)} {cur}/day ({_fmt(100 * saving / best, 1)} %)" if best else "-"])
    if not rows and not free:
        return ""
    more = (f" {free} other limit{'s' if free != 1 else ''} refused candidates alone that cost "
            "no less than the rules this run recommends." if free else "")
    if not rows:
        return ("<h2>What the limits cost</h2><p id='limits-cost'>No limit kept a cheaper candidate "
                f"from this run.{html.escape(more)}</p>")
    return ("<h2>What the limits cost</h2>" + _table(
        ["limit", "held at", "candidates that failed only it", "the cheapest of them missed it by",
         "and cost", "less than the rules this run recommends"],
        rows, "limits-cost",
        "Candidates this run evaluated that failed one limit and nothing else, and the cheapest "
        "of them. The tool never relaxes a limit: whether one is worth what it costs is the "
        f"utility's decision (the site's [feasibility] table).{more}"))


def _max_starts(result: ResultRecord, pump: str) -> int | None:
    vals = [q["starts"] for s in result.per_scenario for q in s.get("pumps") or () if q["pump"] == pump]
    return max(vals) if vals else None


def _bands(run: RunRecord, best: ResultRecord) -> str:
    """Per pump: the switching band asked and used, and its starts per day."""
    bands = (run.limits or {}).get("min_band_m") or {}
    cap = (run.limits or {}).get("max_starts_per_day")
    rows = []
    for pump in dict.fromkeys(t.pump for t in best.thresholds):
        used = min(t.off_above_m - t.on_below_m for t in best.thresholds if t.pump == pump)
        per = "; ".join(f"{t.period} {t.on_below_m:.2f} → {t.off_above_m:.2f} m"
                        for t in best.thresholds if t.pump == pump)
        rows.append([pump, f"≥ {_fmt(bands.get(pump), 2)} m" if pump in bands else "-", f"{_fmt(used, 2)} m", per,
                     str(_max_starts(best, pump)), str(_max_starts(run.baseline, pump)),
                     f"≤ {cap}" if cap is not None else "-"])
    return _table(["pump", "band required (OFF − ON)", "narrowest band used", "ON below → OFF above, per period",
                   "starts per day, optimised (most)", f"starts per day, {run.baseline.label} (most)", "starts limit"],
                  rows, "bands", "Each pump's switching band (the gap between its ON and OFF thresholds, "
                                 "which keeps sensor noise and SCADA polling from toggling it) and its starts "
                                 "per day on the busiest scenario.")


def _periods(run: RunRecord, base: ResultRecord, best: ResultRecord) -> str:
    if not run.tariff.get("blocks") or base.trace is None or best.trace is None:
        return ""
    cur = run.currency
    ub, uo = period_breakdown(base.trace, run.tariff), period_breakdown(best.trace, run.tariff)
    rows = [[u.period.label, _fmt(u.period.price, 3), _fmt(b.kwh, 0), _fmt(u.kwh, 0), _fmt(b.cost), _fmt(u.cost),
             _fmt(b.cost - u.cost)] for b, u in zip(ub, uo)]
    rows.append(["whole day" if run.horizon_days == 1 else "whole day (mean)", "", _fmt(sum(x.kwh for x in ub), 0), _fmt(sum(x.kwh for x in uo), 0),
                 _fmt(sum(x.cost for x in ub)), _fmt(sum(x.cost for x in uo)),
                 _fmt(sum(x.cost for x in ub) - sum(x.cost for x in uo))])
    ref = html.escape(str(best.per_scenario[0]["name"]))
    note = (f"<p><small>Demand charge: {_fmt(run.tariff.get('demand_charge'), 2)} {html.escape(cur)} per kW of the day's "
            "peak pump power (not included above).</small></p>" if run.tariff.get("demand_charge") else "")
    split = saving_split(ub, uo)
    story = "" if split is None else (
        f"<p id='saving-split'>On {_ref_day(run)} the energy bill {'falls' if split.saving >= 0 else 'rises'} by "
        f"{_fmt(abs(split.saving))} {html.escape(cur)}: the pumps use {_fmt(split.kwh_before, 0)} → "
        f"{_fmt(split.kwh_after, 0)} kWh, which is worth {_signed(split.energy)} {html.escape(cur)} at "
        f"the {html.escape(base.label)}'s mean price per kWh; when they run is worth "
        f"{_signed(split.timing)} {html.escape(cur)} "
        + ("(pumping moved into cheaper hours)." if split.timing > 0.005 else
           "(pumping moved into dearer hours, outweighed by the energy saved)." if split.timing < -0.005 and split.saving > 0
           else "(no gain from the timing).") + "</p>")
    pumps = _pump_rows(run, base, best)
    return ("<h2>Energy and cost per tariff period</h2>" + story + pumps + _table(
        ["tariff period", f"price {cur}/kWh", f"kWh, {base.label}", "kWh, optimised", f"{cur}, {base.label}",
         f"{cur}, optimised", f"saving {cur}"], rows, "periods",
        f"Pump energy and energy cost in each tariff period on {_ref_day(run)} ({ref}).") + note)


def _pump_rows(run: RunRecord, base: ResultRecord, best: ResultRecord) -> str:
    """Per pump on the reference day, before and after: hours on, kWh and energy cost
    (where the kWh and the money went)."""
    if not base.per_scenario or not best.per_scenario:
        return ""
    b = {p["pump"]: p for p in base.per_scenario[0].get("pumps") or ()}
    o = {p["pump"]: p for p in best.per_scenario[0].get("pumps") or ()}
    rows = [[pid, _fmt(b.get(pid, {}).get("hours_on"), 1), _fmt(o.get(pid, {}).get("hours_on"), 1),
             _fmt(b.get(pid, {}).get("energy_kwh"), 0), _fmt(o.get(pid, {}).get("energy_kwh"), 0),
             _fmt(b.get(pid, {}).get("cost")), _fmt(o.get(pid, {}).get("cost"))]
            for pid in sorted(set(b) | set(o))]
    if not rows:
        return ""
    return _table(["pump", f"hours on, {base.label}", "hours on, optimised", f"kWh, {base.label}",
                   "kWh, optimised", f"energy cost, {base.label}", "energy cost, optimised"], rows, "pump-use",
                  f"Each pump on {_ref_day(run)}: how long it runs, its energy and its energy cost.")


def _trend_rows(run: RunRecord) -> list[dict[str, Any]]:
    """The earlier nights and tonight: rules in force (the night's baseline), best, today's
    own control, verdict."""
    rows = [dict(t) for t in run.trend]
    rows.append({"night": run.night or run.created_at[:10], "run_id": "tonight",
                 "baseline_cost": run.baseline.cost, "baseline_label": run.baseline.label,
                 "best_cost": run.best.cost if run.best else None,
                 "original_cost": run.original_cost if run.original_cost is not None
                 else (run.baseline.cost if not run.baseline.thresholds else None),
                 "gate_passed": run.gate.passed if run.gate else None})
    return rows


def fig_trend(run: RunRecord) -> Chart:
    """Cost per night: today's own control, the rules in force that night, its best."""
    rows = _trend_rows(run)
    x = [r["night"] for r in rows]
    fig = Figure()
    for key, name, colour, dash in (("original_cost", "today's own control", CURRENT, "dot"),
                                    ("baseline_cost", "rules in force that night", TANK_COLOURS[2], "dash"),
                                    ("best_cost", "the night's best candidate", OPTIMISED, "solid")):
        fig.add_trace(x=x, y=[r.get(key) for r in rows], name=name, mode="lines+markers",
                      line=dict(color=colour, dash=dash))
    _layout(fig, f"{run.currency} per day", xtitle="night")
    last = rows[-1]
    o = last.get("original_cost")
    summary = (f"Over {len(rows)} night(s), tonight's best costs {_fmt(last.get('best_cost'))} {run.currency}/day "
               + (f"against {_fmt(o)} for today's own control" if o is not None else "")
               + f" and {_fmt(last.get('baseline_cost'))} for the rules in force.")
    return Chart(fig, "Cost per night: today's own control, the rules in force and the night's best", summary)


def _trend(run: RunRecord) -> str:
    if not run.trend:
        return ""
    cur = run.currency

    def saving(a, b):
        return _fmt(a - b) if a is not None and b is not None else "-"

    rows = [[t.get("night", ""), t.get("run_id", ""), _fmt(t.get("original_cost")),
             _fmt(t.get("baseline_cost")), _fmt(t.get("best_cost")),
             saving(t.get("original_cost"), t.get("best_cost")), saving(t.get("baseline_cost"), t.get("best_cost")),
             "-" if t.get("gate_passed") is None else ("passed" if t.get("gate_passed") else "kept the deployed rules")]
            for t in _trend_rows(run)]
    return "<h2>Earlier nights</h2>" + _table(
        ["night", "run", f"today's own control {cur}/day", f"rules in force {cur}/day", f"best {cur}/day",
         f"saving against today's control {cur}/day", f"saving against the rules in force {cur}/day", "gate"],
        rows, "trend", "The site's previous nights from the store, oldest first, and tonight: each against "
                       "today's original control (the INP's own) and against the rules in force that night.")


def render_report(run: RunRecord, compare: list[RunRecord] | None = None,
                  unit: str = "m", gate: GateRecord | None = None, *, compress: bool = True) -> str:
    """The report page as one HTML string.

    Parameters
    ----------
    run : the run's record.
    compare : further runs (other acquisitions) whose best-seen curves join the convergence chart.
    unit : pressure unit of the thresholds table (as exported to SCADA).
    gate : the safety gate's verdict (nightly runs); default: the record's own.
    compress : inline plotly.js gzip-compressed (default) or as it is (4.8 MB).
    """
    if gate is not None:
        run = replace(run, gate=gate)
    cur = run.currency
    base, best = run.baseline, run.best
    parts = [_decision(run),
             f"<h1>Pump control: {html.escape(run.site or run.network)}</h1>",
             f"<p class='sub'>{html.escape(run.network)} · rules for {html.escape(run.valid_from)} · "
             f"computed {html.escape(run.created_at)} · {len(run.scenarios)} demand scenario(s)"
             + (f" of {run.horizon_days} consecutive days each (tanks carried over; every cost per day "
                "is their mean day)" if run.horizon_days > 1 else "")
             + f", objective {html.escape(run.objective)}</p>"]
    if run.synthetic_demand:
        parts.append("<p class='flag' id='synthetic'><strong>Synthetic demand data.</strong> The demand days "
                     "behind these figures are generated, not measured: they show what the method does, not "
                     "what this network will save.</p>")
    if run.gate is not None:
        parts.append(f"<p><small id='gate'>Safety gate: {html.escape(run.gate.reason)}</small></p>")
    charts: list[Chart] = []
    appendix: list[Chart] = [fig_best_seen([run] + (compare or []), cur)] if any(
        v is not None for v in run.best_seen) else []
    if best is None:
        parts.append("<p class='decision no'>No feasible thresholds were found: keep the current control.</p>")
    else:
        if run.improved is False and run.gate is None:
            parts.append(f"<p class='decision no' id='not-improved'>Not improved: "
                         f"{html.escape(run.improved_reason)}. Keep the {html.escape(base.label)}; no "
                         f"rules were exported. Below: the best safe candidate against it.</p>")
        parts.append(_cards(run))
        parts.append(_figures(run, base, best))
        parts.append(_storage(run, base, best))
        parts.append(_limits(run, best))
        parts.append(_limits_cost(run))
        parts.append(_bands(run, best))
        parts.append(_periods(run, base, best))
        rows = []
        for b, o in zip(base.per_scenario, best.per_scenario):
            rows.append([b["name"], _fmt(b["weight"], 3), _fmt(b["cost"]), _fmt(o["cost"]),
                         _fmt(b["cost"] - o["cost"]) if b["cost"] is not None and o["cost"] is not None else "-",
                         "yes" if o["feasible"] else "NO"])
        parts.append("<h2>Cost per demand scenario</h2>" + _table(
            ["scenario", "weight", f"{base.label} {cur}/day", f"optimised {cur}/day", f"saving {cur}/day",
             "safe"], rows, "scenarios",
            "Each demand day the rules were learned on, with its weight in the objective."))
        parts.append(_trend(run))
        parts.append(_multiday(run))
        charts = [fig_pumps(run), *fig_sensors(run), fig_tanks(run)]
        if run.multiday.get("times_h"):
            charts.append(fig_multiday(run))
        if run.trend:
            charts.append(fig_trend(run))
        parts.append("<h2>How the pumps, pressures and tanks behave</h2>")
        parts += [_chart_html(i, c) for i, c in enumerate(charts)]
        if decision(run).deploy:
            df = scada_frame(run, unit)
            parts.append("<h2>Thresholds as exported (what the operator loads)</h2>" + _table(
                list(df.columns), df.values.tolist(), "thresholds",
                f"The SCADA export (scada.csv) row for row, pressures in {unit}."))
        else:
            parts.append(_held(run, unit))
    parts.append("<section id='appendix'><h2>Appendix: the engineer's details</h2>")
    parts += [_chart_html(len(charts) + i, c) for i, c in enumerate(appendix)]
    if best is not None:
        parts.append(_safety(run, base, best))
    parts.append(_provenance(run))
    parts.append("</section><pre id='js-errors' style='color:#b42318'></pre>")
    n_charts = len(charts) + len(appendix)
    lib = ""
    if n_charts:
        lib = (f"<script type='application/octet-stream' id='plotly-gz'>{plotly_gz_b64()}</script>" if compress
               else f"<script>{get_plotlyjs()}</script>")
    loader = LOADER.replace("CONFIG", json.dumps(PLOTLY_CONFIG)).replace("PRINT_W", str(PRINT_WIDTH_PX))
    if not compress:  # plotly.js is already there: draw at once
        loader = loader.replace("var b64=document.getElementById('plotly-gz');", "var b64=null;draw();return;")
    title = html.escape(f"wdn-control report: {run.site or run.network}")
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{title}</title>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<style>{CSS}</style>{GUARD}</head><body><main>{''.join(parts)}</main>{lib}{loader}</body></html>")


def _safety(run: RunRecord, base: ResultRecord, best: ResultRecord) -> str:
    rows = []
    for b, o in zip(base.per_scenario, best.per_scenario):
        mp_b, mp_o = b.get("min_pressure") or {}, o.get("min_pressure") or {}
        rows.append([b["name"], f"{_fmt(mp_b.get('value_m'))} m at {mp_b.get('node', '-')}",
                     f"{_fmt(mp_o.get('value_m'))} m at {mp_o.get('node', '-')} ({mp_o.get('time', '-')})",
                     "; ".join(v["message"] for v in o["violations"]) or "none"])
    out = ["<h3>Safety margins per scenario</h3>", _table(
        ["scenario", f"lowest service pressure, {base.label}", "lowest service pressure, optimised", "violations"],
        rows, "safety", "The lowest pressure at a demand junction on each scenario, and any failed check.")]
    trows = []
    for b, o in zip(base.per_scenario, best.per_scenario):
        for t, bt in zip(o["tanks"], b["tanks"]):
            trows.append([o["name"], t["tank"], _fmt(t["start_m"]), _fmt(bt["end_m"]), _fmt(t["end_m"]),
                          _signed(t["end_m"] - t["start_m"]), _fmt(t["min_m"]), _fmt(t["min_limit_m"])])
    out.append(_table(["scenario", "tank", "start", f"end, {base.label}", "end, optimised", "end − start, optimised",
                       "lowest", "minimum"], trows, "tanks", "Tank levels on every scenario, m above the tank bottom."))
    lrows = []
    lim = None
    for o in best.per_scenario:
        lim = o.get("limits")
        if not lim:
            continue
        low = lim.get("lowest_floor") or {}
        held = [t["tank"] for t in lim["tanks"] if t["held_to_today"]]
        lrows.append([o["name"], "per day, against the current control" if lim["calibrated"] else "plain",
                      f"{_fmt(lim['service_pressure_m'])} m ({lim['junctions_below_service']} junctions "
                      f"below it today keep today's minimum less the allowance)",
                      f"{_fmt(low.get('value_m'))} m at {low.get('node', '-')}",
                      ", ".join(held) or "none",
                      "; ".join(f"{w['code']} at {w['time']}" for w in lim["tolerated_warnings"]) or "none"])
    if lrows and lim:
        out.append(_table(["scenario", "limits", "pressure floor", "lowest floor",
                           "tanks held to today's lowest level",
                           f"EPANET warnings the current control raises (tolerated within "
                           f"{_fmt(lim['warning_window_minutes'], 0)} min)"], lrows, "limits-per-day",
                          "Limits that applied on each day, set against the current control on that day."))
    ref_b, ref_o = base.per_scenario[0], best.per_scenario[0]
    prow = [[p["pump"], bp["starts"], p["starts"], _fmt(bp["hours_on"]), _fmt(p["hours_on"]),
             _fmt(bp["energy_kwh"], 0), _fmt(p["energy_kwh"], 0)]
            for p, bp in zip(ref_o["pumps"], ref_b["pumps"])]
    out.append(_table(["pump", f"starts, {base.label}", "starts, optimised", f"hours ON, {base.label}",
                       "hours ON, optimised", f"kWh, {base.label}", "kWh, optimised"], prow, "pumps",
                      f"Each pump on {_ref_day(run)} ({ref_o['name']})."))
    return "".join(out)


def _provenance(run: RunRecord) -> str:
    sc = ", ".join(f"{s.name} ({s.weight:.3f})" for s in run.scenarios)
    rows = [["network", run.network], ["config hash", run.config_hash],
            ["scenarios (weight)", sc],
            ["demand data", "synthetic (generated)" if run.synthetic_demand else "the site's history"],
            ["method", ("random search" if run.acquisition == "random"
                        else f"RF-SMBO, {run.acquisition}") + f", {run.mode}"
             + (f"; {run.optimizer}" if run.optimizer else "")],
            ["evaluations", f"{run.evaluations} ({run.initial_design} initial + budget {run.budget}; "
                            f"{run.feasible_evaluations} feasible)"],
            ["where the proposals came from", describe_sources(run.proposal_sources)
             if run.proposal_sources else "-"],
            ["seed", run.seed], ["created", run.created_at], ["software", run.software],
            ["cost of the exported INP (reference day)", _fmt(run.best.exported_inp_cost if run.best else None)]]
    return "<h3>Provenance</h3>" + _table(["item", "value"], rows, "provenance",
                                          "Where every figure of this report comes from.")


def write_report(run_dir: str | Path, out: str | Path | None = None, unit: str | None = None) -> Path:
    """Write ``report.html`` of a run folder (or to ``out``); pressures in ``unit``, by
    default the site's export unit (the INP's for a run whose site is gone: psi for US
    flow units, else m), as its exports have them."""
    run = read_run(run_dir)
    target = Path(out) if out else Path(run_dir) / "report.html"
    check_output(target, "--out")
    try:
        cfg = load_site(run.config_path, network=False).cfg
    except (WdnError, OSError):
        cfg = None  # a run whose site is gone still gets its report
    if cfg is not None:
        check_target(target, cfg, "--out")  # never over the site's own files
    if unit is None:
        unit = inp_pressure_unit(run.flow_units) if run.flow_units else "m"
        try:
            site = load_site(run.config_path)
            unit = site.cfg.export.unit_for(site.info.flow_units)
        except (WdnError, OSError):
            pass
    return write_atomic(target, render_report(run, unit=unit))


__all__ = ["render_report", "write_report", "PLOTLY_CONFIG"]
