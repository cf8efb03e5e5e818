"""A fleet: a folder of site TOMLs, each with its own ``[nightly]``, run as one.

Each site keeps its own store, lock, outbox and log; the fleet adds one log,
``fleet.log`` in the folder, that says which site ran, when, how long and how its night
ended. A site's failure (a config edited into an error, an INP deleted, a store that
will not open, a network EPANET cannot run) is that site's line, with its reason, and the
next site runs: nothing one site does reaches another's files.

``fit`` answers before the night whether the fleet fits: each site's night on one
timeline, from when it opens (or the night before it ends) for its evaluations
(:func:`~wdn_control.ops.nightly.evaluations_total`) at its last night's pace, against
its close (its deadline or its window's); what would be cut is named. The service logs
it when it starts and ``nightly --fleet --once`` prints it first.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace
from datetime import datetime, timedelta, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

from wdn_control.errors import InputError, WdnError
from wdn_control.fileio import path_problem
from wdn_control.model.config import ExecutionSettings
from wdn_control.model.config.fleet import FLEET_FILE, FleetSettings, load_fleet
from wdn_control.model.site import Site, load_site
from wdn_control.ops.custody import reader_store
from wdn_control.ops.execution import ClusterLost, shared_dask
from wdn_control.ops.nightly import NightOutcome, evaluations_total, history, run_night, settings
from wdn_control.ops.service import run_scheduler, setup_logging
from wdn_control.ops.store import Deployment, RunRow
from wdn_control.ops.window import window_close

log = logging.getLogger("wdn_control.ops.fleet")
FLEET_LOG = "fleet.log"


def fleet_configs(folder: str | Path) -> tuple[Path, ...]:
    """The site TOMLs of a fleet folder (``*.toml``, sorted by name).

    Raises
    ------
    InputError
        the folder is missing or holds no site TOML.
    """
    folder = Path(folder)
    if not folder.is_dir():
        why = path_problem(folder) or "is not a folder"
        raise InputError(f"{folder}: --fleet: expected a folder of site TOML files (it {why})"
                         if why != "not found" else
                         f"{folder}: --fleet: expected a folder of site TOML files (not found)")
    found = tuple(sorted(p for p in folder.glob("*.toml") if p.is_file() and p.name != FLEET_FILE))
    if not found:
        raise InputError(f"{folder}: --fleet: no site TOML (*.toml) in the folder")
    return found


@dataclass(frozen=True)
class SiteNight:
    """One site's night in a fleet's: its outcome, or why it did not run."""

    config: Path
    site: str  # the site's name, or the file's stem where its config did not load
    outcome: NightOutcome | None
    error: str  # "" when the night ran
    started: str  # ISO time (UTC)
    wall_s: float

    @property
    def ran(self) -> bool:
        return self.outcome is not None

    def line(self) -> str:
        """The fleet log's line for this site."""
        if self.outcome is None:
            return f"site {self.site} ({self.config.name}): failed after {self.wall_s:.1f} s: {self.error}"
        o = self.outcome
        what = ("deployed" if o.deployed else "held") if o.stopped != "already ran" else "already ran"
        return (f"site {self.site} ({self.config.name}): run {o.run_id} {what} after {self.wall_s:.1f} s: "
                f"{o.gate.reason}")


def _now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _fleet_log(folder: Path) -> logging.Handler:
    h = logging.FileHandler(folder / FLEET_LOG, encoding="utf-8")
    h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    return h


def fleet_clashes(sites: Sequence[Site]) -> dict[Path, str]:
    """Why a site of a fleet is not run, by its config, where it shares its ``[site]
    name`` or one of its ``[nightly]`` paths (store, outbox, workdir, log) with a site
    before it in the folder: two sites writing one outbox would publish one's rules as
    the other's ``latest``, and a service keys each site's night by its name. The first
    in file order runs."""
    seen: dict[object, tuple[str, Path]] = {}
    out: dict[Path, str] = {}
    for site in sites:
        n = settings(site)
        mine = [("[site] name", site.cfg.name)] + [
            (f"[nightly] {k}", Path(getattr(n, k)).resolve()) for k in ("store", "outbox", "workdir", "log")]
        for key, value in mine:
            if (key, value) in seen:
                other = seen[(key, value)][1]
                out[Path(site.cfg.path).resolve()] = (f"{site.cfg.path}: {key} {str(value)!r} is also {other.name}'s; "
                                      "expected each site of a fleet its own name, store, outbox, "
                                      "workdir and log (init writes them relative to the site's file: "
                                      "give each site its own folder)")
                break
        else:
            for key, value in mine:
                seen[(key, value)] = (site.cfg.name, site.cfg.path)
    return out


def fleet_night(folder: str | Path, today: str | None = None,
                on_site: Callable[[SiteNight], None] | None = None,
                night: Callable[..., NightOutcome] = run_night,
                on_fit: Callable[[Fit], None] | None = None) -> tuple[SiteNight, ...]:
    """Every site's night of a fleet folder: one after the other, or ``fleet.toml``'s
    ``nights_at_once`` at a time on its shared executor.

    Parameters
    ----------
    folder : the fleet's folder of site TOMLs (and its optional ``fleet.toml``).
    today : the night's date (ISO) for every site; default: each site's own today.
    on_site : called with each site's night as it ends.
    night : the night's job (:func:`~wdn_control.ops.nightly.run_night`).
    on_fit : called with the estimate of the nights run now (:func:`fleet_fit`) before
        they start; it is also logged.
    """
    folder = Path(folder)
    configs = fleet_configs(folder)
    fs = load_fleet(folder / FLEET_FILE)
    handler = _fleet_log(folder)
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    out: list[SiteNight] = []
    try:
        loaded = []  # for the estimate only: each night loads its site again when it starts,
        for cfg in configs:  # so that an edit made while earlier sites ran is the one it runs
            try:
                site = load_site(cfg)
                settings(site)
            except WdnError:  # said as that site's night fails below
                continue
            loaded.append(site)
        clashes = fleet_clashes(loaded)
        loaded = [s for s in loaded if Path(s.cfg.path).resolve() not in clashes]
        f = fleet_fit(loaded, datetime.now(timezone.utc), scheduled=False)
        say_fit(f)
        if on_fit is not None:
            on_fit(f)
        with _shared_executor(fs) as execution:
            log.info("fleet night: %d site(s) in %s, %d at once%s", len(configs), folder,
                     fs.nights_at_once, f", on {execution.executor}"
                     + (f" {execution.scheduler}" if execution.scheduler else "") if execution else "")
            fleet_ex = FleetExecutor(execution)
            def one(cfg: Path) -> SiteNight:
                if (why := clashes.get(cfg.resolve())) is not None:  # not run: said as its failure
                    return SiteNight(cfg, cfg.stem, None, why, _now(), 0.0)
                return _site_night(cfg, today, night, fleet_ex, fs.nights_at_once == 1)

            if fs.nights_at_once == 1:
                for cfg in configs:
                    out.append(_said(one(cfg), on_site))
            else:
                with ThreadPoolExecutor(fs.nights_at_once, thread_name_prefix="night") as pool:
                    for sn in pool.map(one, configs):  # in file order, as each ends
                        out.append(_said(sn, on_site))
        log.info("fleet night done: %d ran, %d failed", sum(s.ran for s in out),
                 sum(not s.ran for s in out))
    finally:
        log.removeHandler(handler)
        handler.close()
    return tuple(out)


def _said(sn: SiteNight, on_site: Callable[[SiteNight], None] | None) -> SiteNight:
    (log.info if sn.ran else log.error)("%s", sn.line())
    if on_site is not None:
        on_site(sn)
    return sn


def _site_night(cfg: Path, today: str | None, night: Callable[..., NightOutcome],
                execution: FleetExecutor, own_log: bool) -> SiteNight:
    """One site's night, whatever happens to it (its failure is its result)."""
    started, t0 = _now(), time.perf_counter()
    name, outcome, error = cfg.stem, None, ""
    try:
        site = load_site(cfg)
        name = site.cfg.name
        if own_log:  # the site's own log, as --once writes it (one night at a time only)
            setup_logging(settings(site).log, console=False)
        else:
            settings(site)
        outcome = execution.run(site, night, today=today)
    except WdnError as exc:
        error = str(exc)
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # a crash of one site's night is that site's: the fleet goes on
        error = f"{type(exc).__name__}: {exc}"
        log.exception("site %s (%s) crashed", name, cfg.name)
    return SiteNight(cfg, name, outcome, error, started, round(time.perf_counter() - t0, 3))


class FleetExecutor:
    """The fleet's executor for its nights (``fleet.toml``'s ``[execution]``; None: each
    site's own). When its Dask cluster is lost (the scheduler killed, unreachable, or left
    with no worker), the nights from then on run on local worker processes, and the night
    it was lost in resumes there from its stored evaluations: one cluster's loss holds no
    site's night."""

    def __init__(self, settings: ExecutionSettings | None) -> None:
        self.settings = settings
        self._lock = threading.Lock()

    def site(self, site: Site) -> Site:
        """The site on the fleet's executor now."""
        ex = self.settings
        return site if ex is None else replace(site, cfg=replace(site.cfg, execution=ex))

    def run(self, site: Site, night: Callable[..., NightOutcome], **kw: object) -> NightOutcome:
        """``night(site, **kw)`` on the fleet's executor, once more on local processes if
        the cluster is lost under it."""
        ex = self.settings
        try:
            return night(self.site(site), **kw)
        except ClusterLost as exc:
            if not self._fall_back(ex, exc.what):
                raise
            log.warning("site %s: its night resumes on local worker processes", site.cfg.name)
            return night(self.site(site), **kw)

    def _fall_back(self, lost: ExecutionSettings | None, why: str) -> bool:
        with self._lock:
            if self.settings is not lost:  # another night already fell back
                return self.settings is not None and self.settings.executor != "dask"
            if lost is None or lost.executor != "dask":
                return False
            self.settings = on_this_machine(lost)
            log.warning("the fleet's Dask cluster is lost (%s): the nights from now on run on %d "
                        "local worker process(es)", why, self.settings.n_workers())
            return True


def on_this_machine(ex: ExecutionSettings) -> ExecutionSettings:
    """A lost cluster's settings as local worker processes (its workers, batch, timeout)."""
    return ExecutionSettings("processes", ex.workers, None, ex.batch, ex.evaluation_timeout_s)


@contextmanager
def _shared_executor(fs: FleetSettings) -> Iterator[ExecutionSettings | None]:
    """The fleet's executor for the night: its ``[execution]``, with a local Dask cluster
    started for the night where it asks for Dask and names no scheduler (every site's
    night then submits to that one cluster); a named scheduler that cannot be reached
    gives local worker processes (:func:`on_this_machine`), said in the log."""
    ex = fs.execution
    if ex is None or ex.executor != "dask":
        yield ex
        return
    if ex.scheduler:
        with ExitStack() as stack:
            try:
                stack.enter_context(shared_dask(ex.scheduler))
            except ClusterLost as exc:  # tonight's nights still run: here
                local = on_this_machine(ex)
                log.warning("the fleet's Dask cluster cannot be reached (%s): the nights run on %d "
                            "local worker process(es)", exc.what, local.n_workers())
                yield local
                return
            yield ex
        return
    from distributed import LocalCluster

    with LocalCluster(n_workers=ex.n_workers(), threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        log.info("a local Dask cluster of %d worker(s) for the fleet: %s", ex.n_workers(),
                 cluster.scheduler_address)
        with shared_dask(cluster.scheduler_address):
            yield replace(ex, scheduler=cluster.scheduler_address)


@dataclass(frozen=True)
class SiteRuns:
    """One site's record for ``runs --fleet``: its last night and the rules in force."""

    config: Path
    site: str
    last: RunRow | None
    current: Deployment | None
    error: str = ""
    currency: str = ""


def fleet_runs(folder: str | Path) -> tuple[SiteRuns, ...]:
    """Every site's last night and deployment (the stores alone: a broken INP is no error)."""
    out = []
    for cfg in fleet_configs(folder):
        try:
            site = load_site(cfg, network=False)
            rows, deps, _ = history(site)
        except WdnError as exc:
            out.append(SiteRuns(cfg, cfg.stem, None, None, str(exc)))
            continue
        out.append(SiteRuns(cfg, site.cfg.name, rows[-1] if rows else None, deps[-1] if deps else None,
                            currency=site.cfg.currency))
    return tuple(out)


@dataclass(frozen=True)
class Planned:
    """One site's night as the estimate sees it.

    Parameters
    ----------
    site : the site's name.
    evaluations : at most, tonight (:func:`~wdn_control.ops.nightly.evaluations_total`).
    pace_s : seconds per evaluation, as its last night ran (None: no night measured yet).
    opens : when its night is scheduled (aware).
    closes : when it must end: its deadline or its window's close, whichever first
        (None: scheduled outside its window, so the service will not start it).
    """

    site: str
    evaluations: int
    pace_s: float | None
    opens: datetime
    closes: datetime | None


@dataclass(frozen=True)
class SiteFit:
    """One site's night on the fleet's timeline (one night at a time, in start order)."""

    site: str
    status: str  # "fits", "cut", "not started", "outside its window", "not estimated"
    begins: datetime | None
    ends: datetime | None
    evaluations: int
    done: int  # evaluations it makes before it must end

    def line(self) -> str:
        if self.status in ("outside its window", "not estimated"):
            why = ("scheduled outside its window: the service will not start it"
                   if self.status == "outside its window" else
                   "no night measured yet (its first night measures its pace)")
            return f"site {self.site}: {why}"
        b, e = self.begins.strftime("%H:%M %Z"), self.ends.strftime("%H:%M %Z")
        if self.status == "fits":
            return f"site {self.site}: fits ({self.evaluations} evaluations, {b} to {e})"
        if self.status == "not started":
            return f"site {self.site}: cut: the nights before it run past its close ({e})"
        return (f"site {self.site}: cut at its close ({e}) after about {self.done} of "
                f"{self.evaluations} evaluations (from {b})")


@dataclass(frozen=True)
class Fit:
    """Whether a fleet's night fits: each site's night on one timeline."""

    sites: tuple[SiteFit, ...]

    @property
    def cut(self) -> tuple[str, ...]:
        """The sites whose night would end before its evaluations are done, or not start."""
        return tuple(s.site for s in self.sites if s.status in ("cut", "not started", "outside its window"))

    @property
    def fits(self) -> bool:
        return not self.cut

    def summary(self) -> str:
        if self.fits:
            known = sum(s.status == "fits" for s in self.sites)
            if not known:
                return "the fleet's night is not estimated: no site has a measured night yet"
            return (f"the fleet's night fits: {known} of {len(self.sites)} site(s) estimated, "
                    "every one within its window")
        return f"the fleet's night does not fit: {len(self.cut)} site(s) cut ({', '.join(self.cut)})"


def fit(planned: Sequence[Planned]) -> Fit:
    """The fleet's night estimated before it runs: the nights one after another in the order
    they open, each from when it opens or the one before it ends, lasting its evaluations x
    its pace, and cut at its close. A pure function of its records.

    The pace is per evaluation as the site's last night ran on the fleet's workers (its
    optimizer's time included); nights at once share those workers, so running two at
    once shortens no fleet's night: the estimate is the same.
    """
    out: list[SiteFit] = []
    free: datetime | None = None
    for p in sorted(planned, key=lambda p: p.opens):
        if p.closes is None:
            out.append(SiteFit(p.site, "outside its window", None, None, p.evaluations, 0))
            continue
        if p.pace_s is None:
            out.append(SiteFit(p.site, "not estimated", None, None, p.evaluations, 0))
            continue
        begins = p.opens if free is None or free <= p.opens else free
        if begins >= p.closes:
            out.append(SiteFit(p.site, "not started", begins, p.closes, p.evaluations, 0))
            continue
        need = timedelta(seconds=p.evaluations * p.pace_s)
        if begins + need <= p.closes:
            ends, status, done = begins + need, "fits", p.evaluations
        else:
            ends, status = p.closes, "cut"
            done = int((p.closes - begins).total_seconds() // p.pace_s) if p.pace_s > 0 else p.evaluations
        free = ends
        out.append(SiteFit(p.site, status, begins, ends, p.evaluations, done))
    return Fit(tuple(out))


def pace_s(site: Site) -> float | None:
    """Seconds per evaluation of the site's last finished night (its wall time over its
    evaluations; the store's times are whole seconds, a night within one counts one), from
    its store read-only; None without one."""
    n = settings(site)
    if not n.store.is_file():
        return None
    try:
        with reader_store(n.store, site.cfg.name, n.outbox) as st:
            for row in reversed(st.runs(site.cfg.name)):
                if row.finished_at and row.status != "running":
                    k = len(st.evaluations(row.id))
                    # the store keeps whole seconds: a night within one counts one
                    took = max(1.0, (_parse(row.finished_at) - _parse(row.started_at)).total_seconds())
                    if k:
                        return took / k
    except (WdnError, ValueError):  # a store that cannot be read: not measured
        return None
    return None


def _parse(t: str) -> datetime:
    d = datetime.fromisoformat(t.replace("Z", "+00:00"))
    return d if d.tzinfo else d.replace(tzinfo=timezone.utc)


def planned(site: Site, opens: datetime, pace: float | None, scheduled: bool = True) -> Planned:
    """The site's night opening at ``opens`` (aware), as :func:`fit` takes it; a night
    started by hand (not ``scheduled``) outside its window has its deadline alone."""
    n = settings(site)
    local = opens.astimezone(ZoneInfo(n.timezone))
    closes: datetime | None = local + timedelta(minutes=n.deadline_minutes)
    if n.window is not None:
        c = window_close(n.window, local)
        if c is not None:
            closes = min(c, closes)
        elif scheduled:
            closes = None
    return Planned(site.cfg.name, evaluations_total(site), pace, local, closes)


def next_opens(site: Site, after: datetime) -> datetime:
    """When the site's schedule next fires after ``after`` (aware)."""
    from apscheduler.triggers.cron import CronTrigger

    n = settings(site)
    trig = CronTrigger.from_crontab(n.schedule, timezone=n.timezone)
    return trig.get_next_fire_time(None, after)


def fleet_fit(sites: Sequence[Site], now: datetime, scheduled: bool) -> Fit:
    """The estimate for tonight: each site opening at its next scheduled time after
    ``now`` (``scheduled``) or now (a night run by hand), at its last night's pace (a site
    not measured yet takes the median of the others')."""
    paces = {s.cfg.name: pace_s(s) for s in sites}
    known = sorted(v for v in paces.values() if v is not None)
    median = known[len(known) // 2] if known else None
    return fit([planned(s, next_opens(s, now) if scheduled else now,
                        paces[s.cfg.name] if paces[s.cfg.name] is not None else median, scheduled)
                for s in sites])


def serve_fleet(folder: str | Path, every_s: float | None = None) -> int:
    """Every site of a fleet folder on its own schedule and time zone, in one service
    (``fleet.log`` in the folder), until SIGTERM/SIGINT, on the fleet's executor
    (``fleet.toml``); ``nights_at_once`` nights run at a time, a night whose hour came
    while others ran starts when one ends (within its ``misfire_grace_s``), and none starts
    outside its window. The estimate of the next nights (:func:`fleet_fit`) is logged at
    the start and every 24 h after. A site
    whose config does not load is logged, not served; the others are. Returns the number of
    nights run."""
    folder = Path(folder)
    configs = fleet_configs(folder)
    fs = load_fleet(folder / FLEET_FILE)
    setup_logging(folder / FLEET_LOG)
    sites = []
    for cfg in configs:
        try:
            site = load_site(cfg)
            n = settings(site)
        except WdnError as exc:
            log.error("site %s not served: %s", cfg.name, exc)
            continue
        if (why := fleet_clashes([*sites, site]).get(Path(site.cfg.path).resolve())) is not None:
            log.error("site %s not served: %s", cfg.name, why)
            continue
        sites.append(site)
        log.info("serving site %s (%s): %s (%s)%s", site.cfg.name, cfg.name,
                 f"every {every_s:g} s" if every_s else n.schedule, n.timezone,
                 f", window {n.window.text()}" if n.window else "")
    if not sites:
        raise WdnError(f"{folder}: no site of the fleet can be served (see {FLEET_LOG})")
    def estimate() -> None:
        try:
            say_fit(fleet_fit(sites, datetime.now(timezone.utc), scheduled=True))
        except WdnError as exc:  # a store gone since: said, the service goes on
            log.warning("estimate: not made: %s", exc)

    if not every_s:
        estimate()
    with _shared_executor(fs) as execution:
        fleet_ex = FleetExecutor(execution)
        return run_scheduler(sites, every_s, "UTC", fleet=True, at_once=fs.nights_at_once,
                             night=lambda site, **kw: fleet_ex.run(site, run_night, **kw),
                             daily=None if every_s else estimate)


def say_fit(f: Fit) -> None:
    """The estimate, in the fleet's log: a line per site, then the verdict."""
    for sf in f.sites:
        (log.info if sf.status in ("fits", "not estimated") else log.warning)("estimate: %s", sf.line())
    (log.info if f.fits else log.warning)("estimate: %s", f.summary())


__all__ = ["FLEET_LOG", "Fit", "Planned", "SiteFit", "SiteNight", "SiteRuns", "fit", "fleet_configs",
           "fleet_fit", "fleet_night", "fleet_runs", "next_opens", "pace_s", "planned", "serve_fleet"]
