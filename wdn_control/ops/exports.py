"""``wdn-control export``: a run's rules, only where they are the ones the operator may load.

A night the safety gate held, a run that was rolled back, or a run whose best candidate
was not approved (not cheaper, or refused by the multi-day check) exports nothing unless
the operator insists (``--force-unapproved``); the files then say so in their first line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from wdn_control.errors import InputError, WdnError
from wdn_control.export.files import FORMATS, export_from_run
from wdn_control.model.site import load_site
from wdn_control.records.run import RUN_JSON, RunRecord, read_run
from wdn_control.report.economics import decision


@dataclass(frozen=True)
class Standing:
    """Whether a run's rules may be loaded, why not, and what is in force instead."""

    approved: bool
    why: str  # empty when approved
    in_force: str  # what the operator keeps: a night and its folder, or today's control


def _in_force(run: RunRecord) -> tuple[str, list[int], list[int], bool]:
    """What is deployed for the run's site: a description, the run ids in force (the
    deployment chain), every run id ever deployed, and whether the site's nights wait
    for an operator's approval. Without a nightly store: today's control."""
    from wdn_control.ops.nightly import settings
    from wdn_control.ops.store import Store

    today = "no night is deployed: the network's own controls (today's control) stay in force"
    try:
        site = load_site(run.config_path)
        n = settings(site)
    except (WdnError, OSError):
        return today, [], [], False
    if not Path(n.store).is_file():
        return today, [], [], n.manual_approval
    with Store(n.store, site.cfg.name, read_only=True) as st:
        chain = st.chain(site.cfg.name)
        ever = [d.run_id for d in st.deployments(site.cfg.name) if d.kind != "rollback"]
        if not chain:
            return today, [], ever, n.manual_approval
        cur = chain[-1]
        night = st.run(cur.run_id).night
    return (f"the rules in force are night {night} (run {cur.run_id}, {cur.folder})",
            [d.run_id for d in chain], ever, n.manual_approval)


def standing(run: RunRecord) -> Standing:
    """The run's standing: approved (the gate passed, or for a run without a gate the
    report's decision is DEPLOY; on a site with ``manual_approval``, an operator's
    ``deploy`` too) and not rolled back since."""
    d = decision(run)
    in_force, chain, ever, manual = _in_force(run)
    if not d.deploy:
        what = "held by the safety gate" if run.gate is not None else "not approved"
        return Standing(False, f"{what}: {d.why}", in_force)
    rid = run.gate.run_id if run.gate is not None else None
    if manual and rid is not None and rid not in ever:
        return Standing(False, f"awaiting operator approval (wdn-control deploy --run {rid})", in_force)
    if rid is not None and rid in ever and rid not in chain:
        return Standing(False, f"run {rid} was rolled back", in_force)
    return Standing(True, "", in_force)


def banner(fmt: str, why: str) -> str:
    """The first line of an export forced out of an unapproved run."""
    mark = "#" if fmt == "scada" else ";"
    return (f"{mark} UNAPPROVED: {why.replace(chr(10), ' ')}; exported with --force-unapproved: "
            "not the rules in force, do not load them as such")


def export_run(run_dir: str | Path, fmt: str, out: str | Path | None = None,
               unit: str | None = None, force_unapproved: bool = False) -> Path:
    """One export of a run folder, refused (:class:`InputError`, naming what is in force)
    where the run is not approved, unless ``force_unapproved``."""
    run_dir = Path(run_dir)
    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    run = read_run(run_dir)
    st = standing(run)
    if not st.approved and not force_unapproved:
        raise InputError(f"{run_dir / RUN_JSON}: this run's rules are {st.why}; nothing was "
                         f"exported ({st.in_force}). To write them anyway for a review, add "
                         "--force-unapproved (the files then say so in their first line)")
    return export_from_run(run_dir, fmt, out, unit,
                           banner=None if st.approved else banner(fmt, st.why))
