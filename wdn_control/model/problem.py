"""Problem encoding (paper eq. 4, c1 and c2): decision vector <-> threshold rules.

The vector has ``2 tau`` coordinates: ``x[j]`` is the ON-below threshold of pair ``j``
and ``x[j + tau]`` its OFF-above threshold, pairs ordered pump by pump, period by period
(as in the site config). Every value is metres at the pump's sensor: pressure head at a
junction, level above the bottom at a tank.

c2 is ``on_below + gap <= off_above`` for every pair, with ``gap`` the pump's switching
band (``[[pumps]] min_band_m``) and at least :data:`MIN_GAP_M`: a band narrower than a
sensor's noise and a SCADA's polling would make the pump chatter.

The lead/lag order (``[[pumps]] lag_of``) is c2's kind of constraint between two pumps
of a station on one sensor: in every period ``on_below[lag] <= on_below[lead]`` and
``off_above[lag] <= off_above[lead]``, so the lag pump starts after the lead as the
level falls and stops before it as the level rises. Both are linear and checked (and
repaired) analytically, never learned.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from wdn_control.model.config import Grid, Period, PumpControl

ON, OFF = "on_below", "off_above"
# Smallest gap kept between a pair (a band of 0 still keeps it): below EPANET's 0.001
# premise tolerance the two rules could both hold.
MIN_GAP_M = 0.01
# Rounding slack of the band check: grid levels such as 5.3 - 4.8 are 0.49999999 m.
GAP_TOL_M = 1e-6


@dataclass(frozen=True)
class Coordinate:
    """One decision variable."""

    name: str  # "335/night/on_below"
    pump: str
    period: str
    kind: str  # ON or OFF
    grid: Grid


@dataclass(frozen=True)
class Threshold:
    """The ON/OFF thresholds of one pump in one period."""

    pump: str
    period: Period
    sensor: str
    on_below_m: float
    off_above_m: float
    sensor_is_tank: bool = False  # thresholds on the tank's level, not a pressure

    @property
    def quantity(self) -> str:
        """What the sensor measures: ``level`` (a tank) or ``pressure`` (a junction)."""
        return "level" if self.sensor_is_tank else "pressure"


@dataclass(frozen=True)
class ThresholdSet:
    """A full candidate: one :class:`Threshold` per pair, in space order."""

    thresholds: tuple[Threshold, ...]

    def get(self, pump: str, period: str) -> Threshold:
        for t in self.thresholds:
            if t.pump == pump and t.period.name == period:
                return t
        raise KeyError(f"{pump}/{period}")


@dataclass(frozen=True)
class _Pair:
    pump: str
    period: Period
    sensor: str
    lower: Grid
    upper: Grid
    bypass: tuple[str, ...] = ()
    sensor_is_tank: bool = False
    band: float = 0.0
    bypass_open_setting: float | None = None  # a TCV bypass's setting when open; None: OPEN


class ThresholdSpace:
    """The search space of one site.

    Parameters
    ----------
    pumps : the controlled pumps, sensors resolved.
    """

    def __init__(self, pumps: tuple[PumpControl, ...]) -> None:
        self.pairs = tuple(_Pair(p.pump, per, str(p.sensor), p.lower, p.upper, p.bypass,
                                 p.sensor_is_tank,
                                 getattr(p, "min_band_m", 0.0),
                                 getattr(p, "bypass_open_setting", None))
                           for p in pumps for per in p.periods)
        tau = len(self.pairs)
        self.tau = tau
        name = self.coordinate_name
        self.coordinates = tuple(
            [Coordinate(name(q.pump, q.period.name, ON), q.pump, q.period.name, ON, q.lower)
             for q in self.pairs]
            + [Coordinate(name(q.pump, q.period.name, OFF), q.pump, q.period.name, OFF, q.upper)
               for q in self.pairs])
        self.lower_bounds = np.array([c.grid.min_m for c in self.coordinates])
        self.upper_bounds = np.array([c.grid.max_m for c in self.coordinates])
        self.levels = tuple(c.grid.values() for c in self.coordinates)
        # per coordinate: its sensor is a tank (value is a level, written in length units)
        self.coord_is_tank = tuple(q.sensor_is_tank for q in self.pairs) * 2
        # per pair, the least off_above - on_below (m): the pump's band, at least MIN_GAP_M
        self.gaps = np.array([max(q.band, MIN_GAP_M) for q in self.pairs])
        self.order = _order(pumps, self.pairs)

    @staticmethod
    def coordinate_name(pump: str, period: str, kind: str) -> str:
        """The one naming rule of a coordinate: ``pump/period/on_below`` (or ``off_above``)."""
        return f"{pump}/{period}/{kind}"

    def vector_of(self, named: Mapping[str, float]) -> np.ndarray | None:
        """The decision vector (m) of thresholds given by coordinate name, or None when
        they do not fit this space (a coordinate missing, or ON not below OFF).

        The band is not asked of thresholds read back (deployed rules stay what they are);
        a warm start drawn from them is repaired into the band by the optimizer."""
        try:
            x = np.array([float(named[n]) for n in self.names])
        except KeyError:
            return None
        return x if self.satisfies_c2(x, band=False) else None

    @property
    def dim(self) -> int:
        return 2 * self.tau

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.coordinates)

    def satisfies_c2(self, x: np.ndarray, band: bool = True) -> bool:
        """True when ``on_below + gap <= off_above`` for every pair (``gap``: the pump's
        band, at least MIN_GAP_M) and the lead/lag order holds; with ``band=False`` only
        ``on_below < off_above`` (what any rules need, read back or given)."""
        x = np.asarray(x, dtype=float)
        d = x[self.tau:] - x[: self.tau]
        if not band:
            return bool(np.all(d > 0))
        return bool(np.all(d >= self.gaps - GAP_TOL_M)) and self.satisfies_order(x)

    def satisfies_order(self, x: np.ndarray) -> bool:
        """True when every lag pump's ON and OFF thresholds are at or below its lead's."""
        if not self.order:
            return True
        x = np.asarray(x, dtype=float)
        lag, lead = (np.array(v) for v in zip(*self.order))
        t = self.tau
        return bool(np.all(x[lag] <= x[lead] + GAP_TOL_M) and np.all(x[lag + t] <= x[lead + t] + GAP_TOL_M))

    def order_rows(self, X: np.ndarray, discrete: bool | np.ndarray) -> np.ndarray:
        """Every row of ``X`` (n, d) with the lead/lag order restored, in place: a lag
        threshold above its lead's is lowered to the highest level at or below it (its
        partner then lowered as far as the band needs; the lag's lowest pair, which the
        config check puts under every pair of the lead, where nothing else fits). Leads
        come before their lags, so a chain is ordered in one pass.

        Parameters
        ----------
        discrete : per coordinate (or for all), whether it lives on its grid.
        """
        if not self.order:
            return X
        t = self.tau
        disc = np.broadcast_to(np.asarray(discrete, dtype=bool), (self.dim,))
        for j, i in self.order:
            for c, lead in ((j, i), (j + t, i + t)):
                bad = X[:, c] > X[:, lead] + GAP_TOL_M
                if bad.any():
                    X[bad, c] = self._down(c, X[bad, lead], disc[c])
            gap = self.gaps[j]
            bad = X[:, j + t] - X[:, j] < gap - GAP_TOL_M
            if bad.any():
                X[bad, j] = self._down(j, X[bad, j + t] - gap, disc[j])
                still = X[:, j + t] - X[:, j] < gap - GAP_TOL_M
                if still.any():
                    X[still, j] = self.lower_bounds[j]
                    up = np.asarray(self.levels[j + t], float)
                    first = up[up >= self.lower_bounds[j] + gap - GAP_TOL_M]
                    X[still, j + t] = (first[0] if disc[j + t] and first.size
                                       else self.lower_bounds[j] + gap)
        return X

    def _down(self, c: int, v: np.ndarray, discrete: bool) -> np.ndarray:
        """The highest value of coordinate ``c`` at or below ``v`` (its lowest, if none)."""
        if not discrete:
            return np.maximum(v, self.lower_bounds[c])
        lv = np.asarray(self.levels[c], float)
        at = np.searchsorted(lv, v + GAP_TOL_M, side="right") - 1
        return lv[np.maximum(at, 0)]

    def band_of(self, pump: str) -> float:
        """The least ``off_above - on_below`` of a pump's pairs, m."""
        return float(max(g for q, g in zip(self.pairs, self.gaps) if q.pump == pump))

    def in_bounds(self, x: np.ndarray) -> bool:
        x = np.asarray(x, dtype=float)
        return bool(np.all(x >= self.lower_bounds - 1e-9) and np.all(x <= self.upper_bounds + 1e-9))

    def on_grid(self, x: np.ndarray) -> bool:
        return all(np.min(np.abs(lv - v)) < 1e-7 for lv, v in zip(self.levels, x))

    def to_set(self, x: np.ndarray) -> ThresholdSet:
        """Decision vector (m) -> thresholds."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.dim,):
            raise ValueError(f"expected a vector of {self.dim} thresholds, got shape {x.shape}")
        return ThresholdSet(tuple(
            Threshold(q.pump, q.period, q.sensor, float(x[j]), float(x[j + self.tau]),
                      q.sensor_is_tank)
            for j, q in enumerate(self.pairs)))

    def to_vector(self, ts: ThresholdSet) -> np.ndarray:
        """Thresholds -> decision vector (m)."""
        x = np.empty(self.dim)
        for j, q in enumerate(self.pairs):
            t = ts.get(q.pump, q.period.name)
            x[j], x[j + self.tau] = t.on_below_m, t.off_above_m
        return x

    def start_status(self, x: np.ndarray, sensor_start_m: dict[str, float],
                     today_on: dict[str, bool], clock_s: int = 0) -> dict[str, bool]:
        """Each controlled pump's status at the start of the day (True: ON), and its bypass's.

        EPANET evaluates rules only after the first hydraulic step, so the learned rules
        decide the status at 00:00 here, as they would with the sensor's value then: ON
        below the lower threshold of the period in force, OFF above the upper one, and in
        between (the hysteresis band) today's status at that moment. A bypass starts in
        the state its pump's rules give it (closed while the pump runs).

        Parameters
        ----------
        x : the thresholds (m).
        sensor_start_m : each sensor's value at the start under today's control (m).
        today_on : each controlled pump's status at the start under today's control.
        clock_s : clock time of the start of the simulation (s after midnight).
        """
        x = np.asarray(x, dtype=float)
        out: dict[str, bool] = {}
        for j, q in enumerate(self.pairs):
            if q.pump in out or not q.period.contains(clock_s):
                continue
            v = sensor_start_m.get(q.sensor)
            on = today_on.get(q.pump, False)
            if v is not None and v < x[j]:
                on = True
            elif v is not None and v > x[j + self.tau]:
                on = False
            out[q.pump] = on
            for b in q.bypass:
                out[b] = not on
        return out

    def midpoint(self) -> np.ndarray:
        """A valid point in the middle of the box (on the grid), used for templates."""
        x = np.array([lv[len(lv) // 2] for lv in self.levels])
        return self.repair(x, discrete=True)

    def repair(self, x: np.ndarray, discrete: bool) -> np.ndarray:
        """Map a point of the box onto the grid (discrete) and make it satisfy c2.

        A violating pair is moved apart the least: the upper threshold is raised to the
        first level at least the band above the lower one when it can be, otherwise the
        lower one is lowered. Config validation guarantees that some valid pair exists for
        every pump (the lowest ON level plus the band is at most the highest OFF level).
        """
        return self.repair_rows(np.asarray(x, dtype=float)[None, :], discrete)[0]

    def repair_rows(self, X: np.ndarray, discrete: bool) -> np.ndarray:
        """:meth:`repair` of every row of ``X`` (n, d) at once (the trust region repairs
        1,000 candidates per ask)."""
        X = np.clip(np.atleast_2d(np.asarray(X, dtype=float)), self.lower_bounds, self.upper_bounds)
        if discrete:  # the nearest level (the first of two as near)
            for i, lv in enumerate(self.levels):
                X[:, i] = lv[np.abs(lv[None, :] - X[:, i:i + 1]).argmin(axis=1)]
        tau = self.tau
        for j in range(tau):
            lo, gap = X[:, j], self.gaps[j]
            bad = np.flatnonzero(X[:, j + tau] - lo < gap - GAP_TOL_M)
            if bad.size == 0:
                continue
            up_lv, lo_lv = self.levels[j + tau], self.levels[j]
            if discrete:  # levels ascend: the first level a band above, else the top pair
                at = np.searchsorted(up_lv, lo[bad] + gap - GAP_TOL_M, side="left")
                fits = at < up_lv.size
                X[bad[fits], j + tau] = up_lv[at[fits]]
                top = bad[~fits]
                X[top, j] = lo_lv[lo_lv <= up_lv[-1] - gap + GAP_TOL_M][-1]
                X[top, j + tau] = up_lv[-1]
            else:
                fits = lo[bad] + gap <= self.upper_bounds[j + tau]
                X[bad[fits], j + tau] = lo[bad[fits]] + gap
                top = bad[~fits]
                X[top, j + tau] = self.upper_bounds[j + tau]
                X[top, j] = X[top, j + tau] - gap
        return self.order_rows(X, discrete)


def _order(pumps: tuple[PumpControl, ...], pairs: tuple[_Pair, ...]) -> tuple[tuple[int, int], ...]:
    """The lead/lag order as (lag pair, lead pair) index pairs of the same period, a lead
    before its lags (a chain's pumps by their distance from its lead)."""
    lead_of = {p.pump: p.lag_of for p in pumps if getattr(p, "lag_of", None)}
    index = {(q.pump, q.period.name): j for j, q in enumerate(pairs)}

    def depth(pump: str) -> int:
        d = 0
        while pump in lead_of and d <= len(lead_of):
            pump, d = lead_of[pump], d + 1
        return d

    out = [(depth(q.pump), j, index[(lead_of[q.pump], q.period.name)])
           for j, q in enumerate(pairs)
           if q.pump in lead_of and (lead_of[q.pump], q.period.name) in index]
    return tuple((j, i) for _, j, i in sorted(out))
