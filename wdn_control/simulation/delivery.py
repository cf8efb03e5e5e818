"""Water delivered on a demand day: the denominator of kWh per m³.

The network is demand-driven (EPANET's default): every junction receives its base
demand times its pattern multiplier, whatever the pumps do, so a day's delivered volume
depends on the scenario only and is the same for today's control and for the learned
rules. It is read from the INP with WNTR (which gives base demands in m³/s) and the
scenario's multipliers replace those of the patterns it names, as the evaluator does.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from wdn_control.model.inpcompat import read_network
from wdn_control.model.tariff import DAY_S


def delivered_m3(inp: str | Path, scenarios: Mapping[str, Mapping[str, Sequence[float]]],
                 days: int = 1) -> dict[str, float]:
    """Volume delivered to the junctions per day on each scenario (its mean day over
    ``days`` consecutive days), m³.

    Parameters
    ----------
    inp : the network's INP file.
    scenarios : scenario name -> {pattern id -> multipliers at the INP's pattern step};
        patterns not named keep the INP's multipliers (an empty mapping: the INP's day).
    days : the days each scenario runs (the objective's horizon).

    Returns
    -------
    dict
        scenario name -> m³ per day.
    """
    wn = read_network(inp)
    step = int(wn.options.time.pattern_timestep)
    start = int(wn.options.time.pattern_start)
    mult = float(wn.options.hydraulic.demand_multiplier or 1.0)
    n = days * DAY_S // step
    base: dict[str | None, float] = {}  # pattern id -> summed base demand, m³/s
    for _, j in wn.junctions():
        for d in j.demand_timeseries_list:
            pat = d.pattern_name if d.pattern_name else None
            base[pat] = base.get(pat, 0.0) + float(d.base_value)
    out = {}
    for name, pats in scenarios.items():
        total = 0.0
        for pid, q in base.items():
            if pid is None:
                values = np.ones(1)
            elif pid in pats:
                values = np.asarray(pats[pid], float)
            else:
                values = np.asarray(wn.get_pattern(pid).multipliers, float)
            idx = (np.arange(n) + start // step) % len(values)
            total += q * float(values[idx].sum()) * step
        out[name] = total * mult / days
    return out


__all__ = ["delivered_m3"]
