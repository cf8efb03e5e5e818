"""The optimisation loop: ask, evaluate, record, tell -- until the budget, a deadline or a stop.

Every batch of evaluations is appended to the run's journal as soon as it completes, as
one unit, so that a run can be analysed and resumed: on resume the journalled records
are told to the optimizer again, in order, and the loop goes on from there without
repeating any. Where evaluations run is the executor's business; the deadline is the
loop's and the executor's both: the loop asks no new batch past it, and an executor that
is still waiting for a batch when it passes gives the batch up (:class:`DeadlinePassed`).
Nothing of that batch is journalled -- a batch is the journal's unit, as when the process
is killed inside it -- and the run stops there with the batches it has.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from wdn_control.optimize.deadline import DeadlinePassed
from wdn_control.optimize.journal import Journal, Record
from wdn_control.optimize.optimizer import Optimizer, Trial
from wdn_control.simulation.results import EvaluationResult

Progress = Callable[[Record, "EvaluationResult | None"], None]
"""Called after each evaluation; ``None`` as the result for a record replayed on resume."""


class Executor(Protocol):
    """Where a batch of candidates is evaluated (``wdn_control.ops.execution``).

    ``deadline`` (a ``time.monotonic()`` value): waiting for the batch never goes past it;
    an executor that would raises :class:`DeadlinePassed`.
    """

    workers: int

    def evaluate_batch(self, xs: list[np.ndarray],
                       deadline: float | None = None) -> list[EvaluationResult]: ...

    def close(self) -> None: ...


class StopSignal(Protocol):
    def is_set(self) -> bool: ...


@dataclass(frozen=True)
class LoopOutcome:
    """What the loop did."""

    records: tuple[Record, ...]
    stopped: str  # "budget" | "interrupted" | "deadline"
    resumed: int  # how many records came from the journal
    abandoned: int = 0  # evaluations of a batch given up at the deadline (not journalled)


def trial_of(res: EvaluationResult, phase: str, acquisition: float | None) -> Trial:
    """The optimizer's view of an evaluation."""
    cost = res.cost if res.completed else float("nan")
    return Trial(tuple(res.x or ()), cost, res.feasible, phase, res.reasons, res.wall_s, acquisition,
                 res.margin, res.failed)


def run_loop(opt: Optimizer, executor: Executor, journal: Journal, total: int, *,
             on_eval: Progress | None = None, deadline: float | None = None,
             stop: StopSignal | None = None, batch_size: int = 1) -> LoopOutcome:
    """Run ``opt`` until ``total`` evaluations (initial design included) are journalled.

    Parameters
    ----------
    opt : the optimizer (fresh: the journal's records are told to it here).
    executor : where evaluations run.
    journal : where records are kept; what it already holds is replayed first.
    total : evaluations in all.
    on_eval : called after each evaluation (progress display).
    deadline : ``time.monotonic()`` value after which the loop stops with the best so far.
    stop : once set, the loop stops after the batch in flight (a service's SIGTERM).
    batch_size : proposals per iteration, evaluated together by the executor.
    """
    records = journal.replay()
    for r in records:
        opt.tell(r.trial)
        if on_eval:
            on_eval(r, None)
    resumed = len(records)
    stopped, abandoned = "budget", 0
    try:
        while len(records) < total:
            if deadline is not None and time.monotonic() > deadline:
                stopped = "deadline"
                break
            if stop is not None and stop.is_set():
                stopped = "interrupted"
                break
            q = max(1, min(batch_size, total - len(records)))
            props = [opt.ask()] if q == 1 else opt.ask_batch(q)
            try:
                results = executor.evaluate_batch([p.x for p in props], deadline=deadline)
            except DeadlinePassed:
                stopped, abandoned = "deadline", len(props)
                break
            new = [Record(len(records) + k, trial_of(res, p.phase, p.acquisition), p.note)
                   for k, (p, res) in enumerate(zip(props, results))]
            journal.append(new)
            records.extend(new)  # at once: a Ctrl-C in the progress bar below still counts them
            for rec, res in zip(new, results):
                opt.tell(rec.trial)
                if on_eval:
                    on_eval(rec, res)
    except KeyboardInterrupt:
        stopped = "interrupted"
        kept = journal.replay()  # a Ctrl-C between the journal's write and the list's
        if len(kept) > len(records):
            records = kept
    return LoopOutcome(tuple(records), stopped, resumed, abandoned)


def best_seen(records: Sequence[Record]) -> list[float | None]:
    """Lowest feasible cost after each evaluation (None until one is feasible)."""
    out: list[float | None] = []
    best = math.inf
    for r in records:
        if r.trial.feasible and r.trial.cost < best:
            best = r.trial.cost
        out.append(None if math.isinf(best) else best)
    return out


def best_record(records: Sequence[Record]) -> Record | None:
    """The cheapest feasible record (the earliest among equals)."""
    feas = [r for r in records if r.trial.feasible]
    return min(feas, key=lambda r: (r.trial.cost, r.index)) if feas else None
