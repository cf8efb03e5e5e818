"""Write the exports of a run: ``rules.txt``, ``rules.inp``, ``scada.csv``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from wdn_control.errors import InputError
from wdn_control.export.scada import scada_csv
from wdn_control.formats.rules import rules_block
from wdn_control.model.units import FACTORS_M

FORMATS = {"rules": "rules.txt", "inp": "rules.inp", "scada": "scada.csv"}


def _x(run: dict[str, Any], names: tuple[str, ...]) -> np.ndarray:
    by = {}
    for t in run["best"]["thresholds"]:
        by[f"{t['pump']}/{t['period']}/on_below"] = t["on_below_m"]
        by[f"{t['pump']}/{t['period']}/off_above"] = t["off_above_m"]
    try:
        return np.array([by[n] for n in names], dtype=float)
    except KeyError as exc:
        raise InputError(f"run.json: best.thresholds has no {exc.args[0]}; the site config "
                         "no longer matches this run") from None


def rules_txt(site: Any, run: dict[str, Any]) -> str:
    from wdn_control.model.problem import ThresholdSpace

    space = ThresholdSpace(site.cfg.pumps)
    text, _ = rules_block(space, space.to_set(_x(run, space.names)), site.info.flow_units)
    return "[RULES]\n" + text + "\n"


def rules_inp(site: Any, ev: Any, run: dict[str, Any]) -> str:
    return ev.inp_text(_x(run, ev.space.names)).text


def render(site: Any, ev: Any, run: dict[str, Any], fmt: str, unit: str | None = None) -> str:
    """The text of one export of a run."""
    if run.get("best") is None:
        raise InputError("this run found no feasible thresholds: nothing to export")
    if fmt == "rules":
        return rules_txt(site, run)
    if fmt == "inp":
        return rules_inp(site, ev, run)
    unit = unit or site.cfg.export.scada_pressure_unit
    if unit not in FACTORS_M:
        raise InputError(f"unknown pressure unit {unit!r}; expected one of {', '.join(FACTORS_M)}")
    return scada_csv(run, unit)


def write_exports(site: Any, ev: Any, run: dict[str, Any], folder: Path,
                  formats: tuple[str, ...] = ("rules", "inp", "scada"),
                  unit: str | None = None) -> dict[str, Path]:
    """Write the chosen exports into ``folder`` under their standard names."""
    from wdn_control.fileio import write_atomic

    return {f: write_atomic(folder / FORMATS[f], render(site, ev, run, f, unit)) for f in formats}


def export_from_run(run_dir: str | Path, fmt: str, out: str | Path | None = None,
                    unit: str | None = None) -> Path:
    """``wdn-control export``: one export of an existing run folder."""
    from wdn_control.fileio import write_atomic
    from wdn_control.model.demand import DemandScenario
    from wdn_control.model.site import load_site
    from wdn_control.records.run import read_run
    from wdn_control.simulation.evaluator import Evaluator

    run_dir = Path(run_dir)
    run = read_run(run_dir)
    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    if run.get("best") is None:
        raise InputError(f"{run_dir / 'run.json'}: this run found no feasible thresholds: "
                         "nothing to export")
    cfg = run.get("config_path")
    if not cfg or not Path(cfg).is_file():
        raise InputError(f"{run_dir / 'run.json'}: config_path {cfg!r} is not a readable file")
    site = load_site(cfg)
    if site.cfg.config_hash != run["config_hash"]:
        raise InputError(f"{cfg}: the site config or its network changed since this run "
                         f"(hash {site.cfg.config_hash} != {run['config_hash']})")
    target = Path(out) if out else run_dir / FORMATS[fmt]
    ref = run["scenarios"][0] if run.get("scenarios") else {"name": "reference", "weight": 1.0}
    scenario = DemandScenario(ref["name"], float(ref.get("weight", 1.0)),
                              {k: tuple(v) for k, v in (ref.get("patterns") or {}).items()})
    with Evaluator(site.cfg, site.info, (scenario,)) as ev:
        return write_atomic(target, render(site, ev, run, fmt, unit))
