"""A night's window: the local hours a site's night may run (``[nightly] window_start``
and ``window_end``).

The service starts no night outside its window; a night started inside it ends at the
window's close at the latest (its deadline then, if that comes first), and publishes its
best so far. A night started by hand outside the window has its deadline alone.
"""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

from wdn_control.model.config import NightlySettings, NightWindow

DAY_S = 86400


def window_close(w: NightWindow, now: datetime) -> datetime | None:
    """When the window that ``now`` is inside closes, or None when ``now`` is outside it.

    Parameters
    ----------
    w : the window, local clock time.
    now : a time-zone-aware time, in the site's time zone.
    """
    length = (w.end_s - w.start_s) % DAY_S or DAY_S
    midnight = now.replace(hour=0, minute=0, second=0, microsecond=0, fold=0)
    for back in (0, 1):  # opened today, or yesterday and past midnight
        opens = (midnight - timedelta(days=back)).replace(tzinfo=None) + timedelta(seconds=w.start_s)
        closes = opens + timedelta(seconds=length)
        tz = now.tzinfo
        o, c = opens.replace(tzinfo=tz), closes.replace(tzinfo=tz)
        if _utc(o) <= _utc(now) < _utc(c):
            return c
    return None


def seconds_left(n: NightlySettings, now: datetime) -> float | None:
    """Seconds until the site's window closes (None: no window, or ``now`` outside it)."""
    if n.window is None:
        return None
    c = window_close(n.window, now)
    return None if c is None else (_utc(c) - _utc(now)).total_seconds()


def night_deadline_s(n: NightlySettings, now: datetime) -> float:
    """The night's deadline (s from ``now``): ``deadline_minutes``, or the window's close
    if that comes first."""
    left = seconds_left(n, now)
    return 60.0 * n.deadline_minutes if left is None else min(60.0 * n.deadline_minutes, left)


def _utc(t: datetime) -> datetime:
    return t.astimezone(timezone.utc)


__all__ = ["night_deadline_s", "seconds_left", "window_close"]
