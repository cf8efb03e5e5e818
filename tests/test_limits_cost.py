"""What each limit costs (optimize/limits.py): by hand, through the journal and the store,
and on a real run of the demo, whose evaluations.jsonl and report say it."""

from __future__ import annotations

import json
import math

import pytest

from wdn_control.optimize.journal import JsonlJournal, Record
from wdn_control.optimize.limits import LimitCost, limits_cost, sole_limit
from wdn_control.optimize.optimizer import Trial
from wdn_control.records.run import RunRecord
from wdn_control.report.html import _limits_cost


def t(cost: float, *failed: tuple, phase: str = "smbo") -> Trial:
    return Trial((0.0,), cost, not failed, phase, tuple(f[0] for f in failed), margin=0.0,
                 failed=tuple(failed))


def test_limits_cost_by_hand():
    """A feasible best at 100; candidates that failed one floor, one tank's end level or a
    pump's starts alone are that limit's; one that failed two limits, one check at three
    junctions, an EPANET warning or a failed day, or a batch's lie, is no limit's."""
    J1 = ("min_pressure", "J1", -0.30, 20.0, 1)
    trials = [
        t(100.0), t(104.0),
        t(90.0, J1), t(95.0, ("min_pressure", "J1", -0.10, 20.0, 1)),
        t(90.0, ("min_pressure", "J1", -0.05, 20.0, 1)),  # as cheap, a nearer miss: the one named
        t(98.0, ("tank_end_level", "T1", -0.05, 3.0, 1)),
        t(99.0, ("pump_starts", "P1", -2.0, 6.0, 1)),
        t(120.0, ("tank_min_level", "T2", -0.2, 1.0, 1)),  # refused, but dearer than the best
        t(50.0, J1, ("tank_end_level", "T1", -0.5, 3.0, 1)),  # two limits
        t(60.0, ("min_pressure", "J2", -1.0, 20.0, 3)),  # three junctions below their floors
        t(40.0, ("epanet_warning", "warning 6", -1.0, 0.0, 1)),
        t(30.0, ("simulation", "EPANET", -1.0, 0.0, 1)),
        t(10.0, ("min_pressure", "J1", -0.01, 20.0, 1), phase="lie"),
        Trial((0.0,), math.nan, False, "smbo", ("x",), failed=(J1,)),  # no cost: nothing to say
    ]
    got = limits_cost(trials)
    assert got == (
        LimitCost("min_pressure", "J1", 20.0, 3, 90.0, 0.05, 100.0, 10.0),
        LimitCost("tank_end_level", "T1", 3.0, 1, 98.0, 0.05, 100.0, 2.0),
        LimitCost("pump_starts", "P1", 6.0, 1, 99.0, 2.0, 100.0, 1.0),
        LimitCost("tank_min_level", "T2", 1.0, 1, 120.0, 0.2, 100.0, -20.0),
    )
    assert got[2].unit == "starts" and got[0].unit == "m"
    # against the rules the run recommends (its best passed the week too: dearer)
    assert limits_cost(trials, best_cost=110.0)[0].saving == pytest.approx(20.0)
    assert limits_cost([t(90.0, J1)])[0].saving is None  # nothing feasible, nothing given
    assert sole_limit(t(100.0)) is None


def test_failed_limits_survive_the_journal_and_the_store(tmp_path):
    from wdn_control.ops.store import Store, StoreJournal

    rec = Record(0, t(90.0, ("min_pressure", "J1", -0.3, 20.0, 1), ("tank_end_level", "T1", -0.05, 3.0, 1)))
    j = JsonlJournal(tmp_path / "e.jsonl", ("a",))
    j.append([rec])
    assert j.replay()[0].trial.failed == rec.trial.failed
    with Store(tmp_path / "s.sqlite", "demo", create=True) as st:
        rid = st.start_run("demo", "2026-12-01", "h", str)
        sj = StoreJournal(st, rid, ("a",))
        sj.append([rec])
        assert sj.replay()[0].trial.failed == rec.trial.failed


def test_a_store_written_before_failed_limits_gains_the_column_and_reads(tmp_path):
    """A store of the release before: its evaluations table has no ``failed``; read-only it
    reads as none failed, and the next writer adds the column."""
    import sqlite3

    from wdn_control.ops.store import Store

    db = tmp_path / "s.sqlite"
    with Store(db, "demo", create=True) as st:
        rid = st.start_run("demo", "2026-12-01", "h", str)
        st.add_evaluations(rid, [{"i": 0, "phase": "initial", "x": {"a": 1.0}, "cost": 5.0,
                                  "feasible": True, "reasons": [], "wall_s": 0.1,
                                  "acquisition": None, "margin": 0.2}])
    con = sqlite3.connect(db)
    con.execute("ALTER TABLE evaluations DROP COLUMN failed")
    con.commit()
    con.close()
    with Store(db, "demo", read_only=True) as st:
        assert st.evaluations(rid)[0]["failed"] == []
    with Store(db, "demo") as st:
        assert st.evaluations(rid)[0]["failed"] == []
    con = sqlite3.connect(db)
    assert "failed" in {r[1] for r in con.execute("PRAGMA table_info(evaluations)")}
    con.close()


@pytest.mark.slow
def test_a_demo_run_says_what_its_limits_cost(demo_report):
    """The demo run's limits_cost, checked against its own evaluations.jsonl through the
    evaluator's words (each record's reasons), not its structured ``failed``: a limit's
    candidates are the records whose every reason is that limit's; the cheapest is one of them;
    its saving is against the run's best. The report tables the ones that cost money."""
    out, run = demo_report
    log = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    lc = run["limits_cost"]
    assert lc, "the demo's short run refuses candidates on a tank's end level alone"
    said = {"min_pressure": "pressure at junction {} fell", "tank_min_level": "tank {} fell to",
            "tank_end_level": "tank {} ended the day", "pump_starts": "pump {} started"}

    def only(r: dict, phrase: str) -> bool:  # every reason (one per scenario) is this limit
        return bool(r["reasons"]) and all(
            (x.split(": ", 1)[1] if len(run["scenarios"]) > 1 else x).startswith(phrase)
            for x in r["reasons"])

    for c in lc:
        phrase = said[c["check"]].format(c["subject"])
        alone = [r for r in log if not r["feasible"] and r["cost"] is not None and only(r, phrase)]
        assert len(alone) == c["candidates"], (c, alone)
        assert min(r["cost"] for r in alone) == pytest.approx(c["cost"], abs=1e-6)
        assert c["best_cost"] == pytest.approx(run["best"]["cost"], abs=1e-6)
        assert c["saving"] == pytest.approx(run["best"]["cost"] - c["cost"], abs=1e-6)
        assert c["shortfall"] > 0
    assert [c["cost"] for c in lc] == sorted(c["cost"] for c in lc)
    html = _limits_cost(RunRecord.from_json(run))
    costly = [c for c in lc if c["saving"] > 0]
    for c in costly:
        assert f"{c['cost']:,.2f} EUR/day" in html and f"{c['saving']:,.2f} EUR/day" in html
    assert "id='limits-cost'" in html
    free = sum(c["saving"] <= 0 for c in lc)
    assert (f"{free} other limit" in html) == (free > 0)
