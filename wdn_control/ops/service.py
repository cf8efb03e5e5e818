"""``wdn-control serve``: the nightly job on an APScheduler ``BlockingScheduler``.

A ``CronTrigger`` from the site's ``schedule`` and ``timezone``, a fixed job id,
``coalesce`` (missed nights run once), ``max_instances = 1``, a misfire grace time.
SIGTERM and SIGINT stop the scheduler; a night in progress stops after the evaluation in
flight and stays resumable in the store (the next night, or ``nightly --once``, resumes
it). Logs go to the site's log file and to the console.
"""

from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path

from apscheduler.schedulers.blocking import BlockingScheduler
from apscheduler.triggers.cron import CronTrigger
from apscheduler.triggers.interval import IntervalTrigger

from wdn_control.errors import WdnError
from wdn_control.model.site import Site
from wdn_control.ops.nightly import run_night, settings

log = logging.getLogger("wdn_control.ops.service")


def setup_logging(logfile: Path) -> None:
    logfile.parent.mkdir(parents=True, exist_ok=True)
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    root = logging.getLogger("wdn_control")
    root.setLevel(logging.INFO)
    for h in (logging.FileHandler(logfile), logging.StreamHandler()):
        h.setFormatter(fmt)
        root.addHandler(h)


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
    stop = threading.Event()
    nights = {"ok": 0}
    sched = BlockingScheduler(timezone=n.timezone)

    def night() -> None:
        try:
            out = run_night(site, stop=stop)
            nights["ok"] += 1
            log.info("night done: %s; report %s", out.gate.reason, out.report)
        except KeyboardInterrupt:
            log.info("night stopped by a signal; its evaluations are stored and it will resume")
        except WdnError as exc:
            log.error("night failed: %s", exc)

    trigger = (IntervalTrigger(seconds=every_s, timezone=n.timezone) if every_s
               else CronTrigger.from_crontab(n.schedule, timezone=n.timezone))
    sched.add_job(night, trigger, id=f"nightly-{site.cfg.name}", coalesce=True, max_instances=1,
                  misfire_grace_time=n.misfire_grace_s, replace_existing=True)

    def on_signal(signum: int, frame: object) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()
        sched.shutdown(wait=False)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    log.info("serving site %s: %s (%s)", site.cfg.name,
             f"every {every_s:g} s" if every_s else n.schedule, n.timezone)
    sched.start()
    # the scheduler's worker thread may still be finishing a night: let it checkpoint
    for t in threading.enumerate():
        if t is not threading.current_thread() and not t.daemon:
            t.join(timeout=300)
    log.info("stopped after %d night(s)", nights["ok"])
    return nights["ok"]
