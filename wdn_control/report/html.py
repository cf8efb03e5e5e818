"""The manager's report: one self-contained HTML file (plotly.js inlined, opens offline).

Every number and curve comes from the run's record (``run.json``); nothing is recomputed
here. Headline figures carry element ids (``cost-current``,
``cost-optimised``, ``saving-day``, ``saving-year``, ``saving-percent``) so that a test
can read them back from the rendered page.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import plotly.graph_objects as go
import plotly.io as pio

from wdn_control.export.scada import scada_frame
from wdn_control.fileio import write_atomic
from wdn_control.records.run import (
    GateRecord,
    ResultRecord,
    RunRecord,
    ThresholdRecord,
    read_run,
)

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0;color:#1d2733;background:#f5f7fa}
main{max-width:1180px;margin:0 auto;padding:24px}
h1{font-size:26px;margin:0 0 4px} h2{font-size:19px;margin:28px 0 8px;border-bottom:1px solid #d5dbe3;padding-bottom:4px}
.sub{color:#5b6b7c;margin:0 0 18px}
.cards{display:grid;grid-template-columns:repeat(auto-fit,minmax(190px,1fr));gap:12px}
.card{background:#fff;border-radius:8px;padding:14px 16px;box-shadow:0 1px 3px rgba(0,0,0,.08)}
.card .k{color:#5b6b7c;font-size:13px} .card .v{font-size:24px;font-weight:600;margin-top:4px}
.good{color:#157a3c} .bad{color:#b42318}
table{border-collapse:collapse;background:#fff;font-size:13px;width:100%}
th,td{border:1px solid #dde3ea;padding:5px 8px;text-align:right} th{background:#eef2f6} td:first-child,th:first-child{text-align:left}
.chart{background:#fff;border-radius:8px;margin:10px 0;padding:6px}
.verdict{padding:10px 14px;border-radius:8px;margin:14px 0;font-weight:600}
.verdict.ok{background:#e3f4e8;color:#157a3c} .verdict.no{background:#fdecea;color:#b42318}
small{color:#5b6b7c}
"""

GUARD = """<script>window.__wdnErrors=[];window.addEventListener('error',function(e){
window.__wdnErrors.push(String(e.message||e));var p=document.getElementById('js-errors');
if(p){p.textContent=window.__wdnErrors.join('\\n');}});</script>"""

DONE = """<script>(function(){var n=document.querySelectorAll('.js-plotly-plot').length;
document.body.setAttribute('data-charts',String(n));
var p=document.getElementById('js-errors');if(p){p.textContent=(window.__wdnErrors||[]).join('\\n');}})();</script>"""


def _fmt(v: float | None, nd: int = 2) -> str:
    return "-" if v is None else f"{v:,.{nd}f}"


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


def _layout(fig: go.Figure, title: str, ytitle: str, height: int = 320) -> go.Figure:
    fig.update_layout(title=title, height=height, margin=dict(l=60, r=20, t=50, b=40),
                      xaxis_title="hour of the day", yaxis_title=ytitle, template="plotly_white",
                      legend=dict(orientation="h", y=-0.2))
    return fig


def fig_best_seen(runs: list[RunRecord], currency: str) -> go.Figure:
    fig = go.Figure()
    for run in runs:
        ys = list(run.best_seen)
        fig.add_trace(go.Scatter(x=list(range(1, len(ys) + 1)), y=ys, mode="lines",
                                 name=f"{run.acquisition} ({run.mode})"))
    base = runs[0].baseline
    fig.add_hline(y=base.cost, line_dash="dash", line_color="#555", annotation_text=base.label)
    fig.add_vline(x=runs[0].initial_design, line_dash="dot", line_color="#999")
    _layout(fig, "Best cost found against simulations run", f"{currency} per day")
    fig.update_layout(xaxis_title="evaluations")
    return fig


def fig_pumps(run: RunRecord) -> go.Figure:
    assert run.best is not None
    bt, ot = run.baseline.trace, run.best.trace
    pumps = list(dict.fromkeys(t.pump for t in run.best.thresholds))
    fig = go.Figure()
    for k, p in enumerate(pumps):
        off = 2.5 * (len(pumps) - 1 - k)
        for tr, name, dash in ((bt, "current", "dot"), (ot, "optimised", "solid")):
            xs, ys = _step(tr["times_s"], [off + v * (0.9 if name == "current" else 1.0) for v in tr["pumps"][p]])
            fig.add_trace(go.Scatter(x=xs, y=ys, mode="lines", name=f"pump {p} {name}",
                                     line=dict(dash=dash, width=2)))
    fig.update_yaxes(tickvals=[2.5 * (len(pumps) - 1 - k) + 0.5 for k in range(len(pumps))],
                     ticktext=[f"pump {p}" for p in pumps])
    return _layout(fig, "Pump ON/OFF over the reference day (current vs optimised)", "",
                   height=160 + 70 * len(pumps))


def fig_sensors(run: RunRecord) -> list[go.Figure]:
    assert run.best is not None
    bt, ot = run.baseline.trace, run.best.trace
    figs = []
    by_sensor: dict[str, list[ThresholdRecord]] = {}
    for t in run.best.thresholds:
        by_sensor.setdefault(t.sensor, []).append(t)
    for s, ths in by_sensor.items():
        fig = go.Figure()
        what = ths[0].quantity  # "level" for a tank sensor
        for tr, name, dash in ((bt, "current control", "dot"), (ot, "optimised", "solid")):
            fig.add_trace(go.Scatter(x=[t / 3600 for t in tr["times_s"]], y=tr["sensors_m"][s],
                                     mode="lines", name=f"{what}, {name}", line=dict(dash=dash)))
        for t in ths:
            for v, color, side in ((t.on_below_m, "#157a3c", "ON below"), (t.off_above_m, "#b42318", "OFF above")):
                xs, ys = _window_line(t, v)
                fig.add_trace(go.Scatter(x=xs, y=ys, mode="lines", line=dict(color=color, dash="dash"),
                                         name=f"{t.pump} {t.period} {side}"))
        figs.append(_layout(fig, f"Level of tank {s} with its switching thresholds" if what == "level"
                            else f"Pressure at sensor {s} with its switching thresholds",
                            "m above tank bottom" if what == "level" else "m of head"))
    return figs


def _window_line(t: ThresholdRecord, v: float) -> tuple[list[float | None], list[float | None]]:
    h = lambda s: int(s[:2]) + int(s[3:]) / 60  # noqa: E731
    a, b = h(t.start), h(t.end)
    if a < b:
        return [a, b], [v, v]
    return [a, 24, None, 0, b], [v, v, None, v, v]  # across midnight


def fig_tanks(run: RunRecord) -> go.Figure:
    assert run.best is not None
    bt, ot = run.baseline.trace, run.best.trace
    tanks = run.best.per_scenario[0]["tanks"]
    fig = go.Figure()
    palette = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"]
    for i, t in enumerate(tanks[:12]):
        c = palette[i % len(palette)]
        name = t["tank"]
        for tr, lab, dash in ((bt, "current", "dot"), (ot, "optimised", "solid")):
            fig.add_trace(go.Scatter(x=[x / 3600 for x in tr["times_s"]], y=tr["tanks_m"][name],
                                     mode="lines", line=dict(color=c, dash=dash), name=f"tank {name} {lab}"))
        fig.add_trace(go.Scatter(x=[0, 24], y=[t["start_m"]] * 2, mode="lines", showlegend=False,
                                 line=dict(color=c, width=1, dash="dashdot"), name=f"tank {name} start"))
        fig.add_trace(go.Scatter(x=[0, 24], y=[t["min_limit_m"]] * 2, mode="lines", showlegend=False,
                                 line=dict(color=c, width=1), opacity=0.4, name=f"tank {name} min"))
    return _layout(fig, "Tank levels (dotted: current; solid: optimised; dash-dot: start level; thin: minimum)",
                   "m above tank bottom", height=420)


def _table(headers: list[str], rows: list[list[Any]], tid: str = "") -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table{f" id={tid!r}" if tid else ""}><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def render_report(run: RunRecord, compare: list[RunRecord] | None = None,
                  unit: str = "m", gate: GateRecord | None = None) -> str:
    """The report page as one HTML string.

    Parameters
    ----------
    run : the run's record.
    compare : further runs (other acquisitions) whose best-seen curves join the first figure.
    unit : pressure unit of the thresholds table (as exported to SCADA).
    gate : the safety gate's verdict (nightly runs); default: the record's own.
    """
    gate = gate or run.gate
    cur = run.currency
    base, best = run.baseline, run.best
    parts = [f"<h1>Pump control: {html.escape(run.site or run.network)}</h1>",
             f"<p class='sub'>{html.escape(run.network)} · run of {html.escape(run.created_at)} · "
             f"{len(run.scenarios)} demand scenario(s), objective {html.escape(run.objective)}</p>"]
    if gate is not None:
        cls = "ok" if gate.passed else "no"
        parts.append(f"<div class='verdict {cls}' id='gate'>{html.escape(gate.reason)}</div>")
    figs: list[go.Figure] = []
    if best is None:
        parts.append("<div class='verdict no'>No feasible thresholds were found: keep the current control.</div>")
    else:
        if run.improved is False and gate is None:
            parts.append(f"<div class='verdict no' id='not-improved'>Not improved: the best candidate "
                         f"safe on every scenario costs {_fmt(best.cost)} {cur}/day, not less than "
                         f"the {html.escape(base.label)} ({_fmt(base.cost)} {cur}/day). Keep it; no "
                         f"rules were exported. Below: that candidate against it.</div>")
        sv = run.savings
        assert sv is not None
        label = html.escape(base.label)  # the nightly: deployed rules
        cards = [(label[:1].upper() + label[1:], f"<span id='cost-current'>{_fmt(base.cost)}</span> {cur}/day", ""),
                 ("Optimised", f"<span id='cost-optimised'>{_fmt(best.cost)}</span> {cur}/day", "good"),
                 ("Saving per day", f"<span id='saving-day'>{_fmt(sv.per_day)}</span> {cur}", "good"),
                 ("Saving per year", f"<span id='saving-year'>{_fmt(sv.per_year, 0)}</span> {cur}", "good"),
                 ("Saving", f"<span id='saving-percent'>{_fmt(sv.percent, 1)}</span> %", "good"),
                 ("Energy per day", f"{_fmt(base.energy_kwh, 0)} → <span id='kwh-optimised'>"
                                    f"{_fmt(best.energy_kwh, 0)}</span> kWh", "")]
        parts.append("<div class='cards'>" + "".join(
            f"<div class='card'><div class='k'>{k}</div><div class='v {c}'>{v}</div></div>" for k, v, c in cards)
            + "</div>")
        rows = []
        for b, o in zip(base.per_scenario, best.per_scenario):
            rows.append([b["name"], _fmt(b["weight"], 3), _fmt(b["cost"]), _fmt(o["cost"]),
                         _fmt(b["cost"] - o["cost"]), "yes" if o["feasible"] else "NO"])
        parts.append("<h2>Cost per demand scenario</h2>" + _table(
            ["scenario", "weight", f"current {cur}/day", f"optimised {cur}/day", f"saving {cur}/day",
             "safe"], rows, "scenarios"))
        figs = [fig_best_seen([run] + (compare or []), cur), fig_pumps(run), *fig_sensors(run), fig_tanks(run)]
        parts.append(_safety(base, best))
        df = scada_frame(run, unit)
        parts.append("<h2>Thresholds as exported (what the operator loads)</h2>" + _table(
            list(df.columns), df.values.tolist(), "thresholds"))
    parts.append("<h2>Charts</h2>")
    for i, f in enumerate(figs):
        parts.append("<div class='chart'>" + pio.to_html(
            f, full_html=False, include_plotlyjs=(i == 0), div_id=f"chart-{i}",
            config={"displaylogo": False, "responsive": True}) + "</div>")
    parts.append(_provenance(run))
    parts.append("<pre id='js-errors' style='color:#b42318'></pre>")
    title = html.escape(f"wdn-control report: {run.site or run.network}")
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{title}</title>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<style>{CSS}</style>{GUARD}</head><body><main>{''.join(parts)}</main>{DONE}</body></html>")


def _safety(base: ResultRecord, best: ResultRecord) -> str:
    rows = []
    for b, o in zip(base.per_scenario, best.per_scenario):
        mp_b, mp_o = b.get("min_pressure") or {}, o.get("min_pressure") or {}
        rows.append([b["name"], f"{_fmt(mp_b.get('value_m'))} m at {mp_b.get('node', '-')}",
                     f"{_fmt(mp_o.get('value_m'))} m at {mp_o.get('node', '-')} ({mp_o.get('time', '-')})",
                     "; ".join(v["message"] for v in o["violations"]) or "none"])
    out = ["<h2>Safety margins</h2>", _table(["scenario", "lowest service pressure, current",
                                              "lowest service pressure, optimised", "violations"], rows, "safety")]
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
        out.append("<p><small>Limits that applied on each day (set against the current control on "
                   "that day):</small></p>" + _table(
                       ["scenario", "limits", "pressure floor", "lowest floor", "tanks held to today's lowest level",
                        f"EPANET warnings the current control raises (tolerated within "
                        f"{_fmt(lim['warning_window_minutes'], 0)} min)"], lrows, "limits"))
    ref_b, ref_o = base.per_scenario[0], best.per_scenario[0]
    trows = [[t["tank"], _fmt(t["start_m"]), _fmt(bt["end_m"]), _fmt(t["end_m"]), _fmt(t["end_m"] - t["start_m"]),
              _fmt(t["min_m"]), _fmt(t["min_limit_m"])] for t, bt in zip(ref_o["tanks"], ref_b["tanks"])]
    out.append(f"<p><small>Tanks on the reference day ({html.escape(ref_o['name'])}), m:</small></p>"
               + _table(["tank", "start", "end, current", "end, optimised", "end − start", "lowest", "minimum"], trows, "tanks"))
    prow = [[p["pump"], bp["starts"], p["starts"], _fmt(bp["hours_on"]), _fmt(p["hours_on"]),
             _fmt(bp["energy_kwh"], 0), _fmt(p["energy_kwh"], 0)]
            for p, bp in zip(ref_o["pumps"], ref_b["pumps"])]
    out.append(_table(["pump", "starts, current", "starts, optimised", "hours ON, current",
                       "hours ON, optimised", "kWh, current", "kWh, optimised"], prow, "pumps"))
    return "".join(out)


def _provenance(run: RunRecord) -> str:
    sc = ", ".join(f"{s.name} ({s.weight:.3f})" for s in run.scenarios)
    rows = [["network", run.network], ["config hash", run.config_hash],
            ["scenarios (weight)", sc],
            ["method", ("random search" if run.acquisition == "random"
                        else f"RF-SMBO, {run.acquisition}") + f", {run.mode}"],
            ["evaluations", f"{run.evaluations} ({run.initial_design} initial + budget {run.budget}; "
                            f"{run.feasible_evaluations} feasible)"],
            ["seed", run.seed], ["created", run.created_at], ["software", run.software],
            ["cost of the exported INP (reference day)", _fmt(run.best.exported_inp_cost if run.best else None)]]
    return "<h2>Provenance</h2>" + _table(["", ""], rows, "provenance")


def write_report(run_dir: str | Path, out: str | Path | None = None, unit: str = "m") -> Path:
    """Write ``report.html`` of a run folder (or to ``out``)."""
    run = read_run(run_dir)
    target = Path(out) if out else Path(run_dir) / "report.html"
    return write_atomic(target, render_report(run, unit=unit))


__all__ = ["render_report", "write_report"]
