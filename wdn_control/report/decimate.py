"""A day's series reduced to what a chart can draw, without changing the drawing.

A trace holds a sample after every hydraulic solution: at a 10-s pressure step that is
8,640 a day for every pump, sensor and tank, twice (current and optimised), and a report
that plots them all is megabytes and seconds of rendering for lines no wider than the
page. Two reductions, both pure:

- :func:`change_points` for a piecewise-constant series (a pump's 0/1): only the samples
  where the value changes, and the last. Lossless: the step drawn is the same.
- :func:`m4` for a continuous one (pressure, level): per bucket of consecutive samples,
  its first, last, lowest and highest. A line drawn through them covers the same pixels
  as the full series at a width of up to ``buckets`` pixels, and keeps every extreme.

The record (``run.json``) keeps the full trace; only what goes into a chart is reduced.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

import numpy as np

CHART_BUCKETS = 1000  # a report chart is at most ~1,000 px wide, on a screen or on paper

T = TypeVar("T")
V = TypeVar("V")


def change_points(times: Sequence[T], values: Sequence[V]) -> tuple[list[T], list[V]]:
    """The samples of a piecewise-constant series where its value changes, and its last.

    Parameters
    ----------
    times : sample times (any unit), ascending.
    values : the value held from each sample to the next.

    Returns
    -------
    The kept times and values: the first sample, each one whose value differs from the
    one before, and the last (where the series ends).
    """
    n = len(values)
    keep = [k for k in range(n) if k == 0 or k == n - 1 or values[k] != values[k - 1]]
    return [times[k] for k in keep], [values[k] for k in keep]


def m4(x: Sequence[T], y: Sequence[float | None], buckets: int = CHART_BUCKETS) -> tuple[list[T], list[float | None]]:
    """A continuous series reduced to the first, last, lowest and highest sample of each
    of ``buckets`` runs of consecutive samples (M4 aggregation), in their order.

    Parameters
    ----------
    x : sample positions, ascending.
    y : values; ``None`` (a gap) is kept with the whole bucket it falls in, so gaps are
        drawn as they are.
    buckets : the chart's width in pixels, at most; a series of up to ``4 * buckets``
        samples is returned whole.

    Returns
    -------
    The kept positions and values (at most ``4 * buckets`` samples without gaps).
    """
    n = len(y)
    if n <= 4 * buckets:
        return list(x), list(y)
    arr = np.array([np.nan if v is None else v for v in y], dtype=float)
    edges = np.linspace(0, n, buckets + 1).astype(int)
    keep: set[int] = set()
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        seg = arr[a:b]
        keep.update((int(a), int(b) - 1))
        if not np.isfinite(seg).all():
            keep.update(range(int(a), int(b)))
        else:
            keep.update((int(a) + int(np.argmin(seg)), int(a) + int(np.argmax(seg))))
    idx = sorted(keep)
    return [x[k] for k in idx], [y[k] for k in idx]
