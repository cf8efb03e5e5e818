"""Where evaluations run: serial, local processes, or a Dask cluster -- behind one interface.

Every backend opens the site's EPANET projects once per worker and reuses them: a worker
process holds one :class:`~wdn_control.simulation.evaluator.Evaluator` built from a
picklable :class:`Job` (config path, scenarios, objective). ``evaluate_batch`` returns
results in the order of the points given, so a batch gives the same numbers whatever
ran it.

Faults: a worker that dies (a crash inside the EPANET library, a killed process) costs
the evaluations it held; they are retried once on a fresh worker (a fresh pool, for local
processes, whether the broken pool is noticed by a result or by the next ``submit``),
then recorded as failed with the reason, and the run goes on. Workers ignore SIGINT (the
parent stops them: no traceback of theirs reaches the log), and their simulators' temp
folders live under one folder the executor removes when it closes.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import shutil
import signal
import tempfile
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wdn_control.model.config import SiteConfig
from wdn_control.model.demand import DemandScenario
from wdn_control.ops.faults import fault
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.margins import HARD_M
from wdn_control.simulation.results import (
    DayRun,
    EvaluationResult,
    ScenarioResult,
    SimMessage,
    Violation,
)

log = logging.getLogger("wdn_control.ops.execution")


@dataclass(frozen=True)
class Job:
    """What a worker needs to build its evaluator (all picklable).

    ``key`` identifies the evaluator a worker keeps: a hash of the config file's content,
    the scenarios and the objective, computed once here (not per evaluation on the worker).
    ``cfg``, when given, is the parsed config the worker uses as it is (the nightly job
    passes the one it started with, its INP pinned), so that a file edited while the night
    runs reaches no worker, not even one started after the edit; without it the worker
    reads ``config``.
    """

    config: str
    scenarios: tuple[DemandScenario, ...]
    objective: str
    key: str = ""
    cfg: SiteConfig | None = None

    def __post_init__(self) -> None:
        if not self.key:
            import hashlib

            h = hashlib.sha256(Path(self.config).read_bytes() if self.cfg is None else
                               f"{self.cfg.config_hash}:{self.cfg.network}".encode())
            for s in self.scenarios:
                h.update(repr((s.name, s.weight, sorted(s.patterns.items()))).encode())
            h.update(self.objective.encode())
            object.__setattr__(self, "key", h.hexdigest())

    def part(self, k: int, per: int) -> "Job":
        """Scenarios ``k, k + per, ...`` of this job (a round-robin chunk)."""
        if per == 1:
            return self
        return Job(self.config, self.scenarios[k::per], self.objective, f"{self.key}:{k}/{per}",
                   self.cfg)


def failed_result(x: np.ndarray, job: Job, reason: str) -> EvaluationResult:
    """An evaluation lost twice to dying workers: infeasible, with the reason."""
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
        from wdn_control.model.site import load_site, site_of

        site = load_site(job.config) if job.cfg is None else site_of(job.cfg)
        ev = Evaluator(site.cfg, site.info, job.scenarios, job.objective)
        ev.baseline()
        cache[key] = ev
    return ev


def evaluate_one(job: Job, x: np.ndarray) -> EvaluationResult:
    """Evaluate one point on this worker's (cached) evaluator."""
    fault("worker")
    return _evaluator(job).evaluate(np.asarray(x, float))


def close_worker() -> int:
    """Close this worker's evaluators (their EPANET projects and temp folders)."""
    cache = _WORKER.pop("evaluators", {})
    for ev in cache.values():
        ev.close()
    return len(cache)


def _worker_init(parent: int, temp_root: str) -> None:
    """A pool worker: its temp folders under the pool's, SIGINT left to the parent (a
    Ctrl-C stops the run there, after the batch in flight, without a traceback from each
    worker), and an exit of its own when the parent is killed."""
    from wdn_control.simulation import simulator

    simulator.TEMP_ROOT = temp_root
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _watch_parent(parent)


def _watch_parent(parent: int) -> None:
    """A worker whose parent was killed exits instead of lingering."""
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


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
    """In this process: the evaluator given."""

    name = "serial"

    def __init__(self, ev: Evaluator) -> None:
        self.ev = ev
        self.workers = 1

    def evaluate_batch(self, xs: list[np.ndarray]) -> list[EvaluationResult]:
        return [self.ev.evaluate(np.asarray(x, float)) for x in xs]

    def close(self) -> None:
        pass


class ProcessExecutor:
    """Local worker processes (``concurrent.futures``), each with its own open project."""

    name = "processes"

    def __init__(self, job: Job, workers: int) -> None:
        from wdn_control.simulation.simulator import TEMP_PREFIX

        self.job, self.workers = job, workers
        # the workers' temp folders, removed by close() whatever became of the workers
        self.temp_root = tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-pool-")
        self.pool = self._pool()

    def _pool(self) -> ProcessPoolExecutor:
        # spawn, not fork: a worker must not inherit the parent's open EPANET projects or
        # the nightly lock (a forked child would hold the lock after the parent is killed)
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                   initializer=_worker_init, initargs=(os.getpid(), self.temp_root))

    def evaluate_batch(self, xs: list[np.ndarray]) -> list[EvaluationResult]:
        tasks = split(self.job, xs, self.workers)
        done: list[EvaluationResult | None] = [None] * len(tasks)
        todo = list(range(len(tasks)))
        for attempt in (1, 2):
            lost = []
            futs = {}
            for k in todo:
                try:  # a pool whose worker died between batches breaks here, not in result()
                    futs[k] = self.pool.submit(evaluate_one, tasks[k][1], xs[tasks[k][0]])
                except BrokenProcessPool as exc:
                    lost.append((k, f"worker process died, pool broken ({exc})"))
            for k, f in futs.items():
                try:
                    done[k] = f.result()
                except BrokenProcessPool as exc:
                    lost.append((k, f"worker process died ({exc})"))
            if not lost:
                break
            log.warning("a worker died: %d task(s) lost, attempt %d of 2", len(lost), attempt)
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = self._pool()
            todo = sorted(k for k, _ in lost)
            if attempt == 2:
                for k, why in lost:
                    i, part = tasks[k]
                    done[k] = failed_result(xs[i], part, f"lost twice: {why}")
        return _collect(xs, tasks, done, self.job.objective)

    def close(self) -> None:
        try:
            self.pool.shutdown(wait=True, cancel_futures=True)
        finally:
            shutil.rmtree(self.temp_root, ignore_errors=True)


class DaskExecutor:
    """A Dask distributed cluster: ``scheduler`` address, or a ``LocalCluster`` of
    ``workers`` single-threaded worker processes. Each worker keeps its evaluator."""

    name = "dask"

    def __init__(self, job: Job, workers: int, scheduler: str | None = None) -> None:
        import dask
        from distributed import Client, LocalCluster

        self.job = job
        # a task whose worker dies is retried once on another worker, then fails
        dask.config.set({"distributed.scheduler.allowed-failures": 1})
        if scheduler:
            self.cluster = None
            self.client = Client(scheduler)
        else:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
        self.workers = len(self.client.scheduler_info()["workers"]) or workers

    def evaluate_batch(self, xs: list[np.ndarray]) -> list[EvaluationResult]:
        from distributed import KilledWorker

        tasks = split(self.job, xs, self.workers)
        futs = self.client.map(evaluate_one, [t[1] for t in tasks], [xs[i] for i, _ in tasks],
                               pure=False)
        done = []
        for (i, part), f in zip(tasks, futs):
            try:
                done.append(f.result())
            except KilledWorker as exc:
                done.append(failed_result(xs[i], part, f"lost twice to dying workers ({exc})"))
        return _collect(xs, tasks, done, self.job.objective)

    def close(self) -> None:
        try:  # the workers' evaluators: their EPANET projects and temp folders
            self.client.run(close_worker)
        except Exception as exc:  # a worker already gone keeps nothing open  # noqa: BLE001
            log.debug("closing the workers' evaluators: %s", exc)
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _collect(xs: list[np.ndarray], tasks: list[tuple[int, Job]], done: list[Any],
             objective: str) -> list[EvaluationResult]:
    pieces: list[list[EvaluationResult]] = [[] for _ in xs]
    for (i, _), r in zip(tasks, done):
        pieces[i].append(r)
    return [merge(x, p, objective) if len(p) > 1 else p[0] for x, p in zip(xs, pieces)]


def make_executor(kind: str, ev: Evaluator, workers: int = 2,
                  scheduler: str | None = None) -> SerialExecutor | ProcessExecutor | DaskExecutor:
    """The backend of a run. ``ev`` is the run's own evaluator (serial) or its recipe."""
    if kind == "serial":
        return SerialExecutor(ev)
    job = Job(str(ev.cfg.path), ev.scenarios, ev.objective, cfg=ev.cfg)
    if kind == "processes":
        return ProcessExecutor(job, workers)
    if kind == "dask":
        return DaskExecutor(job, workers, scheduler)
    raise ValueError(f"unknown executor {kind!r}")
