"""Where evaluations run: serial, local processes, or a Dask cluster -- behind one interface.

Every backend opens the site's EPANET projects once per worker and reuses them: a worker
process holds one :class:`~wdn_control.simulation.evaluator.Evaluator` built from a
picklable :class:`Job` (config path, scenarios, objective). ``evaluate_batch`` returns
results in the order of the points given, so a batch gives the same numbers whatever
ran it.

Faults: a worker that dies (a crash inside the EPANET library, a killed process) costs
the evaluations it held; they are retried once on a fresh worker, then recorded as
failed with the reason, and the run goes on.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import numpy as np

from wdn_control.simulation.evaluator import DemandScenario, Evaluator
from wdn_control.simulation.results import EvaluationResult, ScenarioResult

log = logging.getLogger("wdn_control.execution")


@dataclass(frozen=True)
class Job:
    """What a worker needs to build its evaluator (all picklable)."""

    config: str
    scenarios: tuple[DemandScenario, ...]
    objective: str


def failed_result(x: np.ndarray, job: Job, reason: str) -> EvaluationResult:
    """An evaluation lost twice to dying workers: infeasible, with the reason."""
    from wdn_control.simulation.results import DayRun, SimMessage

    nan = float("nan")
    run = DayRun(False, SimMessage(0, 0, reason), (), nan, nan, (), (), nan, "", 0,
                 np.array([]), np.array([]), 0, 0.0, None)
    from wdn_control.simulation.results import Violation

    v = Violation("worker", "execution", 0.0, 0.0, -1.0, "", None, 1, reason)
    per = tuple(ScenarioResult(s.name, s.weight, run, (v,)) for s in job.scenarios)
    return EvaluationResult("failed", tuple(float(a) for a in x), per, job.objective, 0.0)


# -- the worker side (module level: picklable by reference) ----------------------------------
_WORKER: dict[str, Any] = {}


def _evaluator(job: Job) -> Evaluator:
    ev = _WORKER.get("ev")
    if ev is None or _WORKER.get("job") != job:
        from wdn_control.site import load_site

        if ev is not None:
            ev.close()
        site = load_site(job.config)
        ev = Evaluator(site.cfg, site.info, job.scenarios, job.objective)
        ev.baseline()
        _WORKER.update(ev=ev, job=job)
    return ev


def evaluate_one(job: Job, x: np.ndarray) -> EvaluationResult:
    """Evaluate one point on this worker's (cached) evaluator."""
    return _evaluator(job).evaluate(np.asarray(x, float))


def worker_pid(_: int = 0) -> int:
    return os.getpid()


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
        self.job, self.workers = job, workers
        self.pool = self._pool()

    def _pool(self) -> ProcessPoolExecutor:
        # spawn, not fork: a worker must not inherit the parent's open EPANET projects or
        # the nightly lock (a forked child would hold the lock after the parent is killed)
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"))

    def evaluate_batch(self, xs: list[np.ndarray]) -> list[EvaluationResult]:
        out: list[EvaluationResult | None] = [None] * len(xs)
        todo = list(range(len(xs)))
        for attempt in (1, 2):
            futs = {i: self.pool.submit(evaluate_one, self.job, xs[i]) for i in todo}
            lost = []
            for i, f in futs.items():
                try:
                    out[i] = f.result()
                except BrokenProcessPool as exc:
                    lost.append((i, f"worker process died ({exc})"))
            if not lost:
                break
            log.warning("a worker died: %d evaluation(s) lost, attempt %d", len(lost), attempt)
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = self._pool()
            todo = [i for i, _ in lost]
            if attempt == 2:
                for i, why in lost:
                    out[i] = failed_result(xs[i], self.job, f"lost twice: {why}")
        return out  # type: ignore[return-value]

    def pids(self) -> list[int]:
        return sorted(set(self.pool.map(worker_pid, range(4 * self.workers))))

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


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

        futs = self.client.map(evaluate_one, [self.job] * len(xs), list(xs), pure=False)
        out = []
        for x, f in zip(xs, futs):
            try:
                out.append(f.result())
            except KilledWorker as exc:
                out.append(failed_result(x, self.job, f"lost twice to dying workers ({exc})"))
        return out

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(kind: str, ev: Evaluator, workers: int = 2,
                  scheduler: str | None = None) -> SerialExecutor | ProcessExecutor | DaskExecutor:
    """The backend of a run. ``ev`` is the run's own evaluator (serial) or its recipe."""
    if kind == "serial":
        return SerialExecutor(ev)
    job = Job(str(ev.cfg.path), ev.scenarios, ev.objective)
    if kind == "processes":
        return ProcessExecutor(job, workers)
    if kind == "dask":
        return DaskExecutor(job, workers, scheduler)
    raise ValueError(f"unknown executor {kind!r}")
