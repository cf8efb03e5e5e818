"""Cleaned days -> weighted demand scenarios for the evaluator.

A day becomes multipliers for the network's demand patterns: for a flow column ``c``
mapped to patterns ``P``, step ``h`` of day ``d`` gives, for each ``p`` in ``P``,

    m_p(h) = mean(INP multipliers of p) * q_c(d, h) / Q_c

where ``Q_c`` is the mean flow of column ``c`` over all kept days of the window. So an
average day reproduces the model's average demand, a busier day scales it up, and the
shape of the day is the one the network saw. Patterns not mapped keep the INP's values.

Scenario sets: ``recent`` takes the last ``n`` kept days, equal weights; ``representative``
clusters the window's days with k-means (scikit-learn) and takes, per cluster, the real
day closest to its centre, weighted by the cluster's share of days. Weights sum to 1.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from sklearn.cluster import KMeans

from wdn_control.errors import ConfigError
from wdn_control.model.config import DemandColumn
from wdn_control.model.demand import DemandScenario
from wdn_control.scenarios.history import DailyProfiles


def day_patterns(profiles: DailyProfiles, k: int, mapping: Sequence[DemandColumn],
                 inp_means: Mapping[str, float], window: slice) -> dict[str, tuple[float, ...]]:
    """Multipliers of day ``k`` for every mapped pattern."""
    out = {}
    for m in mapping:
        q = profiles.values[m.column]
        ref = float(q[window].mean())
        for p in m.patterns:
            out[p] = tuple(float(v) for v in inp_means[p] * q[k] / ref)
    return out


def build_scenarios(profiles: DailyProfiles, mapping: Sequence[DemandColumn],
                    inp_means: Mapping[str, float], select: str, window_days: int,
                    n: int, seed: int = 0,
                    config: str | Path = "site config") -> tuple[DemandScenario, ...]:
    """The scenario set, heaviest (representative) or most recent (recent) first.

    Parameters
    ----------
    profiles : cleaned days.
    mapping : flow columns -> pattern ids.
    inp_means : mean multiplier of each mapped pattern in the INP.
    select : ``recent`` or ``representative``.
    window_days : how many of the latest kept days to draw from.
    n : scenarios wanted (days for ``recent``, clusters for ``representative``).
    config : the site config, named when ``n`` asks for more days than there are.

    Raises
    ------
    ConfigError
        ``[demand] scenarios`` above the clean days in the window (never cut silently).
    """
    days = len(profiles.dates)
    if days == 0:
        raise ValueError("no clean day in the history")
    lo = max(0, days - window_days)
    window = slice(lo, days)
    idx = np.arange(lo, days)
    if n > len(idx):
        src = profiles.report.file if profiles.report is not None else "the history"
        raise ConfigError(config, "demand.scenarios",
                          f"expected at most {len(idx)} (the clean days in the last "
                          f"window_days = {window_days} days of {src}: {days} clean "
                          f"day(s) in all), got {n}; lower scenarios or raise window_days")
    if select == "recent":
        pick = idx[-n:][::-1]
        w = np.full(len(pick), 1.0 / len(pick))
    elif select == "representative":
        feats = np.hstack([profiles.values[m.column][idx] / profiles.values[m.column][idx].mean()
                           for m in mapping])
        k = min(n, len(idx))
        distinct = len(np.unique(np.round(feats, 9), axis=0))
        if distinct < k:  # k-means cannot draw k representatives from fewer shapes
            src = profiles.report.file if profiles.report is not None else "the history"
            raise ConfigError(config, "demand.scenarios",
                              f"expected at most {distinct}: the {len(idx)} clean days in the "
                              f"window of {src} have only {distinct} distinct daily shape(s) "
                              f"(the same readings day after day), got {n}; lower scenarios "
                              "to that, or check the historian's export")
        km = KMeans(n_clusters=k, n_init=10, random_state=seed).fit(feats)
        pick, w = [], []
        for c in range(k):
            members = np.flatnonzero(km.labels_ == c)
            d = np.linalg.norm(feats[members] - km.cluster_centers_[c], axis=1)
            pick.append(idx[members[np.argmin(d)]])
            w.append(len(members) / len(idx))
        order = np.lexsort((-np.array(pick), -np.array(w)))  # heaviest, then most recent
        pick, w = np.array(pick)[order], np.array(w)[order]
    else:
        raise ValueError(f"unknown scenario selection {select!r}")
    return tuple(DemandScenario(profiles.dates[k], float(wt),
                                day_patterns(profiles, k, mapping, inp_means, window))
                 for k, wt in zip(pick, w))
