"""Historical demand from a SCADA historian CSV -> cleaned daily profiles (pandas).

Steps, in order (each counted in the cleaning report):

1. read the CSV: the separator (``,``, ``;``, tab, ``|``), the decimal mark and the
   thousands separator are detected unless ``[demand]`` sets them; missing-value tokens
   (:data:`NA_TOKENS` and ``na_values``) are empty values; the timestamp column is ISO
   8601 unless ``date_format`` (strftime) or ``dayfirst`` says otherwise; with a UTC
   offset it is converted to the site's time zone, without one it is local time in the
   site's zone (the repeated hour of a fall-back day is told apart by order: first
   summer time, then winter time; the missing hour of a spring-forward day cannot occur);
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

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from wdn_control.errors import InputError
from wdn_control.fileio import check_columns_once, detect_delimiter, read_csv_text
from wdn_control.model.config import DELIMITERS, DemandSettings

# tokens a historian writes for "no value" (compared case-insensitively, after stripping)
NA_TOKENS = ("", "n/a", "#n/a", "na", "-", "--", "null", "nan", "none")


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
    format: str = ""  # how the file was read: separator, decimal mark, dates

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


@dataclass(frozen=True)
class CsvFormat:
    """How a historian CSV is written (None: detected)."""

    delimiter: str | None = None
    decimal: str | None = None
    thousands: str | None = None
    date_format: str | None = None
    dayfirst: bool = False
    na_values: tuple[str, ...] = ()


def read_site_history(d: DemandSettings, step_s: int) -> "DailyProfiles":
    """The site's history as its ``[demand]`` table describes it."""
    fmt = CsvFormat(d.delimiter, d.decimal, d.thousands, d.date_format, d.dayfirst, d.na_values)
    return read_history(d.history, d.timestamp, [c.column for c in d.columns], d.timezone,
                        step_s, d.max_gap_hours, d.spike_factor, fmt=fmt)


def read_history(path: str | Path, timestamp: str, columns: list[str], timezone: str,
                 step_s: int, max_gap_hours: float = 2.0,
                 spike_factor: float = 4.0, fmt: CsvFormat | None = None) -> DailyProfiles:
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
    fmt : separator, decimal mark, thousands, date format, missing-value tokens.

    Raises
    ------
    InputError
        naming the file, the row (1 = first data row), the column and the ``[demand]``
        key that fixes it.
    """
    path = Path(path)
    fmt = fmt or CsvFormat()
    sep = fmt.delimiter or detect_delimiter(path)
    raw = read_csv_text(path, "history file", sep=sep)
    for c in [timestamp, *columns]:
        if c not in raw.columns:
            raise InputError(_missing_column(path, c, raw.columns, sep, fmt.delimiter is not None))
    check_columns_once(path, raw, [timestamp, *columns])
    if len(raw) == 0:
        raise InputError(f"{path}: the history has a header and no readings; expected rows "
                         f"of {timestamp} and {', '.join(columns)} under it ([demand] history)")
    na = {t.lower() for t in NA_TOKENS} | {t.strip().lower() for t in fmt.na_values}
    texts = {c: raw[c].str.strip() for c in columns}
    dec, th = _number_format(path, texts, na, fmt, sep)
    ts = _timestamps(path, raw[timestamp], timezone, fmt)
    data = pd.DataFrame(index=ts)
    n_missing = n_neg = 0
    for c in columns:
        v = _numbers(path, c, texts[c], na, dec, th)
        data[c] = v.to_numpy()
        n_missing += int(v.isna().sum())
        n_neg += int((v < 0).sum())
    described = (f"separator {DELIMITERS.get(sep, repr(sep))} ({sep!r}), decimal mark {dec!r}"
                 + (f", thousands {th!r}" if th else "")
                 + (f", dates {fmt.date_format}" if fmt.date_format
                    else ", dates day first" if fmt.dayfirst else ", dates ISO 8601"))
    for c in columns:  # a column with no usable flow has no demand shape to learn from
        v = data[c].dropna()
        if len(v) and (v == 0).all():
            raise InputError(f"{path}: column {c!r}: every reading is zero; expected the "
                             "metered flow (check [demand] columns names the flow column)")
        if len(v) and (v < 0).all():
            raise InputError(f"{path}: column {c!r}: every reading is negative ({len(v)} of "
                             f"{len(v)}); expected flows >= 0 (a sign convention of the "
                             "historian? export the flow into the network as positive)")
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
                            interpolated, tuple(notes), described)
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


def _missing_column(path: Path, col: str, have: Sequence[str], sep: str, sep_set: bool) -> str:
    msg = f"{path}: missing column {col!r}; the file has: {', '.join(map(repr, have))}"
    if len(have) == 1:
        other = [s for s in DELIMITERS if s != sep and s in have[0]]
        if other:
            return (msg + f"; its header looks separated by {other[0]!r}: set "
                    f"[demand] delimiter = {other[0]!r}" + ("" if sep_set else " (not detected)"))
    return msg + "; set [demand] timestamp or the columns' column to the file's names"


_DEC_COMMA = re.compile(r"^[-+]?\d+,\d+$")
_DEC_DOT = re.compile(r"^[-+]?\d*\.\d+$")
_GROUPED = {(".", ","): re.compile(r"^[-+]?\d{1,3}(?:,\d{3})+(?:\.\d*)?$"),
            (",", "."): re.compile(r"^[-+]?\d{1,3}(?:\.\d{3})+(?:,\d*)?$")}


def _number_format(path: Path, texts: dict[str, pd.Series], na: set[str], fmt: CsvFormat,
                   sep: str) -> tuple[str, str]:
    """The decimal mark and thousands separator: as set, or from the values.

    A value with both marks (``1.234,5``) says which is which; otherwise a comma with
    digits on both sides and no dot anywhere is a decimal comma (a ``;`` export).
    """
    vals = pd.concat(list(texts.values()))
    vals = vals[~vals.str.lower().isin(na)]
    dec = fmt.decimal
    if dec is None:
        both = vals[vals.str.contains(".", regex=False) & vals.str.contains(",", regex=False)]
        if len(both):
            v = both.iloc[0]
            dec = "," if v.rfind(",") > v.rfind(".") else "."
        elif sep != "," and vals.str.match(_DEC_COMMA).any() and not vals.str.contains(".", regex=False).any():
            dec = ","
        else:
            dec = "."
    th = fmt.thousands
    if th is None:
        other = "," if dec == "." else "."
        th = other if vals.str.match(_GROUPED[(dec, other)]).any() and sep != other else ""
    return dec, th


def _numbers(path: Path, col: str, text: pd.Series, na: set[str], dec: str, th: str) -> pd.Series:
    """Flow values: missing tokens -> NaN, thousands removed, decimal mark -> '.'."""
    missing = text.str.lower().isin(na)
    t = text.where(~missing, "")
    if th:
        t = t.str.replace(th, "", regex=False)
    if dec != ".":
        t = t.str.replace(".", "\x00", regex=False).str.replace(dec, ".", regex=False)
    v = pd.to_numeric(t.replace("", np.nan), errors="coerce")
    bad = v.isna() & ~missing
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0]) + 1
        got = text.iloc[row - 1]
        hint = (f"decimal mark {dec!r}" + (f", thousands {th!r}" if th else "")
                + "; set [demand] decimal / thousands, or add the token to [demand] na_values")
        raise InputError(f"{path}: row {row}, column {col!r}: expected a number ({hint}), "
                         f"got {got!r}")
    huge = np.isinf(v.to_numpy(dtype=float))  # 'inf', or a number past a float's range
    if huge.any():
        row = int(np.flatnonzero(huge)[0]) + 1
        raise InputError(f"{path}: row {row}, column {col!r}: expected a finite flow, got "
                         f"{text.iloc[row - 1]!r} ({int(huge.sum())} such reading(s)); leave a "
                         "missing reading empty, or add its token to [demand] na_values")
    return v


_ISO_HELP = ('expected ISO 8601 (2026-03-29 02:00); set [demand] date_format to the file\'s '
             'format (strftime, e.g. "%d/%m/%Y %H:%M") or dayfirst = true')


def _timestamps(path: Path, col: pd.Series, timezone: str,
                fmt: CsvFormat | None = None) -> pd.DatetimeIndex:
    """Parse a timestamp column; local times without offsets are in ``timezone``."""
    fmt = fmt or CsvFormat()
    s = col.str.strip()
    has_offset = s.str.contains(r"(?:Z|[+-]\d\d:?\d\d)$", regex=True)
    if has_offset.any() and not has_offset.all():
        row = int(np.flatnonzero(~has_offset.to_numpy())[0]) + 1
        raise InputError(f"{path}: row {row}, column {col.name!r}: some timestamps carry a UTC "
                         "offset and some do not; expected one convention for the whole file")
    offsets = bool(has_offset.all()) and len(s) > 0
    if fmt.date_format:
        form, help_ = fmt.date_format, (f"expected [demand] date_format = {fmt.date_format!r}; "
                                        "set it to the file's format (strftime)")
    elif fmt.dayfirst:
        first = s.iloc[0] if len(s) else ""
        if re.match(r"^\d{4}-\d{1,2}-\d{1,2}", first):  # year first: ISO, never day first
            raise InputError(f"{path}: row 1, column {col.name!r}: [demand] dayfirst = true, but "
                             f"the timestamp {first!r} is ISO 8601 (year, month, day); remove "
                             "dayfirst, which would read its month as the day")
        form = pd.tseries.api.guess_datetime_format(first, dayfirst=True)
        help_ = ('expected a day-first date such as 29/03/2026 02:00 ([demand] dayfirst = true); '
                 'set [demand] date_format to the file\'s format (strftime)')
        if form is None:
            raise InputError(f"{path}: row 1, column {col.name!r}: cannot read the timestamp "
                             f"{first!r}; {help_}")
    else:
        form, help_ = "ISO8601", _ISO_HELP
    try:
        parsed = pd.to_datetime(s, format=form, errors="coerce", utc=offsets)
    except (ValueError, TypeError):  # a format pandas cannot use at all
        raise InputError(f"{path}: column {col.name!r}: cannot read timestamps with the format "
                         f"{form!r}; {help_}") from None
    bad = parsed.isna()
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0]) + 1
        raise InputError(f"{path}: row {row}, column {col.name!r}: cannot read the timestamp "
                         f"{s.iloc[row - 1]!r}; {help_}")
    if offsets:
        return pd.DatetimeIndex(parsed)
    if parsed.dt.tz is not None:  # a %z format on a file the regex did not flag
        return pd.DatetimeIndex(parsed.dt.tz_convert("UTC"))
    # a fall-back day's repeated hour: the first time a wall-clock time appears it is
    # summer time, the second time winter time (what "infer" does for ordered rows, and
    # also right when the export writes the repeated hour once)
    first = ~parsed.groupby(parsed).cumcount().gt(0).to_numpy()
    ts = parsed.dt.tz_localize(timezone, ambiguous=first, nonexistent="NaT")
    if ts.isna().any():
        row = int(np.flatnonzero(ts.isna().to_numpy())[0]) + 1
        raise InputError(f"{path}: row {row}, column {col.name!r}: {s.iloc[row - 1]!r} does "
                         f"not exist in time zone {timezone} (skipped by a clock change)")
    return pd.DatetimeIndex(ts)
