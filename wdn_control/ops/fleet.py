"""A fleet: a folder of site TOMLs, each with its own ``[nightly]``, run as one.

Each site keeps its own store, lock, outbox and log; the fleet adds one log,
``fleet.log`` in the folder, that says which site ran, when, how long and how its night
ended. A site's failure (a config edited into an error, an INP deleted, a store that
will not open, a network EPANET cannot run) is that site's line, with its reason, and the
next site runs: nothing one site does reaches another's files.

``fit`` answers before the night whether the fleet fits its window: each site's
evaluations (:func:`~wdn_control.ops.nightly.evaluations_total`) times the seconds an
evaluation takes, over the workers, against the window; what does not fit is named.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

from wdn_control.errors import InputError, WdnError
from wdn_control.fileio import path_problem
from wdn_control.model.config import ExecutionSettings
from wdn_control.model.config.fleet import FLEET_FILE, FleetSettings, load_fleet
from wdn_control.model.site import Site, load_site
from wdn_control.ops.execution import shared_dask
from wdn_control.ops.nightly import NightOutcome, evaluations_total, history, run_night, settings
from wdn_control.ops.service import run_scheduler, setup_logging
from wdn_control.ops.store import Deployment, RunRow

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


def fleet_night(folder: str | Path, today: str | None = None,
                on_site: Callable[[SiteNight], None] | None = None,
                night: Callable[..., NightOutcome] = run_night) -> tuple[SiteNight, ...]:
    """Every site's night of a fleet folder: one after the other, or ``fleet.toml``'s
    ``nights_at_once`` at a time on its shared executor.

    Parameters
    ----------
    folder : the fleet's folder of site TOMLs (and its optional ``fleet.toml``).
    today : the night's date (ISO) for every site; default: each site's own today.
    on_site : called with each site's night as it ends.
    night : the night's job (:func:`~wdn_control.ops.nightly.run_night`).
    """
    folder = Path(folder)
    configs = fleet_configs(folder)
    fs = load_fleet(folder / FLEET_FILE)
    handler = _fleet_log(folder)
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    out: list[SiteNight] = []
    try:
        with _shared_executor(fs) as execution:
            log.info("fleet night: %d site(s) in %s, %d at once%s", len(configs), folder,
                     fs.nights_at_once, f", on {execution.executor}"
                     + (f" {execution.scheduler}" if execution.scheduler else "") if execution else "")
            one = (lambda cfg: _site_night(cfg, today, night, execution, fs.nights_at_once == 1))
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
                execution: ExecutionSettings | None, own_log: bool) -> SiteNight:
    """One site's night, whatever happens to it (its failure is its result)."""
    started, t0 = _now(), time.perf_counter()
    name, outcome, error = cfg.stem, None, ""
    try:
        site = load_site(cfg)
        name = site.cfg.name
        if execution is not None:
            site = replace(site, cfg=replace(site.cfg, execution=execution))
        if own_log:  # the site's own log, as --once writes it (one night at a time only)
            setup_logging(settings(site).log, console=False)
        else:
            settings(site)
        outcome = night(site, today=today)
    except WdnError as exc:
        error = str(exc)
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # a crash of one site's night is that site's: the fleet goes on
        error = f"{type(exc).__name__}: {exc}"
        log.exception("site %s (%s) crashed", name, cfg.name)
    return SiteNight(cfg, name, outcome, error, started, round(time.perf_counter() - t0, 3))


@contextmanager
def _shared_executor(fs: FleetSettings) -> Iterator[ExecutionSettings | None]:
    """The fleet's executor for the night: its ``[execution]``, with a local Dask cluster
    started for the night where it asks for Dask and names no scheduler (every site's
    night then submits to that one cluster)."""
    ex = fs.execution
    if ex is None or ex.executor != "dask":
        yield ex
        return
    if ex.scheduler:
        with shared_dask(ex.scheduler):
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
class Fit:
    """Whether a fleet's night fits its window."""

    evaluations: dict[str, int]  # per site, at most
    seconds: float  # the fleet's night on ``workers`` workers
    window_s: float
    workers: int
    cut: tuple[str, ...]  # the sites (in file order) that would not start within the window

    @property
    def fits(self) -> bool:
        return not self.cut


def fit(sites: Sequence[Site], seconds_per_evaluation: float, workers: int, window_s: float) -> Fit:
    """The fleet's night estimated: each site's evaluations at most x the seconds one
    takes, over the workers, summed in file order; the sites past the window are cut.

    Parameters
    ----------
    seconds_per_evaluation : measured on this machine (s).
    workers : evaluations running at once.
    window_s : the night's window (s).
    """
    if workers < 1 or seconds_per_evaluation < 0 or window_s <= 0:
        raise ValueError("expected workers >= 1, seconds >= 0 and a window > 0")
    evals = {s.cfg.name: evaluations_total(s) for s in sites}
    t, cut = 0.0, []
    for name, n in evals.items():
        t += n * seconds_per_evaluation / workers
        if t > window_s:
            cut.append(name)
    return Fit(evals, t, window_s, workers, tuple(cut))


def serve_fleet(folder: str | Path, every_s: float | None = None) -> int:
    """Every site of a fleet folder on its own schedule and time zone, in one service
    (``fleet.log`` in the folder), until SIGTERM/SIGINT; nights run one at a time, a
    night whose hour came while another ran starts when it ends (within its
    ``misfire_grace_minutes``). A site whose config does not load is logged, not served;
    the others are. Returns the number of nights run."""
    configs = fleet_configs(folder)
    setup_logging(Path(folder) / FLEET_LOG)
    sites = []
    for cfg in configs:
        try:
            site = load_site(cfg)
            n = settings(site)
        except WdnError as exc:
            log.error("site %s not served: %s", cfg.name, exc)
            continue
        sites.append(site)
        log.info("serving site %s (%s): %s (%s)", site.cfg.name, cfg.name,
                 f"every {every_s:g} s" if every_s else n.schedule, n.timezone)
    if not sites:
        raise WdnError(f"{folder}: no site of the fleet can be served (see {FLEET_LOG})")
    return run_scheduler(sites, every_s, "UTC", fleet=True)


__all__ = ["FLEET_LOG", "Fit", "SiteNight", "SiteRuns", "fit", "fleet_configs", "fleet_night", "fleet_runs", "serve_fleet"]
