"""EPANET projects in threads of one process, as a fleet's nights run them (two nights
at once, each opening its own projects): every valid INP opens, and runs side by side
give the run of a project alone.

Without the lock around EN_open, EPANET 2.3's reader fails now and then on a valid file
("Error 213: invalid option value Duration"): 2 of 120 opens in four threads here.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
from conftest import NET3_INP

from wdn_control import epanet


def _open(tmp: Path, k: int) -> epanet.Project:
    path = tmp / f"m{k}.inp"
    path.write_text(NET3_INP.read_text())
    return epanet.Project(path)


def _heads(p: epanet.Project) -> np.ndarray:
    """Every node's head at every hydraulic step of a whole run."""
    p.open_hydraulics()
    p.init_hydraulics()
    n, rows = p.count(epanet.NODECOUNT), []
    while True:
        p.run_hydraulics()
        rows.append([p.node_value(i, epanet.HEAD) for i in range(1, n + 1)])
        if p.next_hydraulics()[0] <= 0:
            return np.array(rows)


def _threads(f, n: int = 4) -> None:
    ts = [threading.Thread(target=f, args=(k,)) for k in range(n)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()


def test_projects_opened_in_four_threads_at_once_all_open(tmp_path):
    errors: list[str] = []

    def opener(k: int) -> None:
        for j in range(40):
            try:
                _open(tmp_path, 100 * k + j).close()
            except epanet.EpanetError as exc:
                errors.append(str(exc))

    _threads(opener)
    assert errors == []


def test_runs_side_by_side_equal_a_run_alone(tmp_path):
    alone = _heads(_open(tmp_path, 0))
    projects = [_open(tmp_path, k + 1) for k in range(4)]
    got: dict[tuple[int, int], np.ndarray] = {}

    def runner(k: int) -> None:
        for j in range(5):
            got[k, j] = _heads(projects[k])

    _threads(runner)
    for p in projects:
        p.close()
    assert len(got) == 20
    for heads in got.values():
        assert heads.shape == alone.shape and np.array_equal(heads, alone)
