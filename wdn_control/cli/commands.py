"""Command line: parse, call a library function, render. No logic lives here.

Every command runs inside :func:`_guarded`, the one error handler: a
:class:`~wdn_control.errors.WdnError` is printed as plain text (nothing from a file or an
id is read as markup) with exit code 2, an interrupt exits 130.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer

from wdn_control import __version__
from wdn_control.cli.console import PlainConsole
from wdn_control.errors import WdnError
from wdn_control.fileio import json_text
from wdn_control.model.config import ACQUISITIONS, MODES, PRESSURE_UNITS

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Learn pump ON/OFF pressure thresholds on a network's EPANET model.")
out = PlainConsole(markup=False, highlight=False)
err = PlainConsole(stderr=True, markup=False, highlight=False)


@contextmanager
def _guarded(interrupted: str = "interrupted") -> Iterator[None]:
    """The one error handler of every command."""
    try:
        yield
    except WdnError as exc:
        err.print(f"error: {exc}", markup=False, soft_wrap=True)
        raise typer.Exit(2)
    except OSError as exc:
        if exc.filename is None:  # not a path's: a defect, with its traceback
            raise
        # a path the tool had no reason to doubt (a disk that filled, a folder removed
        # under a run): said as one line, as any other error of the user's files
        err.print(f"error: {exc.filename}: {exc.strerror or exc}", markup=False, soft_wrap=True)
        raise typer.Exit(2)
    except KeyboardInterrupt:
        err.print(interrupted, markup=False)
        raise typer.Exit(130)


def _choice(option: str, value: str | None, choices: tuple[str, ...]) -> str | None:
    if value is not None and value not in choices:
        raise WdnError(f"{option}: expected {', '.join(choices[:-1])} or {choices[-1]}, got {value!r}")
    return value


def _print_version(value: bool) -> None:
    if value:
        out.print(__version__, markup=False)
        raise typer.Exit(0)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version,
                                       help="Print the version and exit.")) -> None:
    """Learn pump ON/OFF pressure thresholds on a network's EPANET model."""


@app.command()
def info(network: Path = typer.Argument(..., help="An EPANET INP file."),
         as_json: bool = typer.Option(False, "--json", help="Print it as JSON."),
         sensors: str = typer.Option("auto", "--sensors", help="auto (a tank allowed) or junction.")) -> None:
    """Show pumps, tanks, today's control, each pump's sensor and grids, and the diagnosis."""
    from wdn_control.cli.render import render_info
    from wdn_control.onboard.init import propose

    with _guarded():
        prop = propose(network, sensors)
    if as_json:
        sys.stdout.write(json_text(prop.as_dict()) + "\n")
    else:
        render_info(out, prop)


@app.command()
def init(network: Path = typer.Argument(..., help="An EPANET INP file."),
         out_path: Path = typer.Option(Path("site.toml"), "--out", help="The site TOML to write."),
         history: Optional[Path] = typer.Option(None, "--history", help="A demand history CSV."),
         sensors: str = typer.Option("auto", "--sensors",
                                     help="auto (the node today's control reads, a tank allowed) or junction."),
         force: bool = typer.Option(False, "--force", help="Replace an existing --out file.")) -> None:
    """Write a commented site TOML for a network that evaluate and optimize run as it is."""
    from wdn_control.cli.render import render_init
    from wdn_control.onboard.init import init_site

    with _guarded():
        res = init_site(network, out_path, history, sensors, force)
    render_init(out, res)
    raise typer.Exit(0 if res.proposal.diagnosis.ok else 2)


@app.command()
def check(network: Optional[Path] = typer.Argument(None, help="An EPANET INP file."),
          config: Optional[Path] = typer.Option(None, "--config", help="A site TOML file.")) -> None:
    """Diagnose a network (or a site): exit 0 with warnings, 2 when no problem can be posed."""
    from wdn_control.cli.render import render_diagnosis
    from wdn_control.ops.jobs import check_job

    with _guarded():
        diag = check_job(network, config)
    render_diagnosis(out, diag)
    raise typer.Exit(0 if diag.ok else 2)


@app.command()
def evaluate(
    config: Path = typer.Option(..., "--config", help="The site TOML file."),
    thresholds: Optional[Path] = typer.Option(None, "--thresholds",
                                              help="CSV of thresholds (default: the current control)."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    export_inp: Optional[Path] = typer.Option(None, "--export-inp",
                                              help="Write the evaluated configuration as a standalone INP."),
) -> None:
    """Evaluate the current control (or given thresholds): cost, feasibility, margins."""
    from wdn_control.cli.render import render_evaluation
    from wdn_control.model.site import load_site
    from wdn_control.ops.jobs import evaluate_job

    with _guarded():
        site = load_site(config)
        outcome = evaluate_job(site, thresholds, export_inp)
    if as_json:
        sys.stdout.write(json_text(outcome.as_json) + "\n")
    else:
        render_evaluation(out, site, outcome)


@app.command()
def optimize(
    config: Path = typer.Option(..., "--config", help="The site TOML file."),
    budget: Optional[int] = typer.Option(None, "--budget", min=0,
                                         help="Evaluations after the initial design (default: the config's)."),
    acquisition: Optional[str] = typer.Option(None, "--acquisition",
                                              help="ei, aei, lcb or random (default: the config's)."),
    mode: Optional[str] = typer.Option(None, "--mode", help="discrete or relaxed (default: the config's)."),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, help="Random seed (default: the config's)."),
    out_dir: Path = typer.Option(Path("reports/latest"), "--out", help="The run folder to write (default: reports/latest)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run whose log is in --out."),
) -> None:
    """Learn thresholds with random-forest SMBO; write run.json, the log and the exports."""
    from wdn_control.cli.render import OptimizeProgress, render_run
    from wdn_control.model.site import load_site
    from wdn_control.ops.jobs import optimize_folder, plan_of

    with _guarded():
        _choice("--acquisition", acquisition, ACQUISITIONS)
        _choice("--mode", mode, MODES)
        site = load_site(config)
        plan = plan_of(site, budget=budget, acquisition=acquisition, mode=mode, seed=seed)
        with OptimizeProgress(out, plan.optimizer.initial_design + plan.optimizer.budget,
                              site.cfg.currency) as prog:
            outcome = optimize_folder(site, out_dir, plan, resume=resume, on_eval=prog.update)
    render_run(out, out_dir, outcome)
    if outcome.stopped == "interrupted":  # what was evaluated is kept; --resume goes on
        raise typer.Exit(130)


@app.command()
def export(
    run_dir: Path = typer.Option(..., "--run", help="A run folder written by optimize."),
    fmt: str = typer.Option(..., "--format", help="rules (the [RULES] block), inp or scada."),
    out_path: Optional[Path] = typer.Option(None, "--out", help="Where to write (default: in the run folder)."),
    unit: Optional[str] = typer.Option(None, "--unit", help="SCADA pressure unit: m, bar or psi."),
    force_unapproved: bool = typer.Option(False, "--force-unapproved",
                                          help="Export a held, rolled-back or unapproved run's rules for a review (the files say so in their first line)."),
) -> None:
    """Export a run's thresholds as EPANET [RULES], a standalone INP, or a SCADA CSV."""
    from wdn_control.ops.exports import export_run

    with _guarded():
        path = export_run(run_dir, fmt, out_path, unit, force_unapproved)
    out.print(f"wrote {path}", markup=False)


@app.command()
def scenarios(config: Path = typer.Option(..., "--config", help="The site TOML file.")) -> None:
    """Show the demand scenarios drawn from the site's history, and the cleaning report."""
    from wdn_control.cli.render import render_scenarios
    from wdn_control.model.site import load_site
    from wdn_control.ops.jobs import site_scenarios

    with _guarded():
        site = load_site(config)
        sc, report, objective = site_scenarios(site)
    render_scenarios(out, site, sc, report, objective)


@app.command()
def report(
    run_dir: Path = typer.Option(..., "--run", help="A run folder written by optimize or nightly."),
    out_path: Optional[Path] = typer.Option(None, "--out", help="Where to write (default: report.html in the run folder)."),
    unit: Optional[str] = typer.Option(None, "--unit", help="Pressure unit of the thresholds table: m, bar or psi (default: the site's export unit)."),
) -> None:
    """Write the self-contained HTML cost-saving report of a run (opens offline)."""
    from wdn_control.report import write_report

    with _guarded():
        _choice("--unit", unit, PRESSURE_UNITS)
        path = write_report(run_dir, out_path, unit)
    out.print(f"wrote {path}", markup=False)


@app.command()
def nightly(
    config: Optional[Path] = typer.Option(None, "--config", help="The site TOML file (with [nightly])."),
    fleet: Optional[Path] = typer.Option(None, "--fleet", help="A folder of site TOMLs: every site's night, one after the other (fleet.log in the folder)."),
    once: bool = typer.Option(False, "--once", help="Run tonight's job now, once (required)."),
    resume: bool = typer.Option(False, "--resume", help="Resume the interrupted night (default: automatic)."),
    fresh: bool = typer.Option(False, "--fresh", help="Abandon an interrupted night and start afresh."),
    fresh_store: bool = typer.Option(
        False, "--fresh-store",
        help="Start over on purpose with a new, empty store where [nightly] store names no file, "
             "although the outbox holds earlier nights (without it such a start is refused: the store "
             "was deleted or [nightly] store is mistyped). The runs, evaluations and deployment chain "
             "start again; refused where a store exists."),
) -> None:
    """Re-optimise against recent demand, gate, publish (or keep the deployed rules)."""
    from wdn_control.cli.render import OptimizeProgress, render_night
    from wdn_control.model.site import load_site
    from wdn_control.ops.nightly import evaluations_total, run_night, settings
    from wdn_control.ops.service import setup_logging, stop_on_signals

    with _guarded("interrupted: the evaluations so far are stored; run again to resume"):
        if not once:
            raise WdnError("use --once to run one night now, or 'wdn-control serve' to schedule it")
        if (config is None) == (fleet is None):
            raise WdnError("nightly: give either --config CFG or --fleet DIR")
        if resume and fresh:
            raise WdnError("nightly: --resume and --fresh contradict each other; give one of them")
        if fleet is not None and (resume or fresh or fresh_store):
            raise WdnError("nightly --fleet: --resume, --fresh and --fresh-store are for one site "
                           "(--config); a fleet's nights resume on their own")
        if fleet is not None:
            _fleet_night(fleet)
            return
        site = load_site(config)
        setup_logging(settings(site).log, console=False)  # [nightly] log, as serve writes it
        with OptimizeProgress(out, evaluations_total(site), site.cfg.currency) as prog, \
                stop_on_signals() as stop:
            outcome = run_night(site, resume=True if resume else (False if fresh else None),
                                on_eval=prog.update, stop=stop, fresh_store=fresh_store)
    render_night(out, outcome)


def _fleet_night(folder: Path) -> None:
    """``nightly --fleet DIR --once``: each site's line as its night ends; exit 2 when a
    site's night did not run (its reason said), after every other site's ran."""
    from wdn_control.cli.render import render_fit, render_site_night
    from wdn_control.ops.fleet import fleet_night

    nights = fleet_night(folder, on_site=lambda sn: render_site_night(out, sn),
                         on_fit=lambda f: render_fit(out, f))
    failed = [n for n in nights if not n.ran]
    out.print(f"fleet: {len(nights) - len(failed)} of {len(nights)} site night(s) ran; log: "
              f"{folder / 'fleet.log'}", markup=False)
    if failed:
        raise WdnError(f"{len(failed)} site night(s) did not run: "
                       + ", ".join(f"{n.site} ({n.config.name})" for n in failed))


@app.command()
def serve(
    config: Optional[Path] = typer.Option(None, "--config", help="The site TOML file (with [nightly])."),
    fleet: Optional[Path] = typer.Option(None, "--fleet", help="A folder of site TOMLs: every site on its own schedule, one service (fleet.log in the folder)."),
    every: Optional[float] = typer.Option(None, "--every", min=0.1, max=366 * 86400.0,
                                          help="Run every N seconds instead of the cron schedule (commissioning, tests)."),
) -> None:
    """Run the nightly job on its schedule (APScheduler) until SIGTERM or SIGINT."""
    from wdn_control.model.site import load_site
    from wdn_control.ops.fleet import serve_fleet
    from wdn_control.ops.service import serve as run_service

    with _guarded():
        if (config is None) == (fleet is None):
            raise WdnError("serve: give either --config CFG or --fleet DIR")
        if fleet is not None:
            serve_fleet(fleet, every)
        else:
            run_service(load_site(config), every)


@app.command()
def runs(config: Optional[Path] = typer.Option(None, "--config", help="The site TOML file (with [nightly])."),
         fleet: Optional[Path] = typer.Option(None, "--fleet", help="A folder of site TOMLs: the last night of every site.")) -> None:
    """History of nightly runs: date, baseline, best, saving, gate verdict, deployed?"""
    from wdn_control.cli.render import render_fleet_runs, render_runs
    from wdn_control.model.site import load_site
    from wdn_control.ops.fleet import fleet_runs
    from wdn_control.ops.nightly import history

    with _guarded():
        if (config is None) == (fleet is None):
            raise WdnError("runs: give either --config CFG or --fleet DIR")
        if fleet is not None:
            render_fleet_runs(out, fleet_runs(fleet))
            return
        site = load_site(config, network=False)  # the store alone: works with a broken INP
        rows, deps, notes = history(site)
    for note in notes:
        err.print(f"warning: {note}", markup=False, soft_wrap=True)
    render_runs(out, site, rows, deps)


@app.command()
def deploy(
    config: Path = typer.Option(..., "--config", help="The site TOML file (with [nightly])."),
    run_id: int = typer.Option(..., "--run", min=1, max=2**63 - 1, help="The run id (see 'wdn-control runs')."),
) -> None:
    """Operator approval: deploy a run that passed the safety gate (manual-approval sites)."""
    from wdn_control.model.site import load_site
    from wdn_control.ops.nightly import approve

    with _guarded():
        pub = approve(load_site(config, network=False), run_id)
    out.print(f"deployed run {run_id}: latest -> {pub}", markup=False)


@app.command()
def rollback(config: Path = typer.Option(..., "--config", help="The site TOML file (with [nightly]).")) -> None:
    """Go back to the previous deployment; latest repointed."""
    from wdn_control.model.site import load_site
    from wdn_control.ops.nightly import rollback as do_rollback

    with _guarded():
        _pub, _rid, done = do_rollback(load_site(config, network=False))
    out.print(done, markup=False, soft_wrap=True)


def main() -> None:
    """Entry point of the ``wdn-control`` script."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
