"""One function per job. The CLI calls these and renders what they return."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wdn_control.inpfile import InpText
from wdn_control.serialize import result_dict
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.results import EvaluationResult
from wdn_control.simulation.simulator import Simulator
from wdn_control.site import Site
from wdn_control.thresholds_io import read_thresholds_csv


def write_atomic(path: str | Path, text: str) -> Path:
    """Write a text file so that a reader never sees half of it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
        f.write(text)
    os.replace(tmp, path)
    return path


def inp_cost(site: Site, inp: InpText) -> float:
    """The evaluator's cost for exactly this INP text (opened as its own project)."""
    with Simulator(inp, site.info) as sim:
        return sim.run().cost


@dataclass(frozen=True)
class EvaluateOutcome:
    """What ``evaluate`` found."""

    result: EvaluationResult
    baseline: EvaluationResult
    exported_inp: Path | None
    exported_inp_cost: float

    def as_dict(self, ev: Evaluator) -> dict[str, Any]:
        d = result_dict(self.result, ev.space)
        d["exported_inp_cost"] = round(self.exported_inp_cost, 6)
        if self.result.x is not None:
            d["baseline_cost"] = round(self.baseline.cost, 6)
        return d


def evaluate_job(site: Site, thresholds_csv: str | Path | None = None,
                 export_inp: str | Path | None = None) -> tuple[EvaluateOutcome, Evaluator]:
    """Evaluate the current control, or thresholds from a CSV, and optionally export the INP.

    Returns
    -------
    outcome, evaluator
        the caller closes the evaluator.
    """
    ev = Evaluator(site.cfg, site.info)
    x: np.ndarray | None = None
    if thresholds_csv is not None:
        x = read_thresholds_csv(thresholds_csv, ev.space)
    base = ev.baseline()
    res = base if x is None else ev.evaluate(x, label="given thresholds")
    text = ev.inp_text(x)
    out = write_atomic(export_inp, text.text) if export_inp is not None else None
    return EvaluateOutcome(res, base, out, inp_cost(site, text)), ev
