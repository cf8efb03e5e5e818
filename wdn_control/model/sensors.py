"""Threshold grids for a pump's sensor, from the range it covers (metres).

A grid is what the optimizer may set a threshold to: the sensor's resolution is its
step. A tank's grid spans its operating range (minimum to maximum level); a junction's
spans what it sees under today's control, widened so that thresholds can move both ways.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wdn_control.model.config import Grid
from wdn_control.model.config.pumps import MAX_GRID_LEVELS

FINE_STEP_M = 0.1  # resolution for a sensor that moves up to COARSE_SPAN_M
COARSE_STEP_M = 0.5
COARSE_SPAN_M = 10.0
MIN_SPAN_M = 0.5  # a sensor that hardly moves still gets a grid this wide


@dataclass(frozen=True)
class GridProposal:
    """Lower (switch ON below) and upper (switch OFF above) grids, and why."""

    lower: Grid
    upper: Grid
    why: str


NICE_STEPS_M = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)


def resolution(span_m: float) -> float:
    """The grid step for a sensor whose values span ``span_m`` metres: a sensor's
    resolution, coarser where a grid at it would hold more levels than a site may
    (:data:`~wdn_control.model.config.pumps.MAX_GRID_LEVELS`; a tank modelled 5000 m
    deep, as one of WNTR's test networks is)."""
    return fit_step(span_m, COARSE_STEP_M if span_m > COARSE_SPAN_M else FINE_STEP_M)


def fit_step(span_m: float, step_m: float) -> float:
    """``step_m``, or the next of :data:`NICE_STEPS_M` at which a grid over ``span_m``
    (plus a level at each end) holds at most a tenth of ``MAX_GRID_LEVELS`` levels: room
    for the grid's widening and for the search, which holds every level."""
    for s in (step_m, *[n for n in NICE_STEPS_M if n > step_m]):
        if span_m / s + 3 <= MAX_GRID_LEVELS // 10:
            return s
    return max(step_m, span_m / (MAX_GRID_LEVELS // 10 - 3))


def through(lo: float, hi: float, step: float, value: float, outward: bool = False) -> Grid:
    """A grid of ``step`` whose levels include ``value``, spanning ``lo`` to ``hi``.

    The levels lie inside ``[lo, hi]`` or, with ``outward``, cover it (never below 0);
    ``value`` is always one of them. Today's thresholds are seldom on a lattice from 0
    (Net6's are whole tenths of a foot): a grid through them keeps today's control a point
    of the space, on the grid, so that the optimizer's repair leaves it as it is.

    Parameters
    ----------
    lo, hi : the range to span, m.
    step : the grid step, m.
    value : the level the grid passes through, m.
    outward : cover ``[lo, hi]`` (a junction) rather than stay inside it (a tank).
    """
    lo, hi = min(lo, value), max(hi, value)
    if outward:
        below = int(np.ceil((value - max(lo, 0.0)) / step - 1e-9))
        if value - below * step < -1e-9:  # never below 0 m
            below -= 1
        above = int(np.ceil((hi - value) / step - 1e-9))
    else:
        below = int(np.floor((value - lo) / step + 1e-9))
        above = int(np.floor((hi - value) / step + 1e-9))
    if below + above == 0:
        above = 1
    a = value - below * step
    return Grid(round(a, 9), round(a + (below + above) * step, 9), step)


def _snap(lo: float, hi: float, step: float) -> Grid:
    lo = float(np.floor(max(lo, 0.0) / step + 1e-9) * step)
    hi = float(np.ceil(hi / step - 1e-9) * step)
    hi = max(hi, lo + step)
    return Grid(round(lo, 3), round(hi, 3), step)


def tank_grids(min_level_m: float, max_level_m: float,
               today: tuple[float, ...] = (),
               pair: tuple[float, float] | None = None) -> GridProposal:
    """Both grids over a tank's operating range, its minimum to its maximum level.

    The grid lies inside the range (a level below the minimum or above the maximum is
    never reached) at a level sensor's resolution, 0.1 m. With ``pair``, the lower grid
    passes through today's ON level and the upper one through today's OFF level
    (:func:`through`), so today's control is a point of the space.

    Parameters
    ----------
    min_level_m, max_level_m : the tank's levels above its bottom, m.
    today : thresholds today's control uses on this tank (kept inside the grids; one
        beyond the tank's range is never reached and widens nothing).
    pair : the pump's own ON-below and OFF-above levels today, m; a level beyond the
        tank's range is taken as :func:`reachable_pair` moves it.
    """
    inside = tuple(min(max(v, min_level_m), max_level_m) for v in today)
    step = fit_step(max_level_m - min_level_m, FINE_STEP_M)
    pair = reachable_pair(pair, min_level_m, max_level_m, step) if pair is not None else None
    lo, hi = min((min_level_m, *inside, *(pair or ()))), max((max_level_m, *inside, *(pair or ())))
    why = (f"the tank's operating range {min_level_m:.2f}-{max_level_m:.2f} m (its minimum to "
           f"maximum level), step {step:g} m")
    if pair is not None:
        return GridProposal(through(lo, hi, step, pair[0]), through(lo, hi, step, pair[1]),
                            why + f", through today's ON {pair[0]:.4g} m and OFF {pair[1]:.4g} m")
    a = float(np.ceil(lo / step - 1e-6) * step)  # within a micro-step: on the level
    b = max(float(np.floor(hi / step + 1e-6) * step), a + step)
    g = Grid(round(a, 3), round(b, 3), step)
    return GridProposal(g, g, why)


def reachable_pair(pair: tuple[float, float], min_level_m: float, max_level_m: float,
                   step_m: float) -> tuple[float, float]:
    """Today's ON-below and OFF-above tank levels, each moved by whole grid steps to just
    past the tank's range where it lies beyond it (m).

    A tank's level stays within its minimum and maximum (EPANET closes the links that would
    take it past them), so an OFF level above the maximum is never reached, and neither is
    an ON level below the minimum: the level one step or less beyond the edge acts the
    same and keeps the grid, and what an operator reads of it, at the tank's own range.
    A pair whose ON level lies above the maximum (the pump runs whatever the level) is
    returned as it is.

    Parameters
    ----------
    pair : (ON below, OFF above), m above the tank's bottom.
    min_level_m, max_level_m : the tank's range, m.
    step_m : the grid step, m.
    """
    on, off = pair
    if on >= max_level_m or off <= min_level_m:
        return pair
    if off > max_level_m:
        off -= (np.ceil((off - max_level_m) / step_m - 1e-9) - 1) * step_m
    if on < min_level_m:
        on += (np.ceil((min_level_m - on) / step_m - 1e-9) - 1) * step_m
    return (round(float(on), 9), round(float(off), 9))


def junction_grids(p_min_m: float, p_max_m: float, today: tuple[float, ...] = (),
                   pair: tuple[float, float] | None = None) -> GridProposal:
    """Grids around the pressure range a junction sees today.

    The lower grid runs from half the span below today's minimum to the middle of the
    range, the upper grid from the middle to half the span above today's maximum, so
    thresholds can both tighten and widen today's band. ``today``'s thresholds are kept
    inside; with ``pair`` (the pump's own ON-below and OFF-above pressures today) the
    lower grid passes through the first and the upper grid through the second.
    """
    lo, hi = float(p_min_m), float(p_max_m)
    span = max(hi - lo, MIN_SPAN_M)
    step = resolution(span)
    mid = 0.5 * (lo + hi)
    why = (f"today's range {lo:.2f}-{hi:.2f} m widened by half its span ({span:.2f} m), "
           f"step {step:g} m")
    if pair is not None:
        on, off = pair
        lower = through(min(lo - 0.5 * span, on), max(mid, on), step, on, outward=True)
        upper = through(min(mid, off), max(hi + 0.5 * span, off), step, off, outward=True)
        return GridProposal(lower, upper, why + f", through today's ON {on:.4g} m and OFF "
                                               f"{off:.4g} m")
    lower = _snap(min([lo - 0.5 * span, *today]), max([mid, *[t for t in today if t < mid]]), step)
    upper = _snap(min([mid, *[t for t in today if t >= mid]]), max([hi + 0.5 * span, *today]), step)
    return GridProposal(lower, upper, why)


def beside_tank_grids(min_level_m: float, max_level_m: float, offset_m: float,
                      today_range_m: tuple[float, float],
                      today: tuple[float, ...] = ()) -> GridProposal:
    """Grids for a junction beside a tank: the tank's operating range seen at the junction.

    Parameters
    ----------
    min_level_m, max_level_m : the tank's levels above its bottom, m.
    offset_m : the junction's pressure less the tank's level under today's control (median), m.
    today_range_m : the junction's pressure range today (kept inside the grids), m.
    today : today's thresholds on the tank's level (shifted by the offset, kept inside).
    """
    shifted = tuple(v + offset_m for v in today)
    lo = min(min_level_m + offset_m, today_range_m[0], *shifted)
    hi = max(max_level_m + offset_m, today_range_m[1], *shifted)
    g = tank_grids(max(lo, 0.0), hi)
    return GridProposal(g.lower, g.upper,
                        f"the tank's operating range {min_level_m:.2f}-{max_level_m:.2f} m seen at "
                        f"the junction (pressure = level {offset_m:+.2f} m today), and today's "
                        f"range {today_range_m[0]:.2f}-{today_range_m[1]:.2f} m, step "
                        f"{g.lower.step_m:g} m")
