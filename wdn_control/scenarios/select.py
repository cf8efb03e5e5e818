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
With ``[objective] days`` above one, a scenario is a run of that many consecutive clean
days instead of one day, drawn the same two ways.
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


def runs_of(dates: Sequence[str], lo: int, days: int) -> np.ndarray:
    """The indices ``k >= lo`` where ``days`` consecutive calendar days start among the
    clean ``dates`` (ISO): ``dates[k:k + days]`` has no day missing."""
    d = np.array([np.datetime64(x, "D") for x in dates])
    ok = [k for k in range(lo, len(d) - days + 1)
          if (d[k + days - 1] - d[k]).astype(int) == days - 1]
    return np.array(ok, dtype=int)


def most_scenarios(profiles: DailyProfiles, mapping: Sequence[DemandColumn], select: str,
                   window_days: int, days: int = 1) -> int:
    """The most scenarios :func:`build_scenarios` can draw from these days with these
    settings (0: none; ``[demand] scenarios`` above it is refused there)."""
    total = len(profiles.dates)
    lo = max(0, total - window_days)
    if total == 0:
        return 0
    if days == 1:
        starts = np.arange(lo, total)
    else:
        starts = runs_of(profiles.dates, lo, days)
    if len(starts) == 0:
        return 0
    if select == "recent":
        if days == 1:
            return len(starts)
        pick: list[int] = []
        for k in starts[::-1]:  # as _runs takes them: the latest first, none overlapping
            if not pick or k + days <= pick[-1]:
                pick.append(int(k))
        return len(pick)
    window = slice(lo, total)
    if days == 1:
        feats = np.hstack([profiles.values[m.column][starts] / profiles.values[m.column][starts].mean()
                           for m in mapping])
    else:
        feats = np.hstack([np.hstack([profiles.values[m.column][starts + j] for j in range(days)])
                           / profiles.values[m.column][window].mean() for m in mapping])
    return min(len(starts), len(np.unique(np.round(feats, 9), axis=0)))


def build_scenarios(profiles: DailyProfiles, mapping: Sequence[DemandColumn],
                    inp_means: Mapping[str, float], select: str, window_days: int,
                    n: int, seed: int = 0,
                    config: str | Path = "site config", days: int = 1) -> tuple[DemandScenario, ...]:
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
    days : the days of one scenario: with several, a scenario is a run of that many
        consecutive clean days (``[objective] days``), its patterns the days end to end;
        ``recent`` takes the latest runs that do not overlap, ``representative`` clusters
        every run in the window (each a vector of its days).

    Raises
    ------
    ConfigError
        ``[demand] scenarios`` above the clean days in the window (never cut silently).
    """
    if days > 1:
        return _runs(profiles, mapping, inp_means, select, window_days, n, seed, config, days)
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


def _runs(profiles: DailyProfiles, mapping: Sequence[DemandColumn], inp_means: Mapping[str, float],
          select: str, window_days: int, n: int, seed: int, config: str | Path,
          days: int) -> tuple[DemandScenario, ...]:
    """Scenarios of ``days`` consecutive clean days each (see :func:`build_scenarios`)."""
    total = len(profiles.dates)
    if total == 0:
        raise ValueError("no clean day in the history")
    lo = max(0, total - window_days)
    window = slice(lo, total)
    starts = runs_of(profiles.dates, lo, days)
    src = profiles.report.file if profiles.report is not None else "the history"
    if len(starts) == 0:  # "at most 0 scenarios" would ask for what cannot be given
        longest = max((d for d in range(days - 1, 0, -1) if len(runs_of(profiles.dates, lo, d))), default=1)
        raise ConfigError(config, "objective.days",
                          f"no run of {days} consecutive clean days in the last window_days = "
                          f"{window_days} days of {src} ({total - lo} clean day(s) there, the "
                          f"longest run {longest}); expected at most {longest}, got {days}: lower "
                          "[objective] days or raise window_days")
    if select == "recent":
        pick: list[int] = []
        for k in starts[::-1]:  # the latest runs first, none overlapping the one after it
            if not pick or k + days <= pick[-1]:
                pick.append(int(k))
        if len(pick) < n:
            raise ConfigError(config, "demand.scenarios",
                              f"expected at most {len(pick)} (the runs of {days} consecutive clean "
                              f"days, [objective] days, that do not overlap in the last window_days "
                              f"= {window_days} days of {src}), got {n}; lower scenarios, raise "
                              "window_days or lower [objective] days")
        pick = pick[:n]
        w = [1.0 / n] * n
    elif select == "representative":
        if len(starts) < n:
            raise ConfigError(config, "demand.scenarios",
                              f"expected at most {len(starts)} (the runs of {days} consecutive "
                              f"clean days, [objective] days, in the last window_days = "
                              f"{window_days} days of {src}), got {n}; lower scenarios, raise "
                              "window_days or lower [objective] days")
        feats = np.hstack([np.hstack([profiles.values[m.column][starts + j] for j in range(days)])
                           / profiles.values[m.column][window].mean() for m in mapping])
        distinct = len(np.unique(np.round(feats, 9), axis=0))
        if distinct < n:
            raise ConfigError(config, "demand.scenarios",
                              f"expected at most {distinct}: the runs of {days} clean days in "
                              f"the window of {src} have only {distinct} distinct shape(s), got "
                              f"{n}; lower scenarios to that, or check the historian's export")
        km = KMeans(n_clusters=n, n_init=10, random_state=seed).fit(feats)
        pick, w = [], []
        for c in range(n):
            members = np.flatnonzero(km.labels_ == c)
            dist = np.linalg.norm(feats[members] - km.cluster_centers_[c], axis=1)
            pick.append(int(starts[members[np.argmin(dist)]]))
            w.append(len(members) / len(starts))
        order = np.lexsort((-np.array(pick), -np.array(w)))  # heaviest, then most recent
        pick, w = [pick[i] for i in order], [w[i] for i in order]
    else:
        raise ValueError(f"unknown scenario selection {select!r}")
    out = []
    for k, wt in zip(pick, w):
        per_day = [day_patterns(profiles, k + j, mapping, inp_means, window) for j in range(days)]
        pats = {p: tuple(v for d in per_day for v in d[p]) for p in per_day[0]}
        name = f"{profiles.dates[k]}..{profiles.dates[k + days - 1]}"
        out.append(DemandScenario(name, float(wt), pats))
    return tuple(out)
