"""Where evaluations run: serial, local processes, or a Dask cluster -- behind one interface.

Every backend opens the site's EPANET projects once per worker and reuses them: a worker
process holds one :class:`~wdn_control.simulation.evaluator.Evaluator` built from a
picklable :class:`Job` (config path, scenarios, objective). ``evaluate_batch`` returns
results in the order of the points given, so a batch gives the same numbers whatever
ran it.

Faults: a worker that dies (a crash inside the EPANET library, a killed process) costs
the evaluations it held; they are retried once on a fresh worker (a fresh pool, for local
processes, whether the broken pool is noticed by a result or by the next ``submit``),
then recorded as failed with the reason, and the run goes on. A worker that has not
answered an evaluation ``timeout_s`` after starting it (hung, or stopped by SIGSTOP) is
killed and replaced, and that evaluation recorded as failed with the reason (not retried:
it would hang again as long). Waiting for a batch never passes the run's deadline: the
batch still outstanding then is given up (``DeadlinePassed``; nothing of it is recorded)
and the pool torn down. A Dask scheduler that cannot be reached, is lost, or has had no
worker for ``timeout_s`` is a :class:`ClusterLost` error naming it and what was seen; what
was evaluated is kept and the run resumes from it. Every failed evaluation's reason
starts with :data:`NOT_EVALUATED` (:func:`lost_summary` says what they cost a run).

Workers ignore SIGINT (the parent stops them: no traceback of theirs reaches the log).
Their simulators' temp folders live under one folder the executor removes when it
closes (local processes); a Dask worker removes the folders of dead processes in its own
temp folder when it starts evaluating and whenever an executor connects.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import itertools
import logging
import multiprocessing as mp
import os
import pickle
import queue
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from multiprocessing.connection import wait as mp_wait
from pathlib import Path
from typing import Any

import numpy as np

from wdn_control.errors import WdnError
from wdn_control.formats.inpfile import InpText
from wdn_control.model.config import ExecutionSettings, SiteConfig
from wdn_control.model.demand import DemandScenario
from wdn_control.model.network import NetworkInfo
from wdn_control.ops.faults import fault
from wdn_control.optimize.deadline import DeadlinePassed
from wdn_control.simulation.evaluator import Calibration, Evaluator
from wdn_control.simulation.margins import HARD_M
from wdn_control.simulation.results import (
    DayRun,
    EvaluationResult,
    ScenarioResult,
    SimMessage,
    Violation,
)

log = logging.getLogger("wdn_control.ops.execution")

EVALUATION_TIMEOUT_S = ExecutionSettings().evaluation_timeout_s  # the key's default
POLL_S = 0.5  # how often a waiting executor looks at its workers
NOT_EVALUATED = "not evaluated: "  # the start of every failed evaluation's reason
STOP_GRACE_S = 10.0  # a closing pool's workers get this long to finish before they are killed
RESTART_S = 5.0  # a Dask nanny restarting a worker kills it after 80 % of this
START_TOPIC = "wdn-control-start"  # a Dask worker's event: it started an evaluation


class ClusterLost(WdnError):
    """The Dask scheduler cannot be reached or was lost, or has no worker left.

    ``what`` is what was observed, ``remedy`` what brings the cluster back; the job adds
    how many evaluations are stored and that the run resumes from them.
    """

    def __init__(self, what: str, remedy: str = "restart the cluster") -> None:
        super().__init__(what)
        self.what, self.remedy = what, remedy


@dataclass(frozen=True)
class Engines:
    """A run's two INP texts (:meth:`Evaluator.engine_texts`) and what today's control
    fixes on each scenario (:meth:`Evaluator.calibrations`), compressed once: every task
    carries its job, and a large network's texts are megabytes (Net6's 2.2 MB are 0.3 MB
    compressed). A worker given them neither reads an INP nor runs today's control."""

    packed: bytes

    @classmethod
    def of(cls, texts: tuple[InpText, InpText], calibrations: Mapping[str, Calibration]) -> Engines:
        return cls(zlib.compress(pickle.dumps((texts, dict(calibrations))), 1))

    def texts(self) -> tuple[InpText, InpText]:
        return self._unpacked()[0]

    def calibrations(self) -> dict[str, Calibration]:
        return self._unpacked()[1]

    def _unpacked(self) -> tuple[tuple[InpText, InpText], dict[str, Calibration]]:
        return pickle.loads(zlib.decompress(self.packed))  # noqa: S301 - our own bytes


@dataclass(frozen=True)
class Job:
    """What a worker needs to build its evaluator (all picklable).

    ``key`` identifies the evaluator a worker keeps: a hash of the config file's content,
    the scenarios and the objective, computed once here (not per evaluation on the worker).
    ``cfg``, when given, is the parsed config the worker uses as it is (the nightly job
    passes the one it started with, its INP pinned), so that a file edited while the night
    runs reaches no worker, not even one started after the edit; without it the worker
    reads ``config``. ``info``, ``days`` and ``engines``, when given with ``cfg``, are the
    run's network description, horizon and its evaluator's two INP texts
    (:meth:`Evaluator.engine_texts`): the worker then runs exactly those and reads no INP
    (it imports no WNTR, which is most of a fresh worker's start).
    """

    config: str
    scenarios: tuple[DemandScenario, ...]
    objective: str
    key: str = ""
    cfg: SiteConfig | None = None
    info: NetworkInfo | None = None
    days: int | None = None
    engines: Engines | None = None

    def __post_init__(self) -> None:
        if not self.key:
            import hashlib

            h = hashlib.sha256(Path(self.config).read_bytes() if self.cfg is None else
                               f"{self.cfg.config_hash}:{self.cfg.network}".encode())
            for s in self.scenarios:
                h.update(repr((s.name, s.weight, sorted(s.patterns.items()))).encode())
            h.update(self.objective.encode())
            if self.days is not None:
                h.update(f":{self.days}".encode())
            object.__setattr__(self, "key", h.hexdigest())

    def part(self, k: int, per: int) -> Job:
        """Scenarios ``k, k + per, ...`` of this job (a round-robin chunk)."""
        if per == 1:
            return self
        return replace(self, scenarios=self.scenarios[k::per], key=f"{self.key}:{k}/{per}")


def failed_result(x: np.ndarray, job: Job, reason: str) -> EvaluationResult:
    """An evaluation its workers did not deliver (lost twice to dying workers, or a worker
    that did not answer in time): infeasible, with the reason after :data:`NOT_EVALUATED`."""
    reason = NOT_EVALUATED + reason
    nan = float("nan")
    run = DayRun(False, SimMessage(0, 0, reason), (), nan, nan, (), (), nan, "", 0,
                 np.array([]), np.array([]), 0, 0.0, None)
    v = Violation("worker", "execution", 0.0, 0.0, -1.0, "", None, 1, reason)
    per = tuple(ScenarioResult(s.name, s.weight, run, (v,), -HARD_M) for s in job.scenarios)
    return EvaluationResult("failed", tuple(float(a) for a in x), per, job.objective, 0.0)


# -- the worker side (module level: picklable by reference) ----------------------------------
_WORKER: dict[str, Any] = {}


def _evaluator(job: Job) -> Evaluator:
    """This worker's evaluator for ``job`` (one per scenario subset), opened once."""
    cache = _WORKER.setdefault("evaluators", {})
    key = job.key
    ev = cache.get(key)
    if ev is None:
        if job.cfg is not None and job.info is not None and job.engines is not None:
            ev = Evaluator(job.cfg, job.info, job.scenarios, job.objective, job.days,
                           job.engines.texts(), job.engines.calibrations())
        else:  # the INP read here (WNTR imported on first use)
            from wdn_control.model.site import load_site, site_of

            site = load_site(job.config) if job.cfg is None else site_of(job.cfg)
            ev = Evaluator(site.cfg, site.info, job.scenarios, job.objective, job.days)
            ev.baseline()  # today's control calibrates it, as in the run
        cache[key] = ev
    return ev


def evaluate_one(job: Job, x: np.ndarray) -> EvaluationResult:
    """Evaluate one point on this worker's (cached) evaluator."""
    fault("worker")
    return _evaluator(job).evaluate(np.asarray(x, float))


def pool_task(token: int, job: Job, x: np.ndarray) -> EvaluationResult:
    """A pool worker's evaluation: it says it has started (the parent's clock of its time
    limit starts there, not while the task waits in the pool's queue), then evaluates."""
    starts = _WORKER.get("starts")
    if starts is not None:
        starts.put((token, os.getpid()))
    return evaluate_one(job, x)


def dask_task(job: Job, x: np.ndarray) -> EvaluationResult:
    """A Dask worker's evaluation: says it has started (an event the executor subscribes
    to), removes dead processes' temp folders on its first evaluation, then evaluates."""
    from distributed import get_worker

    w = get_worker()
    w.log_event(START_TOPIC, {"key": w.get_current_task(), "worker": w.address})
    if "swept" not in _WORKER:
        _WORKER["swept"] = sweep_temp()
    return evaluate_one(job, x)


def sweep_temp() -> int:
    """Remove this machine's temp folders of simulators whose process is gone."""
    from wdn_control.simulation.simulator import sweep_stale_temp

    return sweep_stale_temp()


def close_worker() -> int:
    """Close this worker's evaluators (their EPANET projects and temp folders)."""
    cache = _WORKER.pop("evaluators", {})
    for ev in cache.values():
        ev.close()
    return len(cache)


def _worker_init(parent: int, temp_root: str, starts: Any = None,
                 env: dict[str, str] | None = None) -> None:
    """A pool worker: the parent's environment as it is now (``env``; a worker forked
    from the fork server would otherwise have the server's, from when it started), its
    temp folders under the pool's, SIGINT left to the parent (a Ctrl-C stops the run there,
    after the batch in flight, without a traceback from each worker), an exit of its own
    when the parent is killed, and ``starts``: the queue where it says which task it has
    started."""
    from wdn_control.simulation import simulator

    if env is not None:
        os.environ.clear()
        os.environ.update(env)
    simulator.TEMP_ROOT = temp_root
    _WORKER["starts"] = starts
    if starts is not None:  # up: a fresh pool's imports are not a hung evaluation's time
        starts.put((None, os.getpid()))
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _watch_parent(parent)


def _watch_parent(parent: int) -> None:
    """A worker whose parent was killed exits instead of lingering.

    It waits on the parent's sentinel, the pipe that multiprocessing keeps to the process
    that started it (``parent``): the kernel closes the parent's end when it dies, also
    while it is a zombie nobody has reaped yet. Its pid and its own parent are no such
    sign: a killed night's pid stays until whoever started it reaps it (a supervisor that
    first reads the night's output to its end never does, while a worker holds that
    output open), and a worker forked from the fork server keeps the server running (it
    holds the server's alive pipe), so its own parent never changes. Without a sentinel
    (not a multiprocessing child) it polls both, once a second."""
    import threading
    import time

    here = mp.parent_process()
    mine = os.getppid()

    def watch() -> None:
        if here is not None and here.pid == parent:
            mp_wait([here.sentinel])
        else:
            while os.getppid() == mine and _alive(parent):
                time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's (a reused pid): the orphaning still shows
        return True
    return True


def split(job: Job, xs: list[np.ndarray], workers: int) -> list[tuple[int, Job]]:
    """Tasks for a batch: each candidate's scenarios dealt round-robin into chunks when
    there are fewer candidates than workers, so that the scenarios of one candidate run
    in parallel too (round-robin, not halves: neighbouring days cost alike)."""
    per = max(1, min(len(job.scenarios), workers // max(1, len(xs))))
    parts = [job.part(k, per) for k in range(per)]
    return [(i, part) for i in range(len(xs)) for part in parts]


def merge(x: np.ndarray, pieces: list[EvaluationResult], objective: str) -> EvaluationResult:
    """One candidate's result from its round-robin chunks, scenarios back in order."""
    per = len(pieces)
    n = sum(len(p.per_scenario) for p in pieces)
    ordered = [pieces[k % per].per_scenario[k // per] for k in range(n)]
    return EvaluationResult(pieces[0].label, tuple(float(a) for a in x), tuple(ordered), objective,
                            sum(p.wall_s for p in pieces))


# -- backends -------------------------------------------------------------------------------
class SerialExecutor:
    """In this process: the evaluator given (no time limit: the simulator's own step limit
    stops a day that runs away; the deadline is checked between batches)."""

    name = "serial"

    def __init__(self, ev: Evaluator) -> None:
        self.ev = ev
        self.workers = 1

    def evaluate_batch(self, xs: list[np.ndarray], deadline: float | None = None) -> list[EvaluationResult]:
        return [self.ev.evaluate(np.asarray(x, float)) for x in xs]

    def close(self) -> None:
        pass


# what a worker imports, once, in the fork server (numpy and the EPANET binding, 0.3-0.6 s):
# it is given its INP texts (Job.engines), so neither WNTR nor pandas. And the command line:
# a worker re-runs its parent's main script (multiprocessing does, and Python 3.11's fork
# server cannot preload "__main__"), which for ``wdn-control`` imports only that.
WORKER_PRELOAD = ["wdn_control.ops.execution", "wdn_control.cli"]


# the longest AF_UNIX socket path, its NUL included (Linux; macOS and the BSDs: 104)
SUN_PATH_MAX = 104 if sys.platform == "darwin" or "bsd" in sys.platform else 108


@functools.lru_cache(maxsize=1)
def _socket_too_long() -> str | None:
    """Why the fork server cannot listen here, or None: its socket lives in
    multiprocessing's temp folder (under TMPDIR), and a path longer than an AF_UNIX
    address holds makes its start fail ("AF_UNIX path too long")."""
    from multiprocessing import util

    path = os.path.join(util.get_temp_dir(), "listener-xxxxxxxx")  # as connection.arbitrary_address
    if len(os.fsencode(path)) < SUN_PATH_MAX:
        return None
    why = (f"the temp folder {util.get_temp_dir()} is too long for the fork server's socket "
           f"(an AF_UNIX path holds {SUN_PATH_MAX - 1} bytes): the workers are spawned instead, "
           "each importing what it needs (a few seconds more for every new pool); a shorter "
           "TMPDIR avoids it")
    log.warning("%s", why)
    return why


def worker_context() -> Any:
    """The pool workers' start method: forked from a fork server (a fresh interpreter,
    started once per process, that has imported :data:`WORKER_PRELOAD`), so that a new or
    replacing worker is up in a fraction of a second; spawned where there is no fork
    server (not POSIX) or its socket's path would be too long (a deep TMPDIR). Never a
    fork of this process: a worker must not inherit its open EPANET projects or the
    nightly lock (a forked child would hold the lock after the parent is killed)."""
    if "forkserver" not in mp.get_all_start_methods() or _socket_too_long() is not None:
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(WORKER_PRELOAD)  # read when the server starts: the first pool
    return ctx


def warm_up(kind: str) -> None:
    """Start the fork server of a ``"processes"`` run now, in the background: its imports
    (:data:`WORKER_PRELOAD`, 0.3-0.6 s) then overlap the run's own start (the site's
    projects opened, today's control evaluated, the first proposals) instead of holding
    the first batch. Nothing for the other backends."""
    if kind != "processes":
        return
    ctx = worker_context()
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()  # spawns the server and returns; a pool's first worker waits for it


def _hung_reason(timeout_s: float) -> str:
    return f"worker did not answer within {timeout_s:g} s: killed and replaced"


class ProcessExecutor:
    """Local worker processes (``concurrent.futures``), each with its own open project.

    Each task tells the parent when it starts (a queue per pool); one not done
    ``timeout_s`` later is recorded failed, its worker killed once the batch's other
    tasks are in, and the pool replaced (a pool cannot lose one worker alone).
    """

    name = "processes"

    def __init__(self, job: Job, workers: int, timeout_s: float = EVALUATION_TIMEOUT_S,
                 context: Any = None) -> None:
        from wdn_control.simulation.simulator import TEMP_PREFIX

        self.job, self.workers, self.timeout_s = job, workers, timeout_s
        # the workers' temp folders, removed by close() whatever became of the workers
        self.temp_root = tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-pool-")
        # context: a multiprocessing start method's (the benchmark compares them)
        self._ctx = worker_context() if context is None else context
        self._tokens = itertools.count()
        self.pool: ProcessPoolExecutor | None = self._pool()
        # what close() did not finish (a second signal's KeyboardInterrupt inside it or
        # before it) is finished at the interpreter's exit
        self._owner, self._closing = os.getpid(), None
        atexit.register(self._at_exit)

    def _pool(self) -> ProcessPoolExecutor:
        self._starts = self._ctx.Queue()
        self._up = False  # has a worker of this pool come up (its imports done)?
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=self._ctx,
                                   initializer=_worker_init,
                                   initargs=(os.getpid(), self.temp_root, self._starts,
                                             dict(os.environ)))

    def evaluate_batch(self, xs: list[np.ndarray], deadline: float | None = None) -> list[EvaluationResult]:
        tasks = split(self.job, xs, self.workers)
        done: list[EvaluationResult | None] = [None] * len(tasks)
        tries = [0] * len(tasks)
        todo = list(range(len(tasks)))
        while todo:
            if self.pool is None:
                self.pool = self._pool()
            lost, hung = self._round(tasks, xs, todo, done, deadline)
            if not lost and not hung:
                break
            self._teardown(hung)  # a pool with a dead or hung worker is not used again
            for k in hung:
                i, part = tasks[k]
                done[k] = failed_result(xs[i], part, _hung_reason(self.timeout_s))
            todo = []
            for k, why in lost:
                tries[k] += 1
                if tries[k] < 2:
                    todo.append(k)
                else:
                    i, part = tasks[k]
                    done[k] = failed_result(xs[i], part, f"lost twice: {why}")
            if lost:
                log.warning("a worker died: %d task(s) lost, %d retried on a fresh pool",
                            len(lost), len(todo))
        return _collect(xs, tasks, done, self.job.objective)

    def _round(self, tasks: list[tuple[int, Job]], xs: list[np.ndarray], todo: list[int],
               done: list[Any], deadline: float | None) -> tuple[list[tuple[int, str]], dict[int, int]]:
        """Submit ``todo`` and wait for them: the tasks lost to a dying worker (with why)
        and the hung ones (task -> worker pid); the others' results go into ``done``."""
        assert self.pool is not None
        lost: list[tuple[int, str]] = []
        waiting: dict[int, Future] = {}
        token_of: dict[int, int] = {}
        for k in todo:
            tok = next(self._tokens)
            try:  # a pool whose worker died between batches breaks here, not in result()
                waiting[k] = self.pool.submit(pool_task, tok, tasks[k][1], xs[tasks[k][0]])
                token_of[tok] = k
            except BrokenProcessPool as exc:
                lost.append((k, f"worker process died, pool broken ({exc})"))
        started: dict[int, tuple[int, float]] = {}  # task -> (worker pid, when it started)
        hung: dict[int, int] = {}
        alive = time.monotonic()  # the pool's last sign of life: a worker up, a task started or done
        while waiting:
            now = time.monotonic()
            span = POLL_S if deadline is None else max(0.0, min(POLL_S, deadline - now))
            finished, _ = wait_futures(list(waiting.values()), timeout=span,
                                       return_when=FIRST_COMPLETED)
            now = time.monotonic()
            for tok, pid in self._drained():
                if tok is None:  # a worker has come up
                    alive, self._up = now, True
                elif token_of.get(tok) in waiting:
                    started[token_of[tok]] = (pid, now)
                    alive = now
            for k in [k for k, f in waiting.items() if f in finished]:
                f = waiting.pop(k)
                alive = now
                try:
                    done[k] = f.result()
                except BrokenProcessPool as exc:
                    lost.append((k, f"worker process died ({exc})"))
            if not waiting:
                break
            if deadline is not None and now >= deadline:
                log.warning("the deadline passed with %d task(s) of the batch outstanding: the "
                            "batch is given up (not recorded) and the pool's workers killed",
                            len(waiting))
                self._teardown({k: started[k][0] for k in waiting if k in started})
                raise DeadlinePassed(len({tasks[k][0] for k in waiting}), len(xs))
            for k in [k for k in waiting if k in started and now - started[k][1] > self.timeout_s]:
                pid = started[k][0]
                log.warning("worker process %d did not answer within %g s: its evaluation is "
                            "recorded failed, the worker killed and replaced", pid, self.timeout_s)
                hung[k] = pid
                waiting.pop(k)
            if (waiting and self._up and not any(k in started for k in waiting)
                    and now - alive > self.timeout_s):
                # nothing started nor finished for that long since the pool was up: no
                # worker takes tasks (one stopped while it held the pool's queue); a fresh
                # pool runs them (a pool still starting is not timed: its imports may be slow)
                log.warning("no worker of the pool started an evaluation within %g s: %d "
                            "task(s) retried on a fresh pool", self.timeout_s, len(waiting))
                lost += [(k, f"no worker of the pool started it within {self.timeout_s:g} s")
                         for k in waiting]
                waiting.clear()
        return lost, hung

    def _drained(self) -> list[tuple[int | None, int]]:
        """The start messages the workers have sent so far."""
        out = []
        while True:
            try:
                out.append(self._starts.get_nowait())
            except (queue.Empty, OSError, ValueError):
                return out

    def _teardown(self, hung: dict[int, int] | None = None) -> None:
        """Kill this pool's workers (a stopped one included: SIGKILL needs no answer) and
        forget the pool; the next batch starts a fresh one."""
        pool, self.pool = self.pool, None
        if pool is None:
            return
        procs = list((getattr(pool, "_processes", None) or {}).copy().values())
        for pid in (hung or {}).values():
            _kill(pid)
        for p in procs:
            _kill(p.pid)
        pool.shutdown(wait=True, cancel_futures=True)
        self._starts.close()

    def close(self) -> None:
        pool, self.pool = self.pool, None
        self._closing = pool
        procs: list[Any] = []
        try:
            if pool is not None:  # idle workers exit at once; a busy or stopped one is killed
                procs = list((getattr(pool, "_processes", None) or {}).copy().values())
                pool.shutdown(wait=False, cancel_futures=True)
                end = time.monotonic() + STOP_GRACE_S
                for p in procs:
                    p.join(max(0.0, end - time.monotonic()))
                for p in procs:
                    if _running(p):
                        log.warning("worker process %d still running %g s after the pool was "
                                    "closed: killed", p.pid, STOP_GRACE_S)
                        _kill(p.pid)
                        p.join(5.0)
                self._starts.close()
        finally:
            # a close cut short (a second signal inside it) still ends every worker, a
            # worker the pool started since too, so that none writes into the folder while
            # it is removed
            if pool is not None:
                procs += [p for p in (getattr(pool, "_processes", None) or {}).copy().values()
                          if p not in procs]
            _end(procs)
            remove_tree(self.temp_root)
            atexit.unregister(self._at_exit)

    def _at_exit(self) -> None:
        """At the interpreter's exit, the rest of a close cut short, or never reached: the
        pool's workers that still run killed, their folder removed (in this process only:
        not in a child that inherited the hook)."""
        if os.getpid() != self._owner:
            return
        pool = self.pool or self._closing
        _end(list((getattr(pool, "_processes", None) or {}).copy().values()))
        remove_tree(self.temp_root)


def _end(procs: Sequence[Any]) -> None:
    """Kill the pool's worker processes that still run, then wait for each (1 s at most)."""
    for p in procs:
        if _running(p):
            _kill(p.pid)
    for p in procs:
        try:
            p.join(1.0)
        except (ValueError, AssertionError, OSError):  # closed or not ours to join
            pass


def remove_tree(path: str, tries: int = 10) -> None:
    """Remove a folder whose writers have just been killed: again while it is still there
    (a file that a dying writer created while it was being removed), for at most
    ``tries`` x 0.05 s."""
    for _ in range(tries):
        shutil.rmtree(path, ignore_errors=True)
        if not os.path.exists(path):
            return
        time.sleep(0.05)


def _running(p: Any) -> bool:
    """Whether a pool's worker process still runs. ``is_alive`` is not enough: the pool's
    own thread may have reaped the process first, and ``is_alive`` then reads the failed
    ``waitpid`` as alive; the process's sentinel is ready once it ended."""
    if p.exitcode is not None:
        return False
    try:
        return not mp_wait([p.sentinel], 0)
    except (ValueError, OSError):  # the pool closed the process object: it was joined
        return False


def _kill(pid: int | None) -> None:
    if pid:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


class _Shared:
    """One Dask client that several executors of this process use at once (a fleet's
    nights): distributed's synchronous API does not take one client per thread, and a
    topic has one handler per client, so the start events are passed on to each."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self.listeners: list[Callable[[Any], None]] = []
        self.lock = threading.Lock()
        self.closed = False

    def close(self) -> None:
        """Close the client once; a lost scheduler's client quietly (its reconnecting would
        log a traceback beside the error that already says so)."""
        with self.lock:
            if self.closed:
                return
            self.closed = True
        lost = self.client.status != "running"
        with _quiet("distributed") if lost else contextlib.nullcontext():
            try:
                self.client.close(timeout=STOP_GRACE_S)
            except Exception as exc:  # noqa: BLE001 - a lost scheduler: nothing left to close
                log.debug("closing the shared Dask client: %s", exc)

    def dispatch(self, event: Any) -> None:
        with self.lock:
            listeners = list(self.listeners)
        for f in listeners:
            f(event)


_SHARED: dict[str, _Shared] = {}


@contextlib.contextmanager
def shared_dask(address: str) -> Iterator[None]:
    """While inside, every :class:`DaskExecutor` of scheduler ``address`` in this process
    submits through one client (a fleet's nights at once on one cluster)."""
    from distributed import Client

    _calm_comms()
    try:
        client = Client(address, set_as_default=False)
    except OSError as exc:
        raise ClusterLost(f"could not reach the Dask scheduler {address}: {exc}", "start the cluster") from None
    shared = _Shared(client)
    client.subscribe_topic(START_TOPIC, shared.dispatch)
    _SHARED[address] = shared
    try:
        yield
    finally:
        _SHARED.pop(address, None)
        shared.close()


def _comm_lost(exc: BaseException) -> bool:
    """Whether ``exc`` is what distributed raises when the scheduler went away under a
    call: its connection closed or reset (``CommClosedError``, ``ConnectionError``), or the
    client's event loop already stopped by the loss."""
    from distributed.comm.core import CommClosedError

    return (isinstance(exc, (CommClosedError, ConnectionError))
            or (isinstance(exc, RuntimeError) and "IOLoop is closed" in str(exc)))


class DaskExecutor:
    """A Dask distributed cluster: ``scheduler`` address, or a ``LocalCluster`` of
    ``workers`` single-threaded worker processes. Each worker keeps its evaluator.

    Each task logs an event when it starts; one not done ``timeout_s`` later is cancelled,
    recorded failed and its worker restarted by its nanny (killed if it does not stop).
    """

    name = "dask"

    def __init__(self, job: Job, workers: int, scheduler: str | None = None,
                 timeout_s: float = EVALUATION_TIMEOUT_S) -> None:
        import dask
        from distributed import Client, LocalCluster

        _calm_comms()
        self.job, self.timeout_s = job, timeout_s
        self.started: dict[Any, tuple[str, float]] = {}  # task key -> (worker, when)
        # a task whose worker dies is retried once on another worker, then fails
        dask.config.set({"distributed.scheduler.allowed-failures": 1})
        self._shared = _SHARED.get(scheduler) if scheduler else None
        if self._shared is not None:  # a fleet's night among others: their one client
            self.cluster, self.address, self.client = None, scheduler, self._shared.client
            shared, self._shared = self._shared, None  # until it is found alive
            if shared.closed or self.client.status != "running":  # lost under another night
                raise self._lost(f"client {self.client.status}")
            self.workers = len(self._present()) or workers
            self._shared = shared
            with shared.lock:
                shared.listeners.append(self._on_start)
            return
        if scheduler:
            self.cluster = None
            self.address = scheduler
            try:
                self.client = Client(scheduler)
            except OSError as exc:
                raise ClusterLost(f"could not reach the Dask scheduler {scheduler}: {exc}",
                                  "start the cluster") from None
        else:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
            self.address = self.cluster.scheduler_address
        self.client.subscribe_topic(START_TOPIC, self._on_start)
        self.workers = len(self._present()) or workers
        self._on_workers(sweep_temp, "removing dead processes' temp folders")

    def _on_start(self, event: tuple[float, dict[str, Any]]) -> None:
        msg = event[1]
        self.started[msg["key"]] = (msg["worker"], time.monotonic())

    def _on_workers(self, fn: Any, what: str) -> None:
        """``fn`` on every worker, waiting at most :data:`STOP_GRACE_S` (a stopped
        worker does not answer)."""
        try:
            self.client.sync(self.client._run, fn, on_error="return", callback_timeout=STOP_GRACE_S)
        except Exception as exc:  # a worker gone or stopped keeps nothing  # noqa: BLE001
            log.debug("%s on the Dask workers: %s", what, exc)

    def evaluate_batch(self, xs: list[np.ndarray], deadline: float | None = None) -> list[EvaluationResult]:
        from distributed import KilledWorker
        from distributed.client import FutureCancelledError

        tasks = split(self.job, xs, self.workers)
        try:
            futs = self.client.map(dask_task, [t[1] for t in tasks], [xs[i] for i, _ in tasks],
                                   pure=False, priority=priority(deadline))
        except Exception as exc:
            if not _comm_lost(exc):
                raise
            raise self._lost(f"submitting the batch: {type(exc).__name__}: {exc}") from None
        done: list[EvaluationResult | None] = [None] * len(tasks)
        waiting = dict(enumerate(futs))
        no_worker: float | None = None  # since when the scheduler has had no worker
        checked = 0.0
        while waiting:
            now = time.monotonic()
            span = POLL_S if deadline is None else max(0.0, min(POLL_S, deadline - now))
            try:
                _wait_dask(list(waiting.values()), span, self.client)
            except Exception as exc:
                if not _comm_lost(exc):
                    raise
                self._cancel(waiting)
                raise self._lost(f"waiting on the batch: {type(exc).__name__}: {exc}") from None
            for k in [k for k, f in waiting.items() if f.done()]:
                f = waiting.pop(k)
                self.started.pop(f.key, None)
                i, part = tasks[k]
                try:
                    done[k] = f.result()
                except KilledWorker as exc:
                    done[k] = failed_result(xs[i], part, f"lost twice: worker process died ({exc})")
                except FutureCancelledError as exc:  # only the client cancels: the scheduler is gone
                    self._cancel(waiting)
                    raise self._lost(exc.reason) from None
                except Exception as exc:
                    if not _comm_lost(exc):
                        raise
                    self._cancel(waiting)  # the scheduler died while the result was fetched
                    raise self._lost(f"fetching a result: {type(exc).__name__}: {exc}") from None
            if self.client.status != "running":
                self._cancel(waiting)
                raise self._lost(f"client {self.client.status}")
            if not waiting:
                break
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                log.warning("the deadline passed with %d task(s) of the batch outstanding on the "
                            "Dask cluster %s: the batch is given up (not recorded)", len(waiting),
                            self.address)
                self._give_up(waiting)
                raise DeadlinePassed(len({tasks[k][0] for k in waiting}), len(xs))
            late = {k: f for k, f in waiting.items()
                    if f.key in self.started and now - self.started[f.key][1] > self.timeout_s}
            present = self._present() if late else set()
            for k, f in late.items():
                s = self.started[f.key]
                if s[0] not in present:  # its worker left: the scheduler runs it elsewhere
                    del self.started[f.key]
                else:
                    log.warning("Dask worker %s did not answer within %g s: its evaluation is "
                                "recorded failed, the worker restarted", s[0], self.timeout_s)
                    waiting.pop(k)
                    f.cancel()
                    i, part = tasks[k]
                    done[k] = failed_result(xs[i], part, _hung_reason(self.timeout_s))
                    self._restart([s[0]])
            if waiting and now - checked > 5 * POLL_S:  # is anyone there to run them?
                checked = now
                if self._present():
                    no_worker = None
                elif no_worker is None:
                    no_worker = now
                    log.warning("the Dask scheduler %s has no worker: %d task(s) wait; the run "
                                "stops if none comes within %g s", self.address, len(waiting),
                                self.timeout_s)
                elif now - no_worker > self.timeout_s:
                    self._cancel(waiting)
                    raise ClusterLost(f"the Dask scheduler {self.address} has had no worker for "
                                      f"{self.timeout_s:g} s ({len(waiting)} task(s) waiting)",
                                      "start Dask workers")
        return _collect(xs, tasks, done, self.job.objective)

    def _lost(self, detail: str) -> ClusterLost:
        return ClusterLost(f"lost the Dask scheduler {self.address}: the client's connection to "
                           f"it closed ({detail})")

    def _present(self) -> set[str]:
        """The workers the scheduler has now."""
        try:
            return set(self.client.scheduler_info()["workers"])
        except Exception as exc:  # noqa: BLE001 - whatever the comm raised, said as seen
            raise self._lost(f"asking it for its workers: {type(exc).__name__}: {exc}") from None

    def _cancel(self, waiting: dict[int, Any]) -> None:
        try:
            if waiting and self.client.status == "running":
                self.client.cancel(list(waiting.values()))
        except Exception as exc:  # noqa: BLE001 - the scheduler may be gone already
            log.debug("cancelling the outstanding tasks: %s", exc)
        waiting.clear()

    def _give_up(self, waiting: dict[int, Any]) -> None:
        """The deadline: cancel the batch; a worker still on one of its tasks is restarted
        (it may be hung; its result would be thrown away)."""
        busy = sorted({self.started[f.key][0] for f in waiting.values() if f.key in self.started})
        self._cancel(waiting)
        if busy:
            self._restart(busy)

    def _restart(self, workers: list[str]) -> None:
        try:
            status = self.client.restart_workers(workers, timeout=RESTART_S, raise_for_error=False)
        except Exception as exc:  # noqa: BLE001 - said, and the run goes on
            status = {w: f"{type(exc).__name__}: {exc}" for w in workers}
        for w, st in status.items():
            if st != "OK":
                log.warning("Dask worker %s could not be restarted (%s): it keeps its slot until "
                            "the scheduler drops it", w, st)

    def close(self) -> None:
        if self._shared is not None:  # the client and the workers' evaluators are the fleet's
            with self._shared.lock:
                self._shared.listeners.remove(self._on_start)
            if self.client.status != "running":  # lost: no other night can use it either
                self._shared.close()
            return
        lost = self.client.status != "running"
        if not lost:  # the workers' evaluators: projects, temp folders
            self._on_workers(close_worker, "closing the evaluators")
        # a lost scheduler: the client's reconnecting, cancelled here, would log its own
        # traceback and "failed to reconnect" beside the error that already says so
        with _quiet("distributed") if lost else contextlib.nullcontext():
            try:
                self.client.close(timeout=STOP_GRACE_S)
            except Exception as exc:  # noqa: BLE001 - a lost scheduler: nothing left to close
                log.debug("closing the Dask client: %s", exc)
        if self.cluster is not None:
            self.cluster.close(timeout=STOP_GRACE_S)


def _calm_comms() -> None:
    """distributed's batched sender logs a closed connection at INFO *with its traceback*
    ("Batched Comm Closed"), on the operator's console when a scheduler dies mid-night; the
    executor says so itself (:class:`ClusterLost`, or the night resumed on local workers),
    so that logger keeps its warnings and errors only. Called once distributed is
    imported (its import sets its loggers' levels)."""
    logging.getLogger("distributed.batched").setLevel(logging.WARNING)


@contextlib.contextmanager
def _quiet(name: str) -> Iterator[None]:
    """No log record of logger ``name`` (and its children) while inside."""
    lg = logging.getLogger(name)
    was = lg.disabled
    lg.disabled = True
    kids = [c for n, c in logging.root.manager.loggerDict.items()
            if n.startswith(name + ".") and isinstance(c, logging.Logger) and not c.disabled]
    for c in kids:
        c.disabled = True
    try:
        yield
    finally:
        lg.disabled = was
        for c in kids:
            c.disabled = False


def priority(deadline: float | None) -> int:
    """A batch's Dask priority: the nearer its night's deadline (``time.monotonic()``),
    the sooner it runs, so that nights sharing one cluster (a fleet's) end in the order
    they must; a night without a deadline comes last."""
    return -(2**40) if deadline is None else -int(deadline)


def _wait_dask(futs: list[Any], timeout: float, client: Any = None) -> None:
    """Until one of ``futs`` is done or ``timeout`` s have passed (``client``: the one the
    futures came from, made this thread's current: a fleet's shared one is nobody's default)."""
    from distributed import wait
    from distributed.client import FuturesCancelledError

    try:
        with client.as_current() if client is not None else contextlib.nullcontext():
            wait(futs, timeout=max(timeout, 0.01), return_when="FIRST_COMPLETED")
    except (TimeoutError, FuturesCancelledError):  # a cancelled one is looked at by the caller
        pass


def lost_summary(reasons: Sequence[Sequence[str]]) -> tuple[int, str]:
    """How many of a run's evaluations (each given by its reasons) its workers did not
    deliver, and what became of them in words: ``"3 of 8 evaluations lost: their workers
    died (...)"``; ``(0, "")`` when every evaluation was simulated."""
    died: list[str] = []
    hung: list[str] = []
    other: list[str] = []
    for rs in reasons:
        why = next((r.split(NOT_EVALUATED, 1)[1] for r in rs if NOT_EVALUATED in r), None)
        if why is None:
            continue
        m = _DIED.match(why)
        if m:
            died.append(m.group(1))
        elif why.startswith("worker did not answer"):
            hung.append(why)
        else:
            other.append(why)
    n = len(died) + len(hung) + len(other)
    if not n:
        return 0, ""
    parts = []
    if died:
        parts.append(f"their workers died, {'each' if len(died) > 1 else 'it'} tried twice "
                     f"({died[0]})")
    if hung:
        parts.append(f"{'their workers' if len(hung) > 1 else 'its worker'} "
                     f"{hung[0].removeprefix('worker ')}")
    parts += other[:1]
    return n, f"{n} of {len(reasons)} evaluations lost: {'; '.join(parts)}"


_DIED = re.compile(r"lost twice: worker process died(?:, pool broken)? \((.*)\)$", re.DOTALL)


def _collect(xs: list[np.ndarray], tasks: list[tuple[int, Job]], done: list[Any],
             objective: str) -> list[EvaluationResult]:
    pieces: list[list[EvaluationResult]] = [[] for _ in xs]
    for (i, _), r in zip(tasks, done):
        pieces[i].append(r)
    return [merge(x, p, objective) if len(p) > 1 else p[0] for x, p in zip(xs, pieces)]


def job_of(ev: Evaluator) -> Job:
    """The recipe of ``ev`` for its workers: its parsed config, network description,
    horizon, INP texts and today's control's calibration of every scenario (run here if
    not yet), so that a worker runs exactly what ``ev`` runs, reads no file and runs
    today's control not again."""
    return Job(str(ev.cfg.path), ev.scenarios, ev.objective, cfg=ev.cfg, info=ev.info, days=ev.days,
               engines=Engines.of(ev.engine_texts(), ev.calibrations()))


def make_executor(kind: str, ev: Evaluator, workers: int = 2, scheduler: str | None = None,
                  timeout_s: float = EVALUATION_TIMEOUT_S) -> SerialExecutor | ProcessExecutor | DaskExecutor:
    """The backend of a run. ``ev`` is the run's own evaluator (serial) or its recipe;
    ``timeout_s``: a worker's time for one evaluation before it is killed."""
    if kind == "serial":
        return SerialExecutor(ev)
    job = job_of(ev)
    if kind == "processes":
        return ProcessExecutor(job, workers, timeout_s)
    if kind == "dask":
        return DaskExecutor(job, workers, scheduler, timeout_s)
    raise ValueError(f"unknown executor {kind!r}")
