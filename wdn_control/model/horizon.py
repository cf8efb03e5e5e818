"""How many consecutive days a candidate is evaluated over (``[objective] days``)."""

from __future__ import annotations

import math
from collections.abc import Collection

from wdn_control.model.config import MAX_HORIZON_DAYS, SiteConfig
from wdn_control.model.network import NetworkInfo
from wdn_control.model.tariff import DAY_S


def longest_pattern(info: NetworkInfo, mapped: Collection[str] = ()) -> tuple[str, int]:
    """The longest demand pattern that a history does not replace (not in ``mapped``):
    its id and length (s); ``("", 0)`` when there is none."""
    left = [(s, pid) for pid, s in info.demand_pattern_s.items() if pid not in mapped]
    if not left:
        return "", 0
    s, pid = max(left)
    return pid, s


def auto_days(info: NetworkInfo, mapped: Collection[str] = ()) -> int:
    """The days the longest demand pattern not in ``mapped`` covers (a 168-h pattern: 7),
    at most :data:`~wdn_control.model.config.MAX_HORIZON_DAYS`; 1 for daily patterns."""
    longest = longest_pattern(info, mapped)[1]
    if longest <= DAY_S:
        return 1
    return min(MAX_HORIZON_DAYS, math.ceil(longest / DAY_S))


def mapped_patterns(cfg: SiteConfig) -> frozenset[str]:
    """The demand patterns the site's history drives."""
    return frozenset(p for c in cfg.demand.columns for p in c.patterns) if cfg.demand else frozenset()


def horizon_days(cfg: SiteConfig, info: NetworkInfo) -> int:
    """The objective's days: ``[objective] days``, else :func:`auto_days` of the patterns
    the history does not drive.

    A weekly pattern optimised on its first day alone gives rules that the multi-day check
    then judges on a week they were never asked about: the objective is the horizon."""
    if cfg.objective.days is not None:
        return cfg.objective.days
    return auto_days(info, mapped_patterns(cfg))


__all__ = ["auto_days", "horizon_days", "longest_pattern", "mapped_patterns"]
