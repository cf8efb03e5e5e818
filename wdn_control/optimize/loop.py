"""The optimisation loop: ask, evaluate, record, tell -- until the budget, a deadline or a stop.

Every evaluation is appended to a JSON-lines log as soon as it completes (x by name,
cost, verdict, reasons, wall time), so that a run can be analysed and resumed: on resume
the logged evaluations are told to the optimizer again, in order, and the loop goes on
from there without repeating any.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wdn_control.errors import InputError
from wdn_control.optimize.optimizer import RandomSearch, Trial
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.results import EvaluationResult


@dataclass(frozen=True)
class Record:
    """One logged evaluation."""

    index: int
    trial: Trial
    note: str = ""


@dataclass(frozen=True)
class LoopOutcome:
    """What the loop did."""

    records: tuple[Record, ...]
    stopped: str  # "budget" | "interrupted" | "deadline"
    resumed: int  # how many records came from an earlier run's log


def read_log(path: Path, names: tuple[str, ...]) -> list[Record]:
    """Records of an evaluation log (JSON lines); a torn last line is ignored."""
    out: list[Record] = []
    if not path.exists():
        return out
    lines = path.read_text(encoding="utf-8").splitlines()
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
            x = tuple(float(d["x"][k]) for k in names)
            t = Trial(x, float("nan") if d["cost"] is None else float(d["cost"]),
                      bool(d["feasible"]), d["phase"], tuple(d.get("reasons", ())),
                      float(d.get("wall_s", 0.0)), d.get("acquisition"))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            if n == len(lines):  # killed while writing the last line
                break
            raise InputError(f"{path}: line {n}: not an evaluation record ({exc})") from None
        out.append(Record(int(d["i"]), t, d.get("note", "")))
    return out


def _line(rec: Record, names: tuple[str, ...]) -> str:
    t = rec.trial
    return json.dumps({
        "i": rec.index, "phase": t.phase, "x": dict(zip(names, t.x)),
        "cost": None if math.isnan(t.cost) else t.cost, "feasible": t.feasible,
        "reasons": list(t.reasons), "wall_s": round(t.wall_s, 6),
        "acquisition": (None if t.acquisition is None or not math.isfinite(t.acquisition)
                        else t.acquisition),
        "note": rec.note, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    })


def trial_of(res: EvaluationResult, phase: str, acquisition: float | None) -> Trial:
    """The optimizer's view of an evaluation."""
    cost = res.cost if res.completed else float("nan")
    return Trial(tuple(res.x or ()), cost, res.feasible, phase, res.reasons, res.wall_s, acquisition)


def run_loop(ev: Evaluator, opt: RandomSearch, total: int, log_path: Path,
             on_eval: Callable[[Record, EvaluationResult | None], None] | None = None,
             deadline: float | None = None, resume: bool = False,
             stop: Any = None, executor: Any = None, batch: int = 1) -> LoopOutcome:
    """Run ``opt`` on ``ev`` until ``total`` evaluations (initial design included).

    Parameters
    ----------
    ev : the site's evaluator.
    opt : the optimizer (fresh; resumed records are told to it here).
    total : evaluations in all.
    log_path : the JSON-lines log, appended to as each evaluation completes.
    on_eval : called after each evaluation (progress display).
    deadline : ``time.monotonic()`` value after which the loop stops with the best so far.
    resume : continue from the records already in ``log_path``.
    stop : an object with ``is_set()`` (a ``threading.Event``): once set, the loop stops
        after the evaluation in flight (a service's SIGTERM).
    executor : where evaluations run (``wdn_control.ops.execution``); default: ``ev`` here.
    batch : proposals per iteration, evaluated together by the executor.
    """
    names = ev.space.names
    records: list[Record] = []
    if resume:
        records = read_log(log_path, names)
        for r in records:
            opt.tell(r.trial)
            if on_eval:
                on_eval(r, None)
    elif log_path.exists() and log_path.stat().st_size:
        raise InputError(f"{log_path}: an evaluation log is already there; use --resume to "
                         "continue that run or choose another output folder")
    resumed = len(records)
    stopped = "budget"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a", encoding="utf-8") as fh:
        try:
            while len(records) < total:
                if deadline is not None and time.monotonic() > deadline:
                    stopped = "deadline"
                    break
                if stop is not None and stop.is_set():
                    stopped = "interrupted"
                    break
                q = max(1, min(batch, total - len(records)))
                props = [opt.ask()] if q == 1 else opt.ask_batch(q)
                if executor is None:
                    results = [ev.evaluate(p.x, label=f"evaluation {len(records)}") for p in props]
                else:
                    results = executor.evaluate_batch([p.x for p in props])
                for prop, res in zip(props, results):
                    rec = Record(len(records), trial_of(res, prop.phase, prop.acquisition), prop.note)
                    fh.write(_line(rec, names) + "\n")
                    fh.flush()
                    os.fsync(fh.fileno())
                    opt.tell(rec.trial)
                    records.append(rec)
                    if on_eval:
                        on_eval(rec, res)
        except KeyboardInterrupt:
            stopped = "interrupted"
    return LoopOutcome(tuple(records), stopped, resumed)


def best_seen(records: tuple[Record, ...] | list[Record]) -> list[float | None]:
    """Lowest feasible cost after each evaluation (None until one is feasible)."""
    out: list[float | None] = []
    best = math.inf
    for r in records:
        if r.trial.feasible and r.trial.cost < best:
            best = r.trial.cost
        out.append(None if math.isinf(best) else best)
    return out


def best_record(records: tuple[Record, ...] | list[Record]) -> Record | None:
    feas = [r for r in records if r.trial.feasible]
    return min(feas, key=lambda r: (r.trial.cost, r.index)) if feas else None

