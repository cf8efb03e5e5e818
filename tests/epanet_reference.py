"""Independent checks: run an INP file as a whole through EPANET 2.3 and read its report.

This path shares nothing with the evaluator's in-memory loop: it is EPANET's own
``ENrunproject`` through the ``owa-epanet`` SWIG wrapper, and the cost is EPANET's own
*Energy Usage* report ("Total Cost"). EPANET 2.2's report under-counts when a rule
closes a pump (docs/design.md §5), so the reference is 2.3.
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

from epanet import toolkit as tk


def without_write_time(text: str) -> list[str]:
    """An INP's lines but WNTR's ``; Created:`` header, stamped with the second it was written."""
    return [ln for ln in text.splitlines() if not ln.startswith("; Created")]


@dataclass(frozen=True)
class EnergyReport:
    """EPANET's energy report: cost per pump per day, demand charge and total, and each
    pump's hours on (its usage factor, % of the run's duration)."""

    pump_cost: dict[str, float]
    demand_charge: float
    total_cost: float
    version: str
    pump_hours: dict[str, float]


def run_file(inp_text: str) -> str:
    """Run an INP (given as text) as a whole with EPANET 2.3; return its report's text."""
    with tempfile.TemporaryDirectory(prefix="wdn-ref-") as tmp:
        p, rpt = Path(tmp) / "ref.inp", Path(tmp) / "ref.rpt"
        p.write_text(inp_text)
        ph = tk.createproject()
        try:
            tk.runproject(ph, str(p), str(rpt), str(Path(tmp) / "ref.out"), None)
        finally:
            tk.deleteproject(ph)
        return rpt.read_text(errors="replace")


def epanet_energy_report(inp: str | Path) -> EnergyReport:
    """Run ``inp`` with EPANET 2.3 (hydraulics, quality, report) and parse its energy table."""
    return parse_energy_report(run_file(Path(inp).read_text()))


def parse_energy_report(text: str, duration_h: float = 24.0) -> EnergyReport:
    """Parse the *Energy Usage* section of an EPANET report of a ``duration_h`` run."""
    ver = re.search(r"Version\s+([\d.]+)", text)
    start = text.find("Energy Usage")
    if start < 0:
        raise ValueError("no Energy Usage section in the EPANET report (is ENERGY YES set?)")
    sect = text[start:]
    pumps: dict[str, float] = {}
    hours: dict[str, float] = {}
    for line in sect.splitlines()[5:]:
        if line.strip().startswith("---"):
            break
        parts = line.split()
        if len(parts) >= 7:
            pumps[parts[0]] = float(parts[-1])
            hours[parts[0]] = float(parts[1]) / 100.0 * duration_h  # "Usage Factor", %
    dc = re.search(r"Demand Charge:\s+([-\d.]+)", sect)
    tot = re.search(r"Total Cost:\s+([-\d.]+)", sect)
    if tot is None:
        raise ValueError("no Total Cost in the EPANET energy report")
    return EnergyReport(pumps, float(dc.group(1)) if dc else 0.0, float(tot.group(1)),
                        ver.group(1) if ver else "?", hours)


@dataclass(frozen=True)
class StatusChange:
    """A link status change in EPANET's status log."""

    time_s: int
    kind: str  # "Pump", "Pipe", ...
    link: str
    old: str
    new: str


def epanet_status_log(inp: str | Path) -> list[StatusChange]:
    """Run a copy of ``inp`` with ``STATUS YES`` through EPANET 2.3 and parse its status log.

    Only the report section changes (no effect on hydraulics); the log lists every status
    change with its time, e.g. ``4:48:00: Pump 335 changed from open to closed``.
    """
    text = Path(inp).read_text()
    head, sep, rest = text.partition("[REPORT]\n")
    if not sep:
        raise ValueError(f"{inp}: no [REPORT] section")
    body, nxt, tail = rest.partition("\n[")
    lines = [ln for ln in body.splitlines() if not ln.strip().upper().startswith("STATUS")]
    log = run_file(head + sep + "\n".join(["STATUS     YES"] + lines) + "\n" + nxt + tail)
    out = []
    for m in re.finditer(r"^\s*(\d+):(\d\d):(\d\d): (\w+) (\S+) changed from (\w+) to (\w+)", log, re.M):
        h, mi, s = (int(g) for g in m.group(1, 2, 3))
        out.append(StatusChange(h * 3600 + mi * 60 + s, m.group(4), m.group(5), m.group(6), m.group(7)))
    return out


def epanet_steps(inp: str | Path, links: list[str], duration_s: int, code: int = tk.STATUS):
    """EPANET's own hydraulic loop over the first ``duration_s`` of the INP as it is:
    ``(t, step, {link: value})`` at every step (s; the loop steps at every control, rule
    and tank event, so a switch is timed exactly), ``value`` the link's ``code``."""
    p = tk.createproject()
    with tempfile.TemporaryDirectory() as tmp:
        tk.open(p, str(inp), str(Path(tmp) / "h.rpt"), "")
        try:
            tk.settimeparam(p, tk.DURATION, duration_s)
            idx = {q: tk.getlinkindex(p, q) for q in links}
            tk.openH(p)
            tk.initH(p, 0)
            while True:
                t = tk.runH(p)
                values = {q: tk.getlinkvalue(p, k, code) for q, k in idx.items()}
                step = tk.nextH(p)
                yield t, step, values
                if step <= 0:
                    break
            tk.closeH(p)
        finally:
            tk.deleteproject(p)


def epanet_pump_hours(inp: str | Path, pumps: list[str], duration_s: int = 86400) -> dict[str, float]:
    """Hours each of ``pumps`` is open over the first ``duration_s`` of the INP as it is,
    from EPANET's own hydraulic loop (:func:`epanet_steps`; a step's status holds until
    the next step)."""
    on_s = dict.fromkeys(pumps, 0.0)
    for _, step, status in epanet_steps(inp, pumps, duration_s):
        for q, v in status.items():
            on_s[q] += step * (v > 0.0)
    return {q: s / 3600 for q, s in on_s.items()}
