"""Never worse than today: ``optimize`` exports rules only when its best safe candidate
beats the baseline on the same scenarios, by the nightly gate's own test."""

from __future__ import annotations

import json
from dataclasses import replace

from wdn_control.model.config import Grid
from wdn_control.model.network import check_config
from wdn_control.model.site import Site
from wdn_control.ops.gate import gate
from wdn_control.ops.jobs import optimize_folder, plan_of
from wdn_control.records.run import ResultRecord, RunRecord, savings


def test_nothing_beats_today_nothing_exported(demo_site, tmp_path):
    """Pump 335 on tank 1 may only switch ON below 6.0-6.2 m and OFF above 6.5-6.7 m: it
    pumps more than today's 5.21/5.82 m controls, so every safe candidate costs more."""
    p = replace(demo_site.cfg.pumps[1], sensor="1", lower=Grid(6.0, 6.2, 0.1),
                upper=Grid(6.5, 6.7, 0.1))
    cfg = check_config(replace(demo_site.cfg, pumps=(p,),
                               optimizer=replace(demo_site.cfg.optimizer, initial_design=3),
                               execution=replace(demo_site.cfg.execution, executor="serial")),
                       demo_site.info)
    site = Site(cfg, demo_site.info)
    out = optimize_folder(site, tmp_path / "run", plan_of(site, budget=2, seed=1))
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["best"] is not None and run["best"]["feasible"]
    assert run["best"]["cost"] > run["baseline"]["cost"]
    assert run["improved"] is False and out.run.improved is False
    assert not gate(out.run, 0.0).passed
    names = {f.name for f in (tmp_path / "run").iterdir()}
    assert names == {"run.json", "evaluations.jsonl", "report.html", "README.txt"}
    assert (tmp_path / "run" / "README.txt").read_text().splitlines()[2] == "HELD: nothing to load from this folder."
    page = (tmp_path / "run" / "report.html").read_text()
    assert "id='not-improved'" in page and "no rules were exported" in page


def test_improved_when_the_gate_would_pass(demo_site, tmp_path):
    cfg = replace(demo_site.cfg, optimizer=replace(demo_site.cfg.optimizer, initial_design=2),
                  execution=replace(demo_site.cfg.execution, executor="serial"))
    site = Site(cfg, demo_site.info)
    out = optimize_folder(site, tmp_path / "run", plan_of(site, budget=0, seed=5))
    run = out.run
    assert run.best.cost < run.baseline.cost
    assert run.improved is True and gate(run, 0.0).passed
    assert {"rules.txt", "rules.inp", "scada.csv"} <= {f.name for f in (tmp_path / "run").iterdir()}
    # an optimize run's README.txt says how to go back without a command that needs [nightly]
    readme = (tmp_path / "run" / "README.txt").read_text()
    assert "Decision: DEPLOY" in readme and "rollback --config" not in readme
    assert "To go back, load the control that was in force before these rules" in readme


def test_improved_by_hand():
    """``improved`` is the gate with no margin: hand cases, safe and unsafe baselines, no best."""
    def run(base_cost, base_ok, best_cost, best_ok=True):
        best = None if best_cost is None else ResultRecord("optimised", best_cost, best_ok, None,
                                                           "mean", ({},))
        return RunRecord("n.inp", "h", "t", "s", "discrete", "ei", 1, "EUR", (), "mean", (),
                         ResultRecord("current control", base_cost, base_ok, None, "mean", ({},)),
                         best, None)
    cases = [run(100, True, 99), run(100, True, 100), run(100, True, 100.01),
             run(100, False, 120), run(100, True, None), run(100, False, None)]
    # a tie (100 against 100) does not beat today's control: nothing is exported as optimised
    assert [gate(r, 0.0).passed for r in cases] == [True, False, False, True, False, False]
    assert not gate(run(100, True, 99.5), 0.01).passed and gate(run(100, True, 99), 0.01).passed
    # a baseline that costs nothing (its stored water pays its energy): a saving, no share
    g = gate(run(0.0, True, -0.02), 0.0)
    assert g.passed and "saving 0.02 EUR/day)" in g.reason and "%" not in g.reason
    assert savings(0.0, -0.02).percent is None and savings(-1.0, -2.0).percent is None
    assert savings(100.0, 99.0).percent == 1.0
