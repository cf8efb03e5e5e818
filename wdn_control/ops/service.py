"""``wdn-control serve``: the nightly job on an APScheduler ``BlockingScheduler``.

A ``CronTrigger`` from the site's ``schedule`` and ``timezone``, a fixed job id,
``coalesce`` (missed nights run once), ``max_instances = 1``, a misfire grace time.
SIGTERM and SIGINT stop the scheduler; a night in progress stops after the batch in
flight and stays resumable in the store (the next night, or ``nightly --once``, resumes
it); a second signal stops it at once (:func:`stop_on_signals` is the same rule for
``nightly --once``). Logs -- APScheduler's own warnings (a run skipped or missed) included -- go to the
site's log file and to the console, with a timestamp.

A night is keyed by its date in the site's time zone (``nightly.night_of``), so that the
trigger firing twice in one night (02:00 on the last Sunday of October exists twice in
Europe/Rome, and APScheduler fires at both) runs it once; the second firing logs that the
night already ran.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

from apscheduler.executors.pool import ThreadPoolExecutor
from apscheduler.schedulers.blocking import BlockingScheduler
from apscheduler.triggers.cron import CronTrigger
from apscheduler.triggers.interval import IntervalTrigger

from wdn_control.errors import WdnError
from wdn_control.model.site import Site
from wdn_control.ops.nightly import NightOutcome, night_of, run_night, settings
from wdn_control.ops.window import seconds_left, window_close

log = logging.getLogger("wdn_control.ops.service")

SAY_WAIT_S = 2.0  # a signal's log line: how long its handler waits for it to be written


_OURS = "_wdn_control_handler"


def setup_logging(logfile: Path, console: bool = True) -> list[logging.Handler]:
    """The log file and (``console``) the console, timestamped, for this package and for
    APScheduler (whose warnings -- a run skipped, a run missed -- would otherwise reach
    the console bare and never the file). Calling it again replaces the handlers it
    added. ``nightly --once`` logs to the file alone: its console has the progress bar."""
    logfile.parent.mkdir(parents=True, exist_ok=True)
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    handlers: list[logging.Handler] = [logging.FileHandler(logfile)]
    if console:
        handlers.append(logging.StreamHandler())
    for h in handlers:
        h.setFormatter(fmt)
        setattr(h, _OURS, True)
    for name, level in (("wdn_control", logging.INFO), ("apscheduler", logging.WARNING)):
        lg = logging.getLogger(name)
        for old in [h for h in lg.handlers if getattr(h, _OURS, False)]:
            lg.removeHandler(old)
            old.close()
        lg.setLevel(level)
        for h in handlers:
            lg.addHandler(h)
    return handlers


class Stopper:
    """The handler of SIGTERM and SIGINT: the first sets ``stop`` and calls ``first`` (the
    scheduler's shutdown), a second calls ``second`` (stop at once).

    A Python signal handler runs between two bytecodes of the main thread, in the middle
    of the one before it too: a second signal that arrives while the first is still being
    handled runs nested in it. ``stop`` is therefore set before anything else, so that
    the nested one is a second signal, and ``first`` runs once.

    The handler writes no log line itself: the main thread may be inside a handler's write
    to the console or the log file, and a write from the signal handler would fail there
    ("reentrant call inside BufferedWriter", with a traceback). Its lines are put on a
    queue (``SimpleQueue.put`` may be called from a signal handler) and written by a
    thread of its own; the handler waits for them at most :data:`SAY_WAIT_S`, so that they
    come before what the signal does, and the main thread can finish its write.
    """

    def __init__(self, stop: threading.Event, second: Callable[[], None],
                 first: Callable[[], object] | None = None) -> None:
        self.stop, self.second, self.first = stop, second, first
        self._first_done = False
        self._lines: queue.SimpleQueue = queue.SimpleQueue()
        threading.Thread(target=self._write, daemon=True, name="wdn-signal-log").start()

    def _write(self) -> None:
        while True:
            level, msg, args, done = self._lines.get()
            try:
                log.log(level, msg, *args)
            finally:
                done.set()

    def _say(self, level: int, msg: str, *args: object) -> None:
        done = threading.Event()
        self._lines.put((level, msg, args, done))
        done.wait(SAY_WAIT_S)

    def __call__(self, signum: int, frame: object) -> None:
        name = signal.Signals(signum).name
        if self.stop.is_set():
            self._say(logging.WARNING, "second signal (%s): stopping at once; the night resumes "
                      "from its stored evaluations", name)
            self.second()
            return
        self.stop.set()
        self._say(logging.INFO, "signal %s: stopping after the batch in flight (again to stop at "
                  "once)", name)
        if self.first is not None and not self._first_done:
            self._first_done = True
            self.first()


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """SIGTERM and SIGINT as an operator expects, in ``nightly --once`` as in ``serve``:
    the first stops the night after the batch in flight (the event is set; the night stays
    resumable), a second stops it at once (KeyboardInterrupt: the batches committed so far
    are kept). The previous handlers come back on exit."""
    stop = threading.Event()

    def second() -> None:
        raise KeyboardInterrupt

    on_signal = Stopper(stop, second)
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def night_job(site: Site, stop: threading.Event, nights: dict[str, int],
              clock: Callable[[], datetime] | None = None, who: str = "",
              run: Callable[..., NightOutcome] = run_night) -> Callable[[], None]:
    """The scheduler's job: tonight's night (keyed by ``clock``'s date in the site's time
    zone), its outcome logged (prefixed ``who``: a fleet names the site); ``nights['ok']``
    counts the nights run; ``run`` is the night (a fleet's runs it on its executor). No night
    starts outside the site's window. A night that fails, for any reason, is logged and the
    service goes on: in a fleet, one site's failure is no other site's."""
    n = settings(site)

    def night() -> None:
        now = (clock() if clock is not None else datetime.now(ZoneInfo(n.timezone))).astimezone(
            ZoneInfo(n.timezone))
        if n.window is not None and seconds_left(n, now) is None:
            log.warning("%snight not started: it is %s (%s), outside its window %s", who,
                        now.strftime("%H:%M"), n.timezone, n.window.text())
            return
        try:
            out = run(site, stop=stop, today=night_of(n.timezone, clock), clock=clock)
            if out.stopped == "already ran":
                return
            nights["ok"] += 1
            log.info("%snight done: %s; report %s", who, out.gate.reason, out.report)
        except KeyboardInterrupt:
            log.info("%snight stopped by a signal; its evaluations are stored and it will resume", who)
        except WdnError as exc:
            log.error("%snight failed: %s", who, exc)
        except Exception:  # a crash of one night ends that night only
            log.exception("%snight crashed", who)

    return night


def serve(site: Site, every_s: float | None = None) -> int:
    """Run the scheduler until SIGTERM/SIGINT. Returns the number of nights run.

    Parameters
    ----------
    site : the site (needs ``[nightly]``).
    every_s : instead of the cron schedule, run every this many seconds (commissioning
        and tests: a one-second trigger shows the service working end to end).
    """
    n = settings(site)
    setup_logging(n.log)
    log.info("serving site %s: %s (%s)%s", site.cfg.name,
             f"every {every_s:g} s" if every_s else n.schedule, n.timezone,
             f", window {n.window.text()}" if n.window else "")
    if n.window is not None and not every_s:  # as a fleet's estimate says it
        fires = CronTrigger.from_crontab(n.schedule, timezone=n.timezone).get_next_fire_time(
            None, datetime.now(ZoneInfo(n.timezone)))
        if fires is not None and window_close(n.window, fires) is None:
            log.warning("site %s: scheduled (%s) outside its window %s: the service will not "
                        "start its nights; move the schedule into the window", site.cfg.name,
                        n.schedule, n.window.text())
    return run_scheduler([site], every_s, n.timezone)


def run_scheduler(sites: list[Site], every_s: float | None, tz: str, fleet: bool = False,
                  at_once: int = 1, night: Callable[..., NightOutcome] = run_night,
                  daily: Callable[[], None] | None = None) -> int:
    """The scheduler over ``sites`` (one job each, its own trigger and time zone), ``at_once``
    nights at a time; ``daily`` runs every 24 h from the start (a fleet's estimate)."""
    stop = threading.Event()
    nights = {"ok": 0}
    # a fleet's nights share the workers (one at a time by default): never oversubscribe them
    # the daily estimate has a thread of its own: it never waits for a night to end
    sched = BlockingScheduler(timezone=tz, executors={"default": ThreadPoolExecutor(at_once),
                                                      "side": ThreadPoolExecutor(1)})
    for site in sites:
        n = settings(site)
        job = night_job(site, stop, nights, who=f"site {site.cfg.name}: " if fleet else "", run=night)
        trigger = (IntervalTrigger(seconds=every_s, timezone=n.timezone) if every_s
                   else CronTrigger.from_crontab(n.schedule, timezone=n.timezone))
        sched.add_job(job, trigger, id=f"nightly-{site.cfg.name}", coalesce=True, max_instances=1,
                      misfire_grace_time=n.misfire_grace_s, replace_existing=True)

    if daily is not None:
        sched.add_job(daily, IntervalTrigger(hours=24), id="daily", coalesce=True, max_instances=1,
                      executor="side", misfire_grace_time=None)

    def at_once() -> None:  # the night's thread cannot be interrupted otherwise; a kill is safe
        # every handler has flushed its lines (StreamHandler flushes each); closing them here,
        # inside a signal handler, could interrupt a write of the main thread's
        os._exit(130)

    def shut() -> None:
        if sched.running:
            sched.shutdown(wait=False)

    on_signal = Stopper(stop, at_once, first=shut)
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    now = datetime.now(ZoneInfo("UTC"))
    for job in sched.get_jobs():
        if job.id.startswith("nightly-"):
            nxt = job.trigger.get_next_fire_time(None, now)
            log.info("%snext night: %s", f"site {job.id[len('nightly-'):]}: " if fleet else "",
                     nxt.isoformat(timespec="minutes") if nxt else "none")
    sched.start()
    # the scheduler's worker thread may still be finishing a night: let it checkpoint
    for t in threading.enumerate():
        if t is not threading.current_thread() and not t.daemon:
            t.join(timeout=300)
    log.info("stopped after %d night(s)", nights["ok"])
    return nights["ok"]
