"""Write the exports of a run: ``rules.txt``, ``rules.inp``, ``scada.csv``.

Every export is derived from the run's record and the site: the thresholds of
``run.best``, the reference scenario's demand (the run's first scenario).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wdn_control.errors import InputError
from wdn_control.export.scada import scada_csv
from wdn_control.fileio import write_atomic
from wdn_control.formats.inpfile import InpText, standalone_form, threshold_block
from wdn_control.model.config import PRESSURE_UNITS
from wdn_control.model.demand import DemandScenario
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.site import Site, check_target, load_site
from wdn_control.model.units import inp_pressure_unit
from wdn_control.records.run import RUN_JSON, RunRecord, read_run
from wdn_control.simulation.evaluator import Evaluator

FORMATS = {"rules": "rules.txt", "inp": "rules.inp", "scada": "scada.csv"}


def best_vector(run: RunRecord, space: ThresholdSpace) -> np.ndarray:
    """The decision vector (m) of the run's best thresholds in ``space``."""
    if run.best is None:
        raise InputError("this run found no feasible thresholds: nothing to export")
    x = space.vector_of(run.best.named_thresholds())
    if x is None:
        raise InputError(f"{RUN_JSON}: best.thresholds do not fit the site's pumps and periods; "
                         "the site config no longer matches this run")
    return x


def rules_inp_text(site: Site, run: RunRecord, x: np.ndarray) -> InpText:
    """The standalone INP of thresholds ``x`` on the run's reference day: exactly what the
    evaluator ran (the pumps' status at 00:00 comes from today's control on that day)."""
    ref = run.scenarios[0] if run.scenarios else None
    sc = (DemandScenario(ref.name, ref.weight, dict(ref.patterns)) if ref is not None
          else DemandScenario("reference"))
    with Evaluator(site.cfg, site.info, (sc,)) as ev:
        return ev.inp_text(x)


def render(site: Site, run: RunRecord, fmt: str, unit: str | None = None) -> str:
    """The text of one export of a run, pressures in ``unit`` (default: the site's
    ``[export] unit``, else the INP's); ``rules.inp`` is always in the INP's units, the
    ones EPANET reads it in."""
    inp_unit = inp_pressure_unit(site.info.flow_units)
    if unit is not None and unit not in PRESSURE_UNITS:
        raise InputError(f"--unit: unknown pressure unit {unit!r}; expected one of {', '.join(PRESSURE_UNITS)}")
    if fmt == "inp" and unit is not None and unit != inp_unit:
        raise InputError(f"--unit {unit}: rules.inp is read by EPANET, which takes this INP's "
                         f"pressures in {inp_unit}; --unit applies to the rules and scada formats")
    unit = unit or site.cfg.export.unit_for(site.info.flow_units)
    space = ThresholdSpace(site.cfg.pumps)
    x = best_vector(run, space)
    if fmt == "rules":  # the threshold lines of rules.inp, under their section's header
        head, text, _ = threshold_block(space, space.to_set(x), site.info,
                                        standalone_form(space), None if unit == inp_unit else unit)
        return head + "\n" + text + "\n"
    if fmt == "inp":
        return rules_inp_text(site, run, x).text
    return scada_csv(run, unit)


def write_exports(site: Site, run: RunRecord, folder: Path,
                  formats: tuple[str, ...] = ("rules", "inp", "scada"),
                  unit: str | None = None) -> dict[str, Path]:
    """Write the chosen exports into ``folder`` under their standard names."""
    return {f: write_atomic(folder / FORMATS[f], render(site, run, f, unit)) for f in formats}


def export_from_run(run_dir: str | Path, fmt: str, out: str | Path | None = None,
                    unit: str | None = None, banner: str | None = None) -> Path:
    """One export of an existing run folder (``wdn-control export`` goes through
    :func:`wdn_control.ops.exports.export_run`, which refuses an unapproved run);
    ``banner``: a first line for the file (an unapproved run's warning)."""
    run_dir = Path(run_dir)
    run = read_run(run_dir)
    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    if run.best is None:
        raise InputError(f"{run_dir / RUN_JSON}: this run found no feasible thresholds: "
                         "nothing to export")
    cfg = run.config_path
    if not cfg or not Path(cfg).is_file():
        raise InputError(f"{run_dir / RUN_JSON}: config_path {cfg!r} is not a readable file")
    site = load_site(cfg)
    if site.cfg.config_hash != run.config_hash:
        raise InputError(f"{cfg}: the site config or its network changed since this run "
                         f"(hash {site.cfg.config_hash} != {run.config_hash})")
    target = Path(out) if out else run_dir / FORMATS[fmt]
    check_target(target, site.cfg, "--out")
    text = render(site, run, fmt, unit)
    return write_atomic(target, text if banner is None else banner + "\n" + text)
