"""``[nightly]`` and ``[execution]``: when and where the nightly job runs its evaluations."""

from __future__ import annotations

from pathlib import Path

from wdn_control.model.config.keys import Key, keyed
from wdn_control.model.config.optimizer import MAX_EVALUATIONS
from wdn_control.model.config.reader import TableReader
from wdn_control.model.config.records import ExecutionSettings, NightlySettings, NightWindow

_N = NightlySettings(Path("."), Path("."), Path("."), Path("."))
_E = ExecutionSettings()

NIGHTLY_KEYS = keyed(
    Key("store", "path", "The SQLite store of every run and evaluation, relative to the site "
        "file.", "runs/store.sqlite"),
    Key("outbox", "path", "Where each night's folder and the `latest` link are published.",
        "runs/outbox"),
    Key("workdir", "path", "Scratch folder of the running night.", "runs/work"),
    Key("log", "path", "The nightly job's log file.", "runs/nightly.log"),
    Key("schedule", "string", 'When the job runs: a crontab line with 5 fields ("0 2 * * *").',
        _N.schedule),
    Key("timezone", "string", "IANA time zone of the schedule and of the night's date.",
        _N.timezone),
    Key("budget", "integer", "Evaluations after the initial design, each night.", _N.budget,
        "evaluations", 0, MAX_EVALUATIONS,
        bound_why="each evaluation is a full simulation of every demand day"),
    Key("deadline_minutes", "number", "The night stops with its best so far after this long.",
        _N.deadline_minutes, "min", 0.0, above=True),
    Key("window_start", 'clock time "HH:MM"', "The night's window opens, in `timezone`: the "
        "service starts no night outside its window (with `window_end`).", None,
        none="no window: the night ends at its deadline alone"),
    Key("window_end", 'clock time "HH:MM"', "The night's window closes (before `window_start`: "
        "the next day): a night still searching then publishes its best so far.", None,
        none="no window"),
    Key("gate_margin", "number", "Publish only if the candidate is this share cheaper than "
        "the deployed rules.", _N.gate_margin, "share of the baseline cost", 0.0, 1.0),
    Key("manual_approval", "true or false", "A night that passes the gate waits for "
        "`wdn-control deploy` before its rules count as deployed.", _N.manual_approval),
    Key("misfire_grace_s", "integer", "`serve` still runs a night this late (a machine that "
        "was asleep at the scheduled time).", _N.misfire_grace_s, "s", 1, 7 * 86400,
        bound_why="a night more than a week late is not that night's any more"),
    Key("warm_best", "integer", "Best evaluations of earlier nights put first in the night's "
        "design.", _N.warm_best, "evaluations", 0),
    Key("max_drift_m_per_day", "number", "The gate: how fast a tank may fall over the "
        "multi-day check.", _N.max_drift_m_per_day, "m/day", 0.0),
)
EXECUTION_KEYS = keyed(
    Key("executor", "one of", '"serial", "processes" (local worker processes) or "dask" (a '
        "Dask cluster).", _E.executor, choices=("serial", "processes", "dask")),
    Key("workers", "integer", "Worker processes (0: one per CPU core).", _E.workers, lo=0),
    Key("scheduler", "string", 'Dask scheduler address ("tcp://host:8786").', _E.scheduler,
        none="a LocalCluster on this machine"),
    Key("batch", "integer", "Proposals per iteration (0: one per worker).", _E.batch, lo=0),
    Key("evaluation_timeout_s", "number", "A worker process (or Dask worker) that has not "
        "answered one evaluation this long after starting it is killed and replaced, and the "
        "evaluation recorded infeasible with that reason. Generous on purpose, and fixed: "
        "the slowest sample site (Net6, 7 demand days) takes 2.4 s an evaluation, so only a "
        "hung or stopped worker reaches it; raise it for a network whose evaluation takes "
        "minutes. The night's deadline holds whatever this is.",
        _E.evaluation_timeout_s, "s", 0.0, above=True),
)


def read_nightly(r: TableReader, base: Path) -> NightlySettings | None:
    """The ``[nightly]`` table, or None when the site has none."""
    if not r.table:
        return None
    r.check_keys()

    def path(k: str) -> Path:
        given = r.get(k, str, what="a path, relative to this file")
        if not given.strip():  # "" is the site's own folder: never a store, log or outbox
            raise r.fail(k, "expected a path, relative to this file, got an empty string")
        return (base / given).resolve()

    store = path("store")
    sched = r.get("schedule", str, what='a crontab line such as "0 2 * * *"')
    if len(sched.split()) != 5:
        raise r.fail("schedule", f'expected a crontab line with 5 fields ("0 2 * * *"), got {sched!r}')
    tz = r.timezone()
    window = None
    if ("window_start" in r.table) != ("window_end" in r.table):
        given, missing = (("window_start", "window_end") if "window_start" in r.table
                          else ("window_end", "window_start"))
        raise r.fail(missing, f"expected {missing} beside {given} (a window has both ends)")
    if "window_start" in r.table:
        window = NightWindow(r.clock("window_start"), r.clock("window_end", allow_24=True))
        if window.start_s == window.end_s % 86400:
            raise r.fail("window_end", "expected a window_end other than window_start (the window "
                         "would be empty)")
    return NightlySettings(
        store=store, outbox=path("outbox"), workdir=path("workdir"), log=path("log"),
        schedule=sched, timezone=tz, budget=r.integer("budget"),
        deadline_minutes=r.number("deadline_minutes"),
        gate_margin=r.number("gate_margin"),
        manual_approval=r.get("manual_approval", bool),
        misfire_grace_s=r.integer("misfire_grace_s"),
        warm_best=r.integer("warm_best"),
        max_drift_m_per_day=r.number("max_drift_m_per_day"), window=window)


def read_execution(r: TableReader) -> ExecutionSettings:
    """The ``[execution]`` table."""
    r.check_keys()
    sched = r.get("scheduler", str, what='a Dask scheduler address such as "tcp://host:8786"')
    if sched is not None and not sched.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise r.fail("scheduler", f'expected a Dask scheduler address such as "tcp://host:8786", got {sched!r}')
    return ExecutionSettings(executor=r.choice("executor"), workers=r.integer("workers"),
                             scheduler=sched, batch=r.integer("batch"),
                             evaluation_timeout_s=r.number("evaluation_timeout_s"))
