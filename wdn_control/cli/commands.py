"""Command line: parse, call the pipeline, render. No logic lives here."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from wdn_control import __version__
from wdn_control.errors import WdnError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Learn pump ON/OFF pressure thresholds on a network's EPANET model.")
out = Console()
err = Console(stderr=True)


def _fail(exc: Exception) -> None:
    err.print(f"[bold red]error:[/] {exc}", highlight=False, markup=True, soft_wrap=True)
    raise typer.Exit(2)


def _print_version(value: bool) -> None:
    if value:
        out.print(__version__)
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

    try:
        prop = propose(network, sensors)
    except WdnError as exc:
        _fail(exc)
    if as_json:
        sys.stdout.write(json.dumps(prop.as_dict(), indent=2) + "\n")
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

    try:
        res = init_site(network, out_path, history, sensors, force)
    except WdnError as exc:
        _fail(exc)
    render_init(out, res)
    raise typer.Exit(0 if res.proposal.diagnosis.ok else 2)


@app.command()
def check(network: Optional[Path] = typer.Argument(None, help="An EPANET INP file."),
          config: Optional[Path] = typer.Option(None, "--config", help="A site TOML file.")) -> None:
    """Diagnose a network (or a site): exit 0 with warnings, 2 when no problem can be posed."""
    from wdn_control.cli.render import render_diagnosis

    try:
        if (network is None) == (config is None):
            raise WdnError("check: give either NETWORK.inp or --config CFG")
        if config is not None:
            from wdn_control.model.site import load_site
            from wdn_control.onboard.check import check_site
            from wdn_control.ops.jobs import site_scenarios

            site = load_site(config)
            sc, _, objective = site_scenarios(site)
            diag = check_site(site, sc, objective)
        else:
            from wdn_control.onboard.init import propose

            diag = propose(network).diagnosis
    except WdnError as exc:
        _fail(exc)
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
    from wdn_control.model.site import load_site
    from wdn_control.ops.jobs import evaluate_job

    try:
        site = load_site(config)
        outcome, ev = evaluate_job(site, thresholds, export_inp)
    except WdnError as exc:
        _fail(exc)
    try:
        if as_json:
            sys.stdout.write(json.dumps(outcome.as_dict(ev), indent=2) + "\n")
        else:
            from wdn_control.cli.render import render_evaluation

            render_evaluation(out, site, outcome)
    finally:
        ev.close()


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
    from wdn_control.cli.render import OptimizeProgress
    from wdn_control.model.site import load_site
    from wdn_control.ops.jobs import optimize_job

    try:
        if acquisition is not None and acquisition not in ("ei", "aei", "lcb", "random"):
            raise WdnError(f"--acquisition: expected ei, aei, lcb or random, got {acquisition!r}")
        if mode is not None and mode not in ("discrete", "relaxed"):
            raise WdnError(f"--mode: expected discrete or relaxed, got {mode!r}")
        site = load_site(config)
        o = site.cfg.optimizer
        total = o.initial_design + (o.budget if budget is None else budget)
        with OptimizeProgress(out, total, site.cfg.currency) as prog:
            outcome = optimize_job(site, out_dir, budget=budget, acquisition=acquisition,
                                   mode=mode, seed=seed, resume=resume, on_eval=prog.update)
    except WdnError as exc:
        _fail(exc)
    from wdn_control.cli.render import render_run

    render_run(out, outcome)


@app.command()
def export(
    run_dir: Path = typer.Option(..., "--run", help="A run folder written by optimize."),
    fmt: str = typer.Option(..., "--format", help="rules (the [RULES] block), inp or scada."),
    out_path: Optional[Path] = typer.Option(None, "--out", help="Where to write (default: in the run folder)."),
    unit: Optional[str] = typer.Option(None, "--unit", help="SCADA pressure unit: m, bar or psi."),
) -> None:
    """Export a run's thresholds as EPANET [RULES], a standalone INP, or a SCADA CSV."""
    from wdn_control.export import export_from_run

    try:
        path = export_from_run(run_dir, fmt, out_path, unit)
    except WdnError as exc:
        _fail(exc)
    out.print(f"wrote {path}")


@app.command()
def scenarios(config: Path = typer.Option(..., "--config", help="The site TOML file.")) -> None:
    """Show the demand scenarios drawn from the site's history, and the cleaning report."""
    from wdn_control.cli.render import render_scenarios
    from wdn_control.model.site import load_site
    from wdn_control.ops.jobs import site_scenarios

    try:
        site = load_site(config)
        sc, report, objective = site_scenarios(site)
    except WdnError as exc:
        _fail(exc)
    render_scenarios(out, site, sc, report, objective)


@app.command()
def report(
    run_dir: Path = typer.Option(..., "--run", help="A run folder written by optimize or nightly."),
    out_path: Optional[Path] = typer.Option(None, "--out", help="Where to write (default: report.html in the run folder)."),
    unit: str = typer.Option("m", "--unit", help="Pressure unit of the thresholds table: m, bar or psi."),
) -> None:
    """Write the self-contained HTML cost-saving report of a run (opens offline)."""
    from wdn_control.report import write_report

    try:
        if unit not in ("m", "bar", "psi"):
            raise WdnError(f"--unit: expected m, bar or psi, got {unit!r}")
        path = write_report(run_dir, out_path, unit)
    except WdnError as exc:
        _fail(exc)
    out.print(f"wrote {path}")


@app.command()
def nightly(
    config: Path = typer.Option(..., "--config", help="The site TOML file (with [nightly])."),
    once: bool = typer.Option(False, "--once", help="Run tonight's job now, once (required)."),
    resume: bool = typer.Option(False, "--resume", help="Resume the interrupted night (default: automatic)."),
    fresh: bool = typer.Option(False, "--fresh", help="Abandon an interrupted night and start afresh."),
) -> None:
    """Re-optimise against recent demand, gate, publish (or keep the deployed rules)."""
    from wdn_control.cli.render import OptimizeProgress
    from wdn_control.model.site import load_site
    from wdn_control.ops.nightly import run_night

    if not once:
        err.print("[bold red]error:[/] use --once to run one night now, or 'wdn-control serve' to schedule it")
        raise typer.Exit(2)
    try:
        site = load_site(config)
        n = site.cfg.nightly
        # warm starts (deployed rules + best earlier ones), initial design, budget
        total = (1 + n.warm_best + site.cfg.optimizer.initial_design + n.budget) if n else 0
        with OptimizeProgress(out, total, site.cfg.currency) as prog:
            outcome = run_night(site, resume=True if resume else (False if fresh else None),
                                on_eval=prog.update)
    except KeyboardInterrupt:
        err.print("interrupted: the evaluations so far are stored; run again to resume")
        raise typer.Exit(130)
    except WdnError as exc:
        _fail(exc)
    mark = "[green]" if outcome.gate.passed else "[yellow]"
    out.print(f"{mark}{outcome.gate.reason}[/]")
    out.print(f"run {outcome.run_id}: published {outcome.folder}"
              + (" (latest repointed)" if outcome.deployed else " (latest unchanged)"))
    out.print(f"report: {outcome.report}")


@app.command()
def serve(
    config: Path = typer.Option(..., "--config", help="The site TOML file (with [nightly])."),
    every: Optional[float] = typer.Option(None, "--every", min=0.1,
                                          help="Run every N seconds instead of the cron schedule (commissioning, tests)."),
) -> None:
    """Run the nightly job on its schedule (APScheduler) until SIGTERM or SIGINT."""
    from wdn_control.model.site import load_site
    from wdn_control.ops.service import serve as run_service

    try:
        site = load_site(config)
        run_service(site, every)
    except WdnError as exc:
        _fail(exc)


@app.command()
def runs(config: Path = typer.Option(..., "--config", help="The site TOML file (with [nightly]).")) -> None:
    """History of nightly runs: date, baseline, best, saving, gate verdict, deployed?"""
    from wdn_control.cli.render import render_runs
    from wdn_control.model.site import load_site
    from wdn_control.ops.nightly import settings
    from wdn_control.ops.store import Store

    try:
        site = load_site(config)
        with Store(settings(site).store) as st:
            rows, deps = st.runs(site.cfg.name), st.deployments(site.cfg.name)
    except WdnError as exc:
        _fail(exc)
    render_runs(out, site, rows, deps)


@app.command()
def deploy(
    config: Path = typer.Option(..., "--config", help="The site TOML file (with [nightly])."),
    run_id: int = typer.Option(..., "--run", help="The run id (see 'wdn-control runs')."),
) -> None:
    """Operator approval: deploy a run that passed the safety gate (manual-approval sites)."""
    from wdn_control.model.site import load_site
    from wdn_control.ops.nightly import approve

    try:
        pub = approve(load_site(config), run_id)
    except WdnError as exc:
        _fail(exc)
    out.print(f"deployed run {run_id}: latest -> {pub}")


@app.command()
def rollback(config: Path = typer.Option(..., "--config", help="The site TOML file (with [nightly]).")) -> None:
    """Go back to the previous deployment; latest repointed."""
    from wdn_control.model.site import load_site
    from wdn_control.ops.nightly import rollback as do_rollback

    try:
        pub, rid = do_rollback(load_site(config))
    except WdnError as exc:
        _fail(exc)
    out.print(f"rolled back to run {rid}: latest -> {pub}")


def main() -> None:
    """Entry point of the ``wdn-control`` script."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
