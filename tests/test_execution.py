"""Execution backends: serial, local processes and Dask give the same results for the
same proposals; a worker killed mid-run loses nothing and doubles nothing."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
from conftest import proc_state

from wdn_control.ops.execution import DaskExecutor, Job, ProcessExecutor, SerialExecutor, job_of
from wdn_control.optimize.journal import JsonlJournal
from wdn_control.optimize.loop import run_loop
from wdn_control.optimize.methods import make_optimizer
from wdn_control.optimize.space import SearchSpace
from wdn_control.simulation.evaluator import Evaluator

# what a worker is asked here is a builtin (os.getpid, eval), never a function of this
# module: unpickling one would import this module and its conftest in every worker

def pids(px: ProcessExecutor) -> list[int]:
    """The process ids of a pool's workers (each answers a few of many small tasks)."""
    tasks = [px.pool.submit(os.getpid) for _ in range(4 * px.workers)]
    return sorted({t.result() for t in tasks})


def kill_in_an_evaluation(pid: int, idle: threading.Event, limit: float = 60) -> None:
    """SIGKILL pool worker ``pid`` in its first evaluation: seen asleep waiting for a
    task (``idle`` is set then, and the batch may start), then on a CPU at four looks
    5 ms apart. Its three evaluations of the batch (0.25 s each) follow one another
    without a pause long enough to be seen, hence the look before the batch starts."""
    t0, run = time.time(), -1
    while time.time() - t0 < limit:
        st = proc_state(pid)
        if not st:
            return
        if not idle.is_set():
            if st == "S":
                run = 0
                idle.set()
        elif st == "R":
            run += 1
            if run >= 4:
                os.kill(pid, signal.SIGKILL)
                return
        else:
            run = 0
        time.sleep(0.005)


def points(space, n, seed=0):
    rng = np.random.default_rng(seed)
    return [space.repair(rng.uniform(space.lower_bounds, space.upper_bounds), True) for _ in range(n)]


def same(a, b):
    assert a.feasible == b.feasible and a.reasons == b.reasons
    np.testing.assert_allclose([s.cost for s in a.per_scenario], [s.cost for s in b.per_scenario], rtol=1e-12)


@pytest.fixture(scope="module")
def demo_job(demo_site):
    from wdn_control.ops.jobs import make_evaluator
    ev = make_evaluator(demo_site)
    yield ev, job_of(ev)  # what a run gives its workers
    ev.close()


WNTR_LOADED = "'wntr' in __import__('sys').modules"


@pytest.mark.slow
def test_dask_local_cluster_equals_serial(demo_job):
    """A run's Dask workers (given its INP texts) give the serial numbers, in two other
    processes, and have not read the INP (no WNTR imported)."""
    from wdn_control.ops.execution import make_executor

    ev, _ = demo_job
    xs = points(ev.space, 6)
    serial = SerialExecutor(ev).evaluate_batch(xs)
    dx = make_executor("dask", ev, 2)
    try:
        assert dx.workers == 2
        got = dx.evaluate_batch(xs)
        pids = set(dx.client.run(os.getpid).values())
        loaded = dx.client.run(eval, WNTR_LOADED)
    finally:
        dx.close()
    assert len(pids) == 2 and os.getpid() not in pids
    assert not any(loaded.values()), loaded
    for a, b in zip(serial, got):
        same(a, b)


@pytest.mark.slow
def test_processes_equal_serial(demo_job):
    """Local workers give the serial numbers, given the run's INP texts (two workers) or,
    a job of the config's path alone, reading the site themselves (one: each such
    worker imports WNTR, seconds of a test's time, and two read alike)."""
    ev, given = demo_job
    xs = points(ev.space, 5, seed=1)
    serial = SerialExecutor(ev).evaluate_batch(xs)
    for job, workers in ((given, 2), (Job(str(ev.cfg.path), ev.scenarios, ev.objective), 1)):
        px = ProcessExecutor(job, workers)
        try:
            got = px.evaluate_batch(xs)
        finally:
            px.close()
        for a, b in zip(serial, got):
            same(a, b)


@pytest.mark.slow
def test_killed_process_worker_is_retried(net6_site):
    """Net6 days take ~0.25 s: kill a worker in its first evaluation of the batch."""
    with Evaluator(net6_site.cfg, net6_site.info) as ev:
        xs = points(ev.space, 6, seed=3)
        serial = SerialExecutor(ev).evaluate_batch(xs)
        job = job_of(ev)
    px = ProcessExecutor(job, 2)
    try:
        victim = pids(px)[0]
        idle = threading.Event()
        threading.Thread(target=kill_in_an_evaluation, args=(victim, idle), daemon=True).start()
        assert idle.wait(30), "the worker was never seen waiting for a task"
        got = px.evaluate_batch(xs)
        assert victim not in pids(px)
    finally:
        px.close()
    assert len(got) == 6
    for a, b in zip(serial, got):
        same(a, b)


@pytest.mark.slow
def test_dask_worker_killed_mid_run_loses_and_doubles_nothing(demo_job, tmp_path):
    ev, job = demo_job
    space = SearchSpace(ev.space, True)
    opt = make_optimizer(space, "ei", 5, 6)
    dx = DaskExecutor(job, 2)
    log = tmp_path / "log.jsonl"
    killed = []

    def kill_one():  # a worker killed once three batches are in: 14 evaluations still to come
        while not (log.exists() and log.read_text().count("\n") >= 6):
            time.sleep(0.02)
        pids = list(dx.client.run(os.getpid).values())
        os.kill(pids[0], signal.SIGKILL)
        killed.append(pids[0])

    try:
        threading.Thread(target=kill_one, daemon=True).start()
        out = run_loop(opt, dx, JsonlJournal(log, ev.space.names), 20, batch_size=2)
        time.sleep(0.5)
        assert killed and killed[0] not in dx.client.run(os.getpid).values()
    finally:
        dx.close()
    recs = JsonlJournal(log, ev.space.names).replay()
    assert [r.index for r in recs] == list(range(20)) and len(out.records) == 20
    assert out.stopped == "budget"
    # nothing lost: every evaluation has its simulated result (a worker loss would say so)
    assert all("worker" not in " ".join(r.trial.reasons) for r in recs)


def test_batch_proposals_differ_and_keep_c2(demo_job):
    ev, _ = demo_job
    space = SearchSpace(ev.space, True)
    opt = make_optimizer(space, "ei", 1, 4)
    for x in points(ev.space, 8, seed=7):
        from wdn_control.optimize.loop import trial_of
        opt.tell(trial_of(ev.evaluate(x), "initial", None))
    batch = opt.ask_batch(4)
    xs = [tuple(p.x) for p in batch]
    assert len(set(xs)) == 4 and all(space.valid(np.array(x)) for x in xs)
    assert len(opt.history.trials) == 8  # the lies are withdrawn


@pytest.mark.slow
def test_scenarios_of_one_candidate_split_across_workers(demo_job):
    ev, job = demo_job
    from wdn_control.ops.execution import split
    tasks = split(job, [np.zeros(8)], 2)
    assert len(tasks) == 2 and sum(len(t[1].scenarios) for t in tasks) == len(job.scenarios)
    # each chunk is its own evaluator on a worker; the whole job stays the whole job
    assert len({t[1].key for t in tasks} | {job.key}) == 3 and job.part(0, 1) is job
    assert job_of(ev).key == job.key  # content, not identity
    x = points(ev.space, 1, seed=9)
    serial = SerialExecutor(ev).evaluate_batch(x)[0]
    px = ProcessExecutor(job, 2)
    try:
        got = px.evaluate_batch(x)[0]
    finally:
        px.close()
    same(serial, got)
    assert got.cost == pytest.approx(serial.cost, rel=1e-12)
    assert [s.scenario for s in got.per_scenario] == [s.scenario for s in serial.per_scenario]


@pytest.mark.slow
def test_pool_broken_between_batches_is_retried_on_a_fresh_pool(demo_job):
    """A worker killed while idle: the pool notices and breaks, and the next batch meets
    it in ``submit`` (not in ``result``). The batch runs on a fresh pool and gives the
    serial numbers; nothing is recorded as failed."""
    ev, job = demo_job
    xs = points(ev.space, 4, seed=5)
    serial = SerialExecutor(ev).evaluate_batch(xs)
    px = ProcessExecutor(job, 2)
    try:
        px.evaluate_batch(xs[:1])
        os.kill(pids(px)[0], signal.SIGKILL)
        t0 = time.time()
        while not px.pool._broken and time.time() - t0 < 30:  # the pool's own flag
            time.sleep(0.05)
        assert px.pool._broken, "the pool did not notice its dead worker"
        with pytest.raises(Exception):  # the fault as it reaches submit
            px.pool.submit(os.getpid).result()
        got = px.evaluate_batch(xs)
    finally:
        px.close()
    for a, b in zip(serial, got):
        same(a, b)
    assert all(r.label != "failed" for r in got)


@pytest.mark.slow
def test_evaluation_that_kills_every_worker_is_recorded_failed(demo_job, monkeypatch):
    """Every worker SIGKILLs itself as it starts an evaluation (``WDN_FAULT=worker@*``):
    each point is tried twice, then recorded infeasible with the reason; the batch returns
    and the executor's temp folder is gone when it closes."""
    ev, job = demo_job
    monkeypatch.setenv("WDN_FAULT", "worker@*")
    px = ProcessExecutor(job, 2)
    try:
        got = px.evaluate_batch(points(ev.space, 3, seed=6))
    finally:
        px.close()
    assert len(got) == 3
    for r in got:
        assert not r.feasible and r.label == "failed"
        assert any("lost twice" in why and "worker process died" in why for why in r.reasons)
    assert not os.path.exists(px.temp_root)


def test_what_a_lost_scheduler_raises_is_told_from_an_evaluations_error():
    """distributed's errors of a connection gone (a reset during a gather, the client's loop
    stopped) are a lost cluster; any other error is not, and is raised as it is."""
    from distributed.comm.core import CommClosedError

    from wdn_control.ops.execution import _comm_lost

    reset = CommClosedError("in <TCP (closed) ConnectionPool.gather>: ConnectionResetError: "
                            "[Errno 104] Connection reset by peer")
    assert _comm_lost(reset) and _comm_lost(ConnectionResetError(104, "reset"))
    assert _comm_lost(RuntimeError("IOLoop is closed"))
    assert not _comm_lost(RuntimeError("something else")) and not _comm_lost(ValueError("x"))


@pytest.mark.slow
def test_a_night_on_a_fleet_client_another_night_lost_is_told_the_cluster_is_lost(demo_job):
    """A fleet's shared client closed by another night's loss: the next night's executor
    says the cluster is lost (what the fleet falls back on), not distributed's 'IOLoop is
    closed'."""
    from distributed import LocalCluster

    from wdn_control.ops.execution import _SHARED, ClusterLost, shared_dask

    _, job = demo_job
    with LocalCluster(n_workers=1, processes=False, dashboard_address=None) as cluster:
        with shared_dask(cluster.scheduler_address):
            _SHARED[cluster.scheduler_address].close()
            with pytest.raises(ClusterLost, match="lost the Dask scheduler"):
                DaskExecutor(job, 1, cluster.scheduler_address)


HEAVY = ("sklearn", "wntr", "pandas", "matplotlib", "wdn_control.optimize.optimizer",
         "wdn_control.optimize.surrogate")


@pytest.mark.slow
def test_a_pool_worker_imports_no_optimizer_model():
    """What a pool worker's fork server imports (``WORKER_PRELOAD``) holds the simulation,
    not the optimizer's models nor the INP reader: scikit-learn and WNTR would cost every
    night's first batch two seconds or more."""
    import subprocess
    import sys

    from wdn_control.ops.execution import WORKER_PRELOAD

    code = ("import sys\n" + "".join(f"import {m}\n" for m in WORKER_PRELOAD)
            + f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", out.stdout


def test_a_pool_worker_runs_the_runs_own_inp_texts_without_wntr(demo_job):
    """A run's pool workers are given its evaluator's two INP texts and today's control's
    calibration of each scenario (``Job.engines``): they give the serial evaluator's
    numbers, and after evaluating they have imported neither WNTR nor pandas nor the
    optimizer (the INP was read once, in the run), nor opened today's control (it was
    run once, in the run)."""
    from wdn_control.ops.execution import make_executor

    ev, _ = demo_job
    px = make_executor("processes", ev, workers=1)
    try:
        assert px.job.engines.texts() == ev.engine_texts()
        xs = points(ev.space, 2, seed=3)
        for got, x in zip(px.evaluate_batch(xs), xs):
            same(got, ev.evaluate(x))
        loaded = px.pool.submit(eval, f"[m for m in {HEAVY!r} if m in __import__('sys').modules]").result()
        today_opened = px.pool.submit(eval, "[e._base is not None for e in __import__("
                                      "'wdn_control.ops.execution').ops.execution._WORKER['evaluators']"
                                      ".values()]").result()
    finally:
        px.close()
    assert loaded == []
    assert today_opened == [False]


@pytest.mark.slow
def test_a_night_under_a_temp_folder_too_deep_for_a_socket_runs_on_spawned_workers(tmp_path):
    """TMPDIR so deep that the fork server's socket path (multiprocessing's temp folder,
    then ``listener-…``) is longer than an AF_UNIX address: the night does not crash
    ("AF_UNIX path too long"); its workers are spawned instead, its log says why, and it
    publishes."""
    import forkcli
    from conftest import nightly_site

    from wdn_control.ops.execution import SUN_PATH_MAX

    deep = tmp_path / ("t" * 60) / ("m" * 60)
    deep.mkdir(parents=True)
    assert len(str(deep)) + len("/pymp-xxxxxxxx/listener-xxxxxxxx") >= SUN_PATH_MAX
    cfg = nightly_site(tmp_path, budget=2, margin=0.0)
    r = forkcli.run(["nightly", "--config", str(cfg), "--once"], capture_output=True, text=True,
                    timeout=300, env={**os.environ, "TMPDIR": str(deep), "COLUMNS": "200"})
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "run 1:" in r.stdout
    log = (tmp_path / "nightly.log").read_text()
    assert "too long for the fork server's socket" in log and "spawned instead" in log


CLOSE_NEVER_REACHED = """
import json, sys
import numpy as np
from wdn_control.model.site import load_site
from wdn_control.ops.execution import ProcessExecutor, job_of
from wdn_control.ops.jobs import make_evaluator
ev = make_evaluator(load_site(sys.argv[1]))
px = ProcessExecutor(job_of(ev), 2)
rng = np.random.default_rng(0)
xs = [ev.space.repair(rng.uniform(ev.space.lower_bounds, ev.space.upper_bounds), True) for _ in range(4)]
got = px.evaluate_batch(xs)
workers = [p.pid for p in px.pool._processes.values()]
print(json.dumps({"root": px.temp_root, "workers": workers, "evaluated": len(got)}), flush=True)
raise SystemExit(130)  # as a second signal's KeyboardInterrupt before close() would end it
"""


@pytest.mark.slow
def test_a_pool_whose_close_was_never_reached_leaves_nothing_at_exit(tmp_path, demo_site):
    """A night that exits with its pool still open (a second SIGTERM's KeyboardInterrupt
    inside or before ``close``): at the interpreter's exit the workers are ended and the
    pool's folder removed, as close() would have done."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from test_faults_exec import gone

    r = subprocess.run([sys.executable, "-c", CLOSE_NEVER_REACHED, str(demo_site.cfg.path)],
                       capture_output=True, text=True, timeout=300,
                       env={**os.environ, "TMPDIR": str(tmp_path)})
    assert r.returncode == 130, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["evaluated"] == 4 and len(got["workers"]) == 2
    assert Path(got["root"]).parent == tmp_path
    assert not Path(got["root"]).exists()
    assert list(tmp_path.glob("wdn-sim-*")) == []
    t0 = time.time()
    while not all(gone(w) for w in got["workers"]) and time.time() - t0 < 10:
        time.sleep(0.1)
    assert all(gone(w) for w in got["workers"])
