"""Where evaluations run, at its worst: a pool worker stopped with SIGSTOP, a deadline
passing while a batch is outstanding, a Dask scheduler unreachable or killed, every
Dask worker killed, and workers that die at every evaluation.

Real processes and real signals: the nightly CLI as a subprocess, its pool workers found
among its children in /proc, a ``dask scheduler`` and ``dask worker`` subprocesses killed
with SIGKILL. Each test asserts what the engineer on call needs: the night ends (within a
bounded time), the message names what was observed (exit 2 and no traceback where the
night must stop), nothing is lost (the stored evaluations are the uninterrupted night's,
or its prefix, and a resumed night equals it), ``latest`` is the store's deployment and
no ``wdn-sim-<pid>-*`` folder is left.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import forkcli
import numpy as np
import pytest
from conftest import clear_error, consistent, nightly_site, proc_state, shared_folder

from wdn_control.ops.store import Store

pytestmark = pytest.mark.slow  # every test here runs real CLI processes

WORKERS = 2  # every night here: two workers, two proposals a batch (the reference's too)
STEP_S = 20  # [simulation] pressure_step_s of every site here
DASK_CONNECT = "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT"
# the waits the tests below sit through: a hung worker's time limit (twenty times an
# evaluation here, which takes 0.3 s idle and 0.5-1 s on a loaded machine) and a night's
# deadline (the first two evaluations are in after 2-5 s of it)
HUNG_S = 6
DEADLINE_S = 14


# -- helpers (copied from test_faults.py, and a few of their own) -------------------------------
def make_site(tmp_path: Path, *, budget: int = 6, executor: str = "processes",
              scheduler: str | None = None, timeout_s: float | None = None,
              deadline_minutes: float | None = None, batch: int = WORKERS) -> Path:
    """The small demo night (3 scenarios) with an ``[execution]`` table of its own, its
    evaluations made slower (a 20-s hydraulic step while a threshold reads a pressure:
    0.3 s an evaluation instead of 0.06) so that a worker can be caught inside one, and
    a scheduler or the workers killed while batches are still to come (three batches)."""
    cfg = nightly_site(tmp_path, budget=budget, margin=0.01)
    head, rest = cfg.read_text().split("[execution]\n", 1)
    rest = rest.split("\n\n", 1)[1]  # the demo's own [execution] lines
    table = (f"[simulation]\npressure_step_s = {STEP_S}\n\n[execution]\nexecutor = \"{executor}\"\n"
             f"workers = {WORKERS}\nbatch = {batch}\n")
    if scheduler:
        table += f'scheduler = "{scheduler}"\n'
    if timeout_s is not None:
        table += f"evaluation_timeout_s = {timeout_s}\n"
    text = head + table + "\n" + rest
    if deadline_minutes is not None:
        text = text.replace("deadline_minutes = 20", f"deadline_minutes = {deadline_minutes}")
    cfg.write_text(text)
    return cfg


def env_of(tmp: Path, extra: dict | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "WDN_FAULT"}
    return {**env, "COLUMNS": "200", "TMPDIR": str(tmp), **(extra or {})}


def night(cfg: Path, tmp: Path, extra: dict | None = None, timeout: float = 300):
    return forkcli.run(["nightly", "--config", str(cfg),
                           "--once"], check=False, capture_output=True, text=True, timeout=timeout,
                          env=env_of(tmp, extra))


def start_night(cfg: Path, tmp: Path, extra: dict | None = None) -> subprocess.Popen:
    return forkcli.Popen(["nightly", "--config", str(cfg),
                             "--once"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env_of(tmp, extra))


def evaluations(db: Path) -> list[tuple]:
    """Every stored evaluation as (i, x, cost, feasible), all runs in order."""
    with Store(db) as st:
        return [(e["i"], tuple(sorted(e["x"].items())), e["cost"], e["feasible"])
                for r in st.runs("demo") for e in st.evaluations(r.id)]


def stored(db: Path) -> list[dict]:
    with Store(db) as st:
        return [e for r in st.runs("demo") for e in st.evaluations(r.id)]


def wait_for_evaluations(db: Path, n: int, p: subprocess.Popen, limit: float = 240) -> None:
    t0 = time.time()
    while time.time() - t0 < limit:
        assert p.poll() is None, p.communicate()
        with contextlib.suppress(Exception):  # the store may be being created
            if db.exists() and len(evaluations(db)) >= n:
                return
        time.sleep(0.2)
    raise AssertionError(f"fewer than {n} evaluations after {limit} s")


def published(tmp_path: Path) -> dict:
    folder = next(p for p in (tmp_path / "outbox").iterdir()
                  if p.is_dir() and not p.is_symlink() and not p.name.startswith("."))
    return json.loads((folder / "run.json").read_text())


def no_temp(tmp: Path) -> None:
    assert list(tmp.glob("wdn-sim-*")) == [], list(tmp.glob("wdn-sim-*"))


def children(pid: int) -> list[int]:
    """The process ids whose parent is ``pid`` (read from /proc: no psutil needed)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def pool_workers(pid: int) -> list[int]:
    """Process ``pid``'s pool workers: the children of its fork server (which are forks of
    it, so have its command line), or its own spawned ones (``multiprocessing.spawn``)."""
    out = []
    for c in children(pid):
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            out.append(c)
        elif b"multiprocessing.forkserver" in cmd:
            out.extend(children(c))
    return out


def stop_a_busy_worker(pid: int, limit: float = 60) -> int:
    """SIGSTOP one of ``pid``'s pool workers as it starts an evaluation: seen asleep
    waiting for a task, then on a CPU at four looks 5 ms apart. An evaluation takes
    0.3 s, the pool's messages a millisecond: the worker is stopped in the first tenth of
    an evaluation, never in its last moments (it would answer, and nothing would hang)."""
    t0 = time.time()
    runs: dict[int, int] = {}  # looks on a CPU since last seen asleep; -1: not seen asleep yet
    ws: list[int] = []
    for k in itertools.count():
        if time.time() - t0 > limit:
            break
        if k % 50 == 0:
            ws = pool_workers(pid)
        for w in ws:
            st = proc_state(w)
            if st == "S":
                runs[w] = 0
            elif st == "R" and runs.get(w, -1) >= 0:
                runs[w] += 1
                if runs[w] >= 4:
                    os.kill(w, signal.SIGSTOP)
                    return w
            else:
                runs[w] = -1
        time.sleep(0.005)
    raise AssertionError("no pool worker seen starting an evaluation")


def gone(pid: int) -> bool:
    return proc_state(pid) in ("", "Z")  # a zombie: dead, only its exit status left


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> list[tuple]:
    """The uninterrupted night (two worker processes, two proposals a batch, budget 6):
    its stored evaluations."""
    def build(d: Path) -> None:  # once for every worker
        (d / "tmp").mkdir()
        r = night(make_site(d), d / "tmp")
        assert r.returncode == 0, r.stderr

    return evaluations(shared_folder(tmp_path_factory, "faults_exec_reference", build) / "store.sqlite")


# -- 1. a hung worker never ends the night --------------------------------------------------------
def test_stopped_pool_worker_is_killed_and_its_evaluation_recorded_failed(tmp_path, reference):
    """A pool worker SIGSTOPped mid-evaluation: after ``evaluation_timeout_s`` it is killed
    and replaced, its evaluation recorded infeasible with the reason, and the night ends
    normally; what came before the hung batch is the uninterrupted night's."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    cfg = make_site(tmp_path, timeout_s=HUNG_S)
    p = start_night(cfg, tmp)
    wait_for_evaluations(tmp_path / "store.sqlite", 2, p)
    victim = stop_a_busy_worker(p.pid)
    t_stop = time.time()
    out, err = p.communicate(timeout=180)
    took = time.time() - t_stop
    assert p.returncode == 0, err
    assert gone(victim)
    rows = stored(tmp_path / "store.sqlite")
    failed = [e for e in rows if any("did not answer" in w for w in e["reasons"])]
    assert len(failed) == 1, [e["reasons"] for e in rows]
    assert not failed[0]["feasible"]
    assert any(f"worker did not answer within {HUNG_S} s: killed and replaced" in w
               for w in failed[0]["reasons"])
    k = failed[0]["i"] - failed[0]["i"] % WORKERS  # the hung batch's first index
    assert evaluations(tmp_path / "store.sqlite")[:k] == reference[:k]
    assert len(rows) == len(reference)  # the budget is spent: nothing lost, nothing doubled
    run = published(tmp_path)
    assert run["lost_evaluations"] == 1 and f"did not answer within {HUNG_S} s" in run["lost_reason"]
    assert "1 of" in out and "evaluations lost" in out
    assert took < 120, took
    consistent(tmp_path)
    no_temp(tmp)
    assert all(gone(w) for w in [victim, *pool_workers(p.pid)])


def test_deadline_holds_while_a_worker_is_stopped(tmp_path, reference):
    """A pool worker SIGSTOPped with a time limit far beyond the deadline: the night stops
    waiting at the deadline, gives the outstanding batch up (nothing of it stored), tears
    the pool down and goes on to the gate with whole batches of the uninterrupted night."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    cfg = make_site(tmp_path, budget=40, timeout_s=600, deadline_minutes=DEADLINE_S / 60)
    t0 = time.time()
    p = start_night(cfg, tmp)
    wait_for_evaluations(tmp_path / "store.sqlite", 2, p)
    victim = stop_a_busy_worker(p.pid)
    out, err = p.communicate(timeout=180)
    took = time.time() - t0
    assert p.returncode == 0, err
    assert took < DEADLINE_S + 60, took  # the deadline, then the gate and the publication
    assert gone(victim)
    got = evaluations(tmp_path / "store.sqlite")
    assert got and len(got) % WORKERS == 0  # whole batches only
    assert all(e[3] is not None for e in got)
    assert not any("not evaluated" in w for e in stored(tmp_path / "store.sqlite") for w in e["reasons"])
    n = min(len(got), len(reference))
    assert got[:n] == reference[:n]
    run = published(tmp_path)
    assert run["stopped"] == "deadline" and run["evaluations"] == len(got)
    assert "stopped at the deadline" in out
    log = (tmp_path / "nightly.log").read_text()
    assert "the deadline passed with" in log and "given up" in log
    consistent(tmp_path)
    no_temp(tmp)


def test_a_killed_night_nobody_reaps_leaves_no_worker_holding_its_output(tmp_path):
    """The night SIGKILLed mid-batch by a supervisor that reads its output to the end
    before it reaps it (``subprocess.run`` with captured output does): the killed night
    stays a zombie until then, so its pid is no sign of its death. Its pool workers exit
    all the same, their fork server after them, and the output ends: no process of the
    night is left holding it (nor the supervisor waiting on it)."""
    # a short TMPDIR: under a deep one the workers are spawned, with no fork server
    tmp = Path(tempfile.mkdtemp(prefix="wdn-reap-"))
    cfg = make_site(tmp_path, budget=40)
    p = subprocess.Popen([sys.executable, "-m", "wdn_control", "nightly", "--config", str(cfg), "--once"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env_of(tmp))
    wait_for_evaluations(tmp_path / "store.sqlite", 2, p)
    workers = pool_workers(p.pid)
    servers = [c for c in children(p.pid) if b"forkserver" in Path(f"/proc/{c}/cmdline").read_bytes()]
    assert workers and servers, (workers, servers)
    os.kill(p.pid, signal.SIGKILL)  # not reaped: a zombie until its output has ended
    p.communicate(timeout=60)
    assert p.returncode == -signal.SIGKILL
    t0 = time.time()  # their output closed, they may still be finishing their exit
    while not all(gone(w) for w in [*workers, *servers]) and time.time() - t0 < 10:
        time.sleep(0.1)
    assert all(gone(w) for w in [*workers, *servers])
    shutil.rmtree(tmp, ignore_errors=True)  # the killed night's own folders


# -- 3. workers killed at every evaluation -----------------------------------------------------------
def test_workers_killed_at_every_evaluation_are_named_in_the_verdict(tmp_path):
    """``WDN_FAULT=worker@*``: every pool worker SIGKILLs itself as it starts an
    evaluation. Each evaluation is tried twice and recorded failed; the verdict says the
    workers died, not that no candidate was feasible, in the CLI, run.json and report."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    cfg = make_site(tmp_path, budget=2, batch=16)  # one batch: two pools die, not eight
    r = night(cfg, tmp, {"WDN_FAULT": "worker@*"})
    assert r.returncode == 0, r.stderr
    n = len(evaluations(tmp_path / "store.sqlite"))
    want = f"{n} of {n} evaluations lost: their workers died, each tried twice"
    assert want in r.stdout, r.stdout
    assert "no candidate was feasible" not in r.stdout
    run = published(tmp_path)
    assert run["gate"]["reason"].startswith(f"kept the deployed rules: {want}")
    assert run["lost_evaluations"] == n and not run["gate"]["passed"]
    folder = next(p for p in (tmp_path / "outbox").iterdir() if p.is_dir() and not p.is_symlink())
    assert want in (folder / "report.html").read_text()
    consistent(tmp_path)
    no_temp(tmp)


# -- 2. the Dask scheduler and its workers -------------------------------------------------------------
class DaskCluster:
    """A real ``dask scheduler`` and ``dask worker`` (with nannies), each a process group
    of its own, in a temp folder of the test's (the workers' TMPDIR)."""

    def __init__(self, tmp: Path, port: int) -> None:
        self.tmp, self.port = tmp, port
        self.address = f"tcp://127.0.0.1:{port}"
        self.scheduler: subprocess.Popen | None = None
        self.workers: subprocess.Popen | None = None

    def _spawn(self, *args: str) -> subprocess.Popen:
        log = open(self.tmp.parent / f"dask-{args[0]}.log", "ab")  # noqa: SIM115 - the child's
        return subprocess.Popen([sys.executable, "-m", f"distributed.cli.dask_{args[0]}", *args[1:]],
                                stdout=log, stderr=subprocess.STDOUT, env=env_of(self.tmp),
                                start_new_session=True)

    def start(self) -> DaskCluster:
        self.scheduler = self._spawn("scheduler", "--host", "127.0.0.1", "--port", str(self.port),
                                     "--no-dashboard")
        self.workers = self._spawn("worker", self.address, "--nworkers", str(WORKERS),
                                   "--nthreads", "1", "--no-dashboard")
        from distributed import Client

        with Client(self.address, timeout=60) as c:
            c.wait_for_workers(WORKERS, timeout=120)
        return self

    def worker_pids(self) -> list[int]:
        from distributed import Client

        with Client(self.address, timeout=30) as c:
            return sorted(c.run(os.getpid).values())

    @staticmethod
    def _kill(p: subprocess.Popen | None) -> None:
        if p is not None and p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(30)

    def kill_scheduler(self) -> None:
        self._kill(self.scheduler)

    def kill_workers(self) -> None:
        self._kill(self.workers)

    def stop(self) -> None:
        self.kill_workers()
        self.kill_scheduler()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster(tmp_path):
    """A Dask cluster whose workers' TMPDIR is ``tmp_path/workers-tmp``; the nights here
    run with ``tmp_path/tmp`` (so that the nightly's own sweep cannot clean theirs)."""
    (tmp_path / "tmp").mkdir()
    (tmp_path / "workers-tmp").mkdir()
    c = DaskCluster(tmp_path / "workers-tmp", free_port())
    yield c
    c.stop()


def test_unreachable_scheduler_is_a_clear_error_and_the_night_resumes(tmp_path, cluster, reference):
    """No scheduler at the address: exit 2 naming it and what the connection said, the
    night's row left to resume; with the cluster up, the next start resumes it and equals
    the uninterrupted night."""
    tmp, wtmp = tmp_path / "tmp", cluster.tmp
    cfg = make_site(tmp_path, executor="dask", scheduler=cluster.address)
    t0 = time.time()
    r = night(cfg, tmp, {DASK_CONNECT: "3s"})
    clear_error(r, f"could not reach the Dask scheduler {cluster.address}", "Timed out",
                "0 evaluation(s) of this night are stored and it is resumable: start the cluster "
                "and run again")
    assert time.time() - t0 < 60
    with Store(tmp_path / "store.sqlite") as st:
        (row,) = st.runs("demo")
        assert row.status == "running"
    cluster.start()
    r = night(cfg, tmp)
    assert r.returncode == 0, r.stderr
    assert evaluations(tmp_path / "store.sqlite") == reference
    with Store(tmp_path / "store.sqlite") as st:
        assert [x.status for x in st.runs("demo")] == ["done"]  # the same run, resumed
    consistent(tmp_path)
    no_temp(tmp)
    no_temp(wtmp)


def test_scheduler_killed_mid_night_is_a_clear_error_and_the_night_resumes(tmp_path, cluster, reference):
    """The scheduler SIGKILLed mid-night: exit 2 at once (no traceback, no 30 s of
    reconnecting) naming the scheduler and the evaluations kept; the cluster restarted,
    the next start resumes and equals the uninterrupted night."""
    tmp, wtmp = tmp_path / "tmp", cluster.tmp
    cfg = make_site(tmp_path, executor="dask", scheduler=cluster.address)
    cluster.start()
    p = start_night(cfg, tmp)
    wait_for_evaluations(tmp_path / "store.sqlite", 2, p)
    cluster.kill_scheduler()
    t_kill = time.time()
    out, err = p.communicate(timeout=120)
    took = time.time() - t_kill
    r = subprocess.CompletedProcess(p.args, p.returncode, out, err)
    kept = len(evaluations(tmp_path / "store.sqlite"))
    clear_error(r, f"lost the Dask scheduler {cluster.address}: the client's connection to it "
                "closed (",
                f"{kept} evaluation(s) of this night are stored and it is resumable: restart the "
                "cluster and run again")
    assert took < 25, took
    cluster.kill_workers()
    cluster.start()
    r = night(cfg, tmp)
    assert r.returncode == 0, r.stderr
    assert evaluations(tmp_path / "store.sqlite") == reference
    assert published(tmp_path)["resumed_evaluations"] == kept
    consistent(tmp_path)
    no_temp(tmp)
    no_temp(wtmp)


def test_every_dask_worker_killed_stops_the_night_and_their_folders_go(tmp_path, cluster, reference):
    """Every Dask worker (and its nanny) SIGKILLed mid-night: the scheduler has no worker;
    the night says so in its log, stops after ``evaluation_timeout_s`` with a clear error
    and resumes on new workers to the uninterrupted night. The killed workers' temp
    folders are removed when the new workers connect."""
    tmp, wtmp = tmp_path / "tmp", cluster.tmp
    cfg = make_site(tmp_path, executor="dask", scheduler=cluster.address, timeout_s=HUNG_S)
    cluster.start()
    p = start_night(cfg, tmp)
    wait_for_evaluations(tmp_path / "store.sqlite", 2, p)
    cluster.kill_workers()
    assert list(wtmp.glob("wdn-sim-*")), "the killed workers should have left their folders"
    t_kill = time.time()
    out, err = p.communicate(timeout=120)
    took = time.time() - t_kill
    r = subprocess.CompletedProcess(p.args, p.returncode, out, err)
    kept = len(evaluations(tmp_path / "store.sqlite"))
    clear_error(r, f"the Dask scheduler {cluster.address} has had no worker for {HUNG_S} s",
                f"{kept} evaluation(s) of this night are stored and it is resumable: start Dask "
                "workers and run again")
    assert took < 60, took
    assert "has no worker" in (tmp_path / "nightly.log").read_text()
    cluster.workers = cluster._spawn("worker", cluster.address, "--nworkers", str(WORKERS),
                                     "--nthreads", "1", "--no-dashboard")
    from distributed import Client

    with Client(cluster.address, timeout=30) as c:
        c.wait_for_workers(WORKERS, timeout=120)
    r = night(cfg, tmp)
    assert r.returncode == 0, r.stderr
    assert evaluations(tmp_path / "store.sqlite") == reference
    consistent(tmp_path)
    no_temp(tmp)
    no_temp(wtmp)  # the dead workers' folders swept by the new ones, the new ones' closed


def two_candidates(tmp_path: Path, seed: int):
    """The demo site's evaluator and worker job, two random candidates on its grid, and
    their results on the serial executor (what the workers must reproduce)."""
    from wdn_control.model.site import load_site
    from wdn_control.ops.execution import SerialExecutor, job_of
    from wdn_control.ops.jobs import make_evaluator

    site = load_site(make_site(tmp_path))
    ev = make_evaluator(site)
    job = job_of(ev)  # what a run gives its workers
    rng = np.random.default_rng(seed)
    xs = [ev.space.repair(rng.uniform(ev.space.lower_bounds, ev.space.upper_bounds), True)
          for _ in range(2)]
    serial = SerialExecutor(ev).evaluate_batch(xs)
    return ev, job, xs, serial


def test_stopped_dask_worker_is_restarted_and_the_deadline_holds(tmp_path):
    """A real LocalCluster (2 single-threaded worker processes): a worker SIGSTOPped in
    its evaluation is restarted after the time limit, its evaluation recorded failed,
    the others equal serial; then, a worker stopped again, the next batch is given up at
    its deadline instead of waiting."""
    from wdn_control.ops.execution import DaskExecutor
    from wdn_control.optimize.loop import DeadlinePassed

    ev, job, xs, serial = two_candidates(tmp_path, 0)
    dx = DaskExecutor(job, 2, timeout_s=HUNG_S)
    try:
        dx.evaluate_batch(xs)  # the workers open their projects
        victim_addr, victim = min(dx.client.run(os.getpid).items())

        def stop_when_started(addr: str, pid: int) -> None:  # as it starts a task of the batch
            t0 = time.time()
            while time.time() - t0 < 30:
                if any(w == addr for w, _ in list(dx.started.values())):
                    os.kill(pid, signal.SIGSTOP)
                    return
                time.sleep(0.01)

        threading.Thread(target=stop_when_started, args=(victim_addr, victim), daemon=True).start()
        t0 = time.time()
        got = dx.evaluate_batch(xs)
        assert time.time() - t0 < HUNG_S + 30
        assert gone(victim)
        failed = [r for r in got if r.label == "failed"]
        assert len(failed) == 1 and not failed[0].feasible
        assert any(f"worker did not answer within {HUNG_S} s: killed and replaced" in w
                   for w in failed[0].reasons)
        for a, b in zip(serial, got):
            if b.label != "failed":
                assert a.cost == b.cost
        # the deadline: a worker stopped again, the batch is given up when it passes
        dx.timeout_s = 600
        victim_addr, victim = min(dx.client.run(os.getpid).items())
        dx.started.clear()
        threading.Thread(target=stop_when_started, args=(victim_addr, victim), daemon=True).start()
        t0 = time.time()
        with pytest.raises(DeadlinePassed):
            dx.evaluate_batch(xs, deadline=time.monotonic() + 4)
        assert time.time() - t0 < 4 + 25
    finally:
        dx.close()
        ev.close()


def test_pool_whose_workers_all_stopped_is_replaced(tmp_path):
    """Both pool workers SIGSTOPped while idle (one of them holding the pool's task
    queue): no task starts; after the time limit the pool is replaced and the batch runs
    on fresh workers, nothing recorded failed, the numbers serial's."""
    from wdn_control.ops.execution import ProcessExecutor

    ev, job, xs, serial = two_candidates(tmp_path, 1)
    px = ProcessExecutor(job, 2, timeout_s=5)
    try:
        px.evaluate_batch(xs)  # the workers open their projects, then wait for tasks
        stopped = pool_workers(os.getpid())
        assert len(stopped) == 2
        for w in stopped:
            os.kill(w, signal.SIGSTOP)
        t0 = time.time()
        got = px.evaluate_batch(xs)
        assert time.time() - t0 < 5 + 30
        assert all(gone(w) for w in stopped)
    finally:
        px.close()
        ev.close()
    for a, b in zip(serial, got):
        assert b.label != "failed" and a.cost == b.cost
    assert not os.path.exists(px.temp_root)
