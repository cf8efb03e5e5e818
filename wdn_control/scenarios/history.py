"""Historical demand from a SCADA historian CSV -> cleaned daily profiles (pandas).

Steps, in order (each counted in the cleaning report):

1. read the CSV; the timestamp column is parsed as given: with a UTC offset it is
   converted to the site's time zone, without one it is local time in the site's zone
   (the repeated hour of a fall-back day is told apart by order, the missing hour of a
   spring-forward day cannot occur);
2. duplicated timestamps: the first value is kept;
3. NaN, negative values and spikes (above ``spike_factor`` x the column's median over
   the whole file) are removed;
4. each flow column is averaged onto the network's pattern step by *local wall-clock*
   time, so that a 23-hour day has one empty step (filled as a gap) and a 25-hour day
   averages its repeated hour;
5. gaps of up to ``max_gap_hours`` are interpolated linearly; a day with a longer gap, or
   with no data at its start or end, is dropped with its reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from wdn_control.errors import InputError
from wdn_control.fileio import read_csv_text


@dataclass(frozen=True)
class DayNote:
    """What happened to one local calendar day."""

    date: str
    kept: bool
    reason: str


@dataclass(frozen=True)
class CleaningReport:
    """Counts and per-day verdicts of the cleaning."""

    file: str
    rows: int
    duplicates: int
    missing: int
    negative: int
    spikes: int
    interpolated_steps: int
    days: tuple[DayNote, ...]

    @property
    def kept(self) -> tuple[str, ...]:
        return tuple(d.date for d in self.days if d.kept)

    @property
    def dropped(self) -> tuple[DayNote, ...]:
        return tuple(d for d in self.days if not d.kept)


@dataclass(frozen=True)
class DailyProfiles:
    """Cleaned days: ``values[column]`` is (days, steps) of flow in the CSV's unit."""

    dates: tuple[str, ...]
    step_s: int
    values: dict[str, np.ndarray] = field(repr=False)
    report: CleaningReport = field(repr=False, default=None)  # type: ignore[assignment]

    def head(self, n: int) -> "DailyProfiles":
        """The first ``n`` days (a history cut at a date), same cleaning report."""
        return DailyProfiles(self.dates[:n], self.step_s, {k: v[:n] for k, v in self.values.items()},
                             self.report)


def read_history(path: str | Path, timestamp: str, columns: list[str], timezone: str,
                 step_s: int, max_gap_hours: float = 2.0,
                 spike_factor: float = 4.0) -> DailyProfiles:
    """Read and clean a historian export.

    Parameters
    ----------
    path : the CSV file.
    timestamp : name of the timestamp column.
    columns : the flow columns to use.
    timezone : the site's IANA time zone (``Europe/Rome``) or ``UTC``.
    step_s : the network's pattern step, s (a divisor of 24 h).
    max_gap_hours : longest gap that is interpolated.
    spike_factor : a value above this multiple of the column's median is a spike.

    Raises
    ------
    InputError
        naming the file, the row (1 = first data row) and the column.
    """
    path = Path(path)
    raw = read_csv_text(path, "history file")
    for c in [timestamp, *columns]:
        if c not in raw.columns:
            raise InputError(f"{path}: missing column {c!r}; the file has: {', '.join(raw.columns)}")
    ts = _timestamps(path, raw[timestamp], timezone)
    data = pd.DataFrame(index=ts)
    n_missing = n_neg = 0
    for c in columns:
        text = raw[c].str.strip()
        v = pd.to_numeric(text.replace("", np.nan), errors="coerce")
        bad = v.isna() & (text != "") & ~text.str.lower().isin(["nan", "na", "null"])
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0]) + 1
            raise InputError(f"{path}: row {row}, column {c!r}: expected a number, got "
                             f"{raw[c].iloc[row - 1]!r}")
        data[c] = v.to_numpy()
        n_missing += int(v.isna().sum())
        n_neg += int((v < 0).sum())
    dup = data.index.duplicated(keep="first")
    data = data[~dup].sort_index()
    data = data.where(data >= 0)
    local = data.index.tz_convert(timezone)
    spikes = 0
    for c in columns:
        # a daily peak is under twice the median flow; a reading at 4x it is a fault
        spike = data[c] > spike_factor * data[c].median()
        spikes += int(spike.sum())
        data.loc[spike, c] = np.nan
    # wall-clock resampling: a 25-h day averages its repeated hour, a 23-h day has a hole
    wall = data.copy()
    wall.index = local.tz_localize(None)
    step = pd.Timedelta(seconds=step_s)
    grid = wall.resample(step).mean()
    first, last = grid.index.min().normalize(), grid.index.max().normalize() + pd.Timedelta(days=1)
    grid = grid.reindex(pd.date_range(first, last - step, freq=step))
    limit = int(np.floor(max_gap_hours * 3600 / step_s))
    filled = grid.interpolate(method="linear", limit_area="inside")
    filled = filled.where(~_long_gaps(grid, limit))  # long gaps stay empty: their day goes
    interpolated = int((grid.isna() & filled.notna()).sum().sum())
    per_day = int(86400 // step_s)
    notes, keep_dates, vals = [], [], {c: [] for c in columns}
    for day, block in filled.groupby(filled.index.normalize()):
        date = day.strftime("%Y-%m-%d")
        if len(block) != per_day:
            notes.append(DayNote(date, False, "incomplete day"))
            continue
        holes = block.isna().any(axis=1)
        if holes.any():
            raw_block = grid.loc[block.index]
            gap = _longest_run(raw_block.isna().any(axis=1).to_numpy()) * step_s / 3600
            reason = (f"gap of {gap:g} h (longer than {max_gap_hours:g} h)" if gap > max_gap_hours
                      else "no data before or after a short gap (start or end of the record)")
            notes.append(DayNote(date, False, reason))
            continue
        notes.append(DayNote(date, True, _kept_note(local, day)))
        keep_dates.append(date)
        for c in columns:
            vals[c].append(block[c].to_numpy())
    report = CleaningReport(str(path), len(raw), int(dup.sum()), n_missing, n_neg, spikes,
                            interpolated, tuple(notes))
    values = {c: np.array(v).reshape(len(keep_dates), per_day) for c, v in vals.items()}
    return DailyProfiles(tuple(keep_dates), step_s, values, report)


def _kept_note(local: pd.DatetimeIndex, day: pd.Timestamp) -> str:
    """'23-h day (DST)' / '25-h day (DST)' for clock-change days, else ''."""
    tz = local.tz
    start = pd.Timestamp(day).tz_localize(tz)
    end = (pd.Timestamp(day) + pd.Timedelta(days=1)).tz_localize(tz)
    hours = (end - start).total_seconds() / 3600
    return f"{hours:g}-h day (DST change)" if hours != 24 else ""


def _long_gaps(grid: pd.DataFrame, limit: int) -> pd.DataFrame:
    """True on every step of a run of more than ``limit`` missing steps."""
    out = pd.DataFrame(False, index=grid.index, columns=grid.columns)
    for c in grid.columns:
        na = grid[c].isna()
        run_id = (~na).cumsum()
        length = na.groupby(run_id).transform("sum")
        out[c] = na & (length > limit)
    return out


def _longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best


def _timestamps(path: Path, col: pd.Series, timezone: str) -> pd.DatetimeIndex:
    """Parse a timestamp column; local times without offsets are in ``timezone``."""
    s = col.str.strip()
    has_offset = s.str.contains(r"(?:Z|[+-]\d\d:?\d\d)$", regex=True)
    if has_offset.any() and not has_offset.all():
        row = int(np.flatnonzero(~has_offset.to_numpy())[0]) + 1
        raise InputError(f"{path}: row {row}, column {col.name!r}: some timestamps carry a UTC "
                         "offset and some do not; expected one convention for the whole file")
    try:
        if has_offset.all():
            ts = pd.to_datetime(s, utc=True, format="ISO8601")
        else:
            naive = pd.to_datetime(s, format="ISO8601")
            ts = naive.dt.tz_localize(timezone, ambiguous="infer", nonexistent="NaT")
    except (ValueError, TypeError) as exc:
        for i, v in enumerate(s, 1):
            try:
                pd.Timestamp(v)
            except (ValueError, TypeError):
                raise InputError(f"{path}: row {i}, column {col.name!r}: cannot read the "
                                 f"timestamp {v!r}; expected ISO 8601 (2026-03-29 02:00)") from None
        raise InputError(f"{path}: column {col.name!r}: timestamps do not fit time zone "
                         f"{timezone}: {exc}") from None
    if ts.isna().any():
        row = int(np.flatnonzero(ts.isna().to_numpy())[0]) + 1
        raise InputError(f"{path}: row {row}, column {col.name!r}: {s.iloc[row - 1]!r} does "
                         f"not exist in time zone {timezone} (skipped by a clock change)")
    return pd.DatetimeIndex(ts)
