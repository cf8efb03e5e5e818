"""Independent checks: run an INP file as a whole through EPANET 2.3 and read its report.

This path shares nothing with the evaluator's in-memory loop: it is EPANET's own
``ENrunproject`` through the ``owa-epanet`` SWIG wrapper, and the cost is EPANET's own
*Energy Usage* report ("Total Cost"). EPANET 2.2's report under-counts when a rule
closes a pump (DESIGN §5), so the reference is 2.3.
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

from epanet import toolkit as tk


@dataclass(frozen=True)
class EnergyReport:
    """EPANET's energy report: cost per pump per day, demand charge and total."""

    pump_cost: dict[str, float]
    demand_charge: float
    total_cost: float
    version: str


def epanet_energy_report(inp: str | Path) -> EnergyReport:
    """Run ``inp`` with EPANET 2.3 (hydraulics, quality, report) and parse its energy table."""
    with tempfile.TemporaryDirectory(prefix="wdn-ref-") as tmp:
        rpt = Path(tmp) / "ref.rpt"
        ph = tk.createproject()
        try:
            tk.runproject(ph, str(inp), str(rpt), str(Path(tmp) / "ref.out"), None)
        finally:
            tk.deleteproject(ph)
        text = rpt.read_text(errors="replace")
    return parse_energy_report(text)


def parse_energy_report(text: str) -> EnergyReport:
    """Parse the *Energy Usage* section of an EPANET report."""
    ver = re.search(r"Version\s+([\d.]+)", text)
    start = text.find("Energy Usage")
    if start < 0:
        raise ValueError("no Energy Usage section in the EPANET report (is ENERGY YES set?)")
    sect = text[start:]
    pumps: dict[str, float] = {}
    for line in sect.splitlines()[5:]:
        if line.strip().startswith("---"):
            break
        parts = line.split()
        if len(parts) >= 7:
            pumps[parts[0]] = float(parts[-1])
    dc = re.search(r"Demand Charge:\s+([-\d.]+)", sect)
    tot = re.search(r"Total Cost:\s+([-\d.]+)", sect)
    if tot is None:
        raise ValueError("no Total Cost in the EPANET energy report")
    return EnergyReport(pumps, float(dc.group(1)) if dc else 0.0, float(tot.group(1)),
                        ver.group(1) if ver else "?")
