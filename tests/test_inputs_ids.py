"""Ids and names that break exports: pump ids that differ only in characters a rule id
cannot hold, long ids with a shared prefix, site names with a backslash or a newline.

Independent path: EPANET 2.3 runs the exported INP as a file (``ENrunproject``) and its
energy report gives the cost, which must be what the evaluator scored.
"""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from conftest import NET3_INP, site_text
from epanet_reference import parse_energy_report, run_file

from wdn_control.formats.inpfile import write_inp
from wdn_control.formats.rules import MAX_ID, rule_id
from wdn_control.model.site import load_site
from wdn_control.simulation.evaluator import Evaluator


def renamed_net3(tmp_path, new10: str, new335: str):
    """Net3 with pump 10 and pump 335 renamed (its [PUMPS], [STATUS] and [CONTROLS] lines),
    and the demo config pointing at it with the new ids."""
    lines = NET3_INP.read_text().splitlines()
    section, out = "", []
    for ln in lines:
        if ln.startswith("["):
            section = ln.strip()
        tok = ln.split()
        if section in ("[PUMPS]", "[STATUS]") and tok and tok[0] in ("10", "335"):
            ln = ln.replace(tok[0], new10 if tok[0] == "10" else new335, 1)
        elif section == "[CONTROLS]" and len(tok) > 1 and tok[0] == "Link" and tok[1] in ("10", "335"):
            ln = f"Link {new10 if tok[1] == '10' else new335} " + " ".join(tok[2:])
        out.append(ln)
    inp = tmp_path / "renamed.inp"
    inp.write_text("\n".join(out) + "\n")
    cfg = tmp_path / "site.toml"
    cfg.write_text(site_text((str(NET3_INP), str(inp)), ('id = "10"', f'id = "{new10}"'),
                             ('id = "335"', f'id = "{new335}"')))
    return load_site(cfg)


def readable_part(pump: str) -> str:
    """What a rule id kept of a pump id before the hash suffix (the old scheme)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", pump)[: MAX_ID - len("_NIGHT_OFF")]


@pytest.mark.parametrize("a,b", [("P<1>", "P(1)"),
                                 ("PUMPING-STATION-NORTH-LINE-01-A", "PUMPING-STATION-NORTH-LINE-01-B")])
def test_distinct_rules_and_exported_inp_costs_what_was_scored(tmp_path, a, b):
    assert readable_part(a) == readable_part(b)  # the ids a cut-and-replace scheme collides on
    site = renamed_net3(tmp_path, a, b)
    with Evaluator(site.cfg, site.info) as ev:
        sp = ev.space
        rng = np.random.default_rng(7)
        points = [sp.midpoint()] + [sp.repair(rng.uniform(sp.lower_bounds, sp.upper_bounds), True)
                                    for _ in range(2)]
        for x in points:
            res = ev.evaluate(x)
            text = ev.inp_text(x).text
            ids = re.findall(r"^RULE (\S+)$", text, re.M)
            # a window across midnight is two rules (test_problem)
            assert len(set(ids)) == len(ids) == 2 * sum(2 if q.period.wraps else 1 for q in sp.pairs)
            assert all(len(i) <= MAX_ID for i in ids)
            assert f"PUMP {a} STATUS" in text and f"PUMP {b} STATUS" in text
            rep = parse_energy_report(run_file(text))
            assert rep.version.startswith("2.3")
            assert rep.total_cost == pytest.approx(res.energy_cost, rel=1e-3), (x, res.reasons)
            per_pump = {p.pump: p.cost for p in res.per_scenario[0].run.pumps}
            for pid in (a, b):
                assert rep.pump_cost[pid] == pytest.approx(per_pump[pid], rel=1e-3, abs=0.01)


def test_rule_ids_unique_by_construction():
    ids = {rule_id(p, per, k) for p in ("P<1>", "P(1)", "P 1", "p<1>", "X" * 31, "X" * 30 + "Y")
           for per in ("day", "night", "DAY", "averyverylongperiodname") for k in ("ON", "OFF")}
    assert len(ids) == 6 * 4 * 2
    assert all(len(i) <= MAX_ID and re.fullmatch(r"[A-Za-z0-9_.-]+", i) for i in ids)
    assert rule_id("P<1>", "day", "ON") == rule_id("P<1>", "day", "ON")  # stable


@pytest.mark.parametrize("name", ["Bari\\Nord", "Bari\\1\\g<0>", "north\n[JUNCTIONS]\n 999 1 0 ;",
                                  "a\r\n[END]"])
def test_site_names_do_not_break_the_inp(demo_site, name):
    cfg = replace(demo_site.cfg, name=name)
    ev = Evaluator(cfg, demo_site.info)
    try:
        x = ev.space.midpoint()
        text = ev.inp_text(x).text
        base = write_inp(cfg, demo_site.info).text
    finally:
        ev.close()
    for t in (text, base):
        sections = re.findall(r"^\[[A-Z]+\]", t, re.M)
        assert sections.count("[JUNCTIONS]") == 1 and sections.count("[END]") == 1
        title = t.split("[TITLE]\n", 1)[1].splitlines()[0]
        assert title.startswith("wdn-control: site ") and "\n" not in title
        if "\\" in name:
            assert name in title  # kept as written, not read as a regex escape
    rep = parse_energy_report(run_file(text))  # EPANET still reads the file
    assert rep.total_cost > 0
