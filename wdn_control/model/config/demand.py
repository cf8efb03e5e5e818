"""``[demand]``: the historian's flow CSV, how it is read, and how scenario days are drawn."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from wdn_control.model.config.keys import Key, keyed
from wdn_control.model.config.reader import TableReader
from wdn_control.model.config.records import DemandColumn, DemandSettings

DELIMITERS = {",": "comma", ";": "semicolon", "\t": "tab", "|": "vertical bar"}
_D = DemandSettings(Path("."), ())

DEMAND_KEYS = keyed(
    Key("history", "path", "The history CSV, relative to the site file: a timestamp column "
        "and one flow column per zone."),
    Key("columns", "list", "Tables `{column, patterns}`: each flow column and the INP demand "
        "patterns it drives (below); a column is listed once, a pattern driven by one column."),
    Key("timestamp", "string", "Name of the timestamp column.", _D.timestamp),
    Key("timezone", "string", "IANA time zone of timestamps without an offset (Europe/Rome, "
        "UTC).", _D.timezone),
    Key("select", "one of", '"representative": k-means on the last `window_days` clean '
        'days; "recent": the last clean days.', _D.select,
        choices=("representative", "recent")),
    Key("window_days", "integer", "Days of history scenarios are drawn from.", _D.window_days,
        "days", 1),
    Key("scenarios", "integer", "Demand days each candidate is evaluated on.", _D.scenarios,
        "days", 1),
    Key("objective", "string", '"mean" (weighted mean daily cost), "worst", or "cvar:ALPHA" '
        "(mean of the dearest 1 − ALPHA share; 0 ≤ ALPHA < 1).", _D.objective),
    Key("max_gap_hours", "number", "Gaps up to this long are interpolated; a day with a "
        "longer gap is dropped.",
        _D.max_gap_hours, "h", 0.0),
    Key("spike_factor", "number", "A value above this many times the column's median is a "
        "spike and removed (then a gap).", _D.spike_factor, "ratio", 1.0, 1e6, above=True,
        bound_why="a factor past a million removes no spike a meter can read; past a float's "
        "range it overflows"),
    Key("delimiter", "string", 'Column separator: ",", ";", "\\t" or "|".', None,
        none="detected from the header line"),
    Key("decimal", "string", 'Decimal mark: "." or ",".', None, none="detected from the values"),
    Key("thousands", "string", 'Thousands separator: ".", ",", " ", "\'" or "" (none).', None,
        none='detected ("1.234,5" or "1,234.5")'),
    Key("date_format", "string", 'strftime format of the timestamps ("%d/%m/%Y %H:%M").', None,
        none="ISO 8601 (or `dayfirst`)"),
    Key("dayfirst", "true or false", "Timestamps put the day before the month (31/12/2026); "
        "not with `date_format`.", _D.dayfirst),
    Key("na_values", "list", "Tokens that mean 'no value', beyond the built-in ones.", []),
    Key("synthetic", "true or false", "The history is generated, not measured: the report "
        "says so.", _D.synthetic),
    Key("max_age_days", "number", "The nightly job warns (in its verdict, the CLI and the "
        "report) when the newest clean day of the history is more than this many days before "
        "the night: a historian feed that stopped (not for a `synthetic` history, which no "
        "feed delivers).", _D.max_age_days, "days", 1.0),
    Key("hold_age_days", "number", "… and holds the night (publishes nothing) when it is "
        "more than this many days before; at least `max_age_days`.", _D.hold_age_days,
        "days", 1.0),
)
COLUMN_KEYS = keyed(
    Key("column", "string", "A flow column of the history CSV."),
    Key("patterns", "list", "The INP demand patterns that column drives (at least one)."),
)


def read_demand(r: TableReader, base: Path, check_path: bool = True) -> DemandSettings | None:
    """The ``[demand]`` table, or None when the site has none (the INP's own patterns);
    ``check_path`` False: the history file is not checked (commands that never read it)."""
    if not r.table:
        return None
    r.check_keys()
    hist = base / r.get("history", str, what="a path to the history CSV, relative to this file")
    hist = r.readable("history", hist, "history file") if check_path else hist.resolve()
    tz = r.timezone()
    raw = r.get("columns", list, what="a list of {column, patterns} tables")
    cols = []
    for i, c in enumerate(raw):
        if not isinstance(c, dict):
            raise r.fail(f"columns[{i}]", f"expected a table {{column, patterns}}, got {c!r}")
        cr = r.item("columns", i, c, COLUMN_KEYS)
        cr.check_keys()
        pats = cr.get("patterns", list, what="a list of pattern ids")
        if not pats or not all(isinstance(x, str) for x in pats):
            raise cr.fail("patterns", f"expected a non-empty list of pattern ids, got {pats!r}")
        col = cr.get("column", str)
        if (k := next((j for j, d in enumerate(cols) if d.column == col), None)) is not None:
            raise cr.fail("column", f"{col!r} is listed already in columns[{k + 1}]; expected each "
                          "flow column once (list all the patterns it drives there)")
        if (p := next((p for d in cols for p in d.patterns if p in pats), None)) is not None:
            other = next(d.column for d in cols if p in d.patterns)
            raise cr.fail("patterns", f"pattern {p!r} is driven by column {other!r} already; "
                          "expected each pattern driven by one column")
        cols.append(DemandColumn(col, tuple(pats)))
    if not cols:
        raise r.fail("columns", "expected at least one {column, patterns} table")
    obj = r.get("objective", str, what='"mean", "worst" or "cvar:ALPHA"')
    if obj not in ("mean", "worst"):
        try:
            alpha = float(obj.split(":", 1)[1]) if obj.startswith("cvar:") else None
        except ValueError:
            alpha = None
        if alpha is None or not 0.0 <= alpha < 1.0:
            raise r.fail("objective", f'expected "mean", "worst" or "cvar:ALPHA" with 0 <= ALPHA < 1, got {obj!r}')
    fmt = read_csv_format(r)
    warn, hold = r.number("max_age_days"), r.number("hold_age_days")
    if hold < warn:
        raise r.fail("hold_age_days", f"expected at least max_age_days ({warn:g}), got {hold:g}")
    return DemandSettings(
        **fmt,
        history=hist, columns=tuple(cols), timestamp=r.get("timestamp", str),
        timezone=tz, select=r.choice("select"),
        window_days=r.integer("window_days"),
        scenarios=r.integer("scenarios"), objective=obj,
        max_gap_hours=r.number("max_gap_hours"),
        spike_factor=r.number("spike_factor"),
        synthetic=r.get("synthetic", bool), max_age_days=warn, hold_age_days=hold)


def read_csv_format(r: TableReader) -> dict[str, Any]:
    """How the history CSV is written: separator, decimal mark, thousands, dates, missing."""
    delim = r.get("delimiter", str, what='a separator: ",", ";", "\\t" or "|"')
    if delim is not None and delim not in DELIMITERS:
        raise r.fail("delimiter", f'expected one of ",", ";", "\\t" (tab) or "|", got {delim!r}')
    dec = r.get("decimal", str, what='"." or ","')
    if dec is not None and dec not in (".", ","):
        raise r.fail("decimal", f'expected "." or ",", got {dec!r}')
    if dec is not None and dec == delim:
        raise r.fail("decimal", f"the decimal mark {dec!r} is also the separator; expected "
                                "different characters")
    th = r.get("thousands", str, what='a thousands separator: ".", ",", " ", "\'" or ""')
    if th is not None and th not in (".", ",", " ", "'", ""):
        raise r.fail("thousands", f"expected \".\", \",\", \" \", \"'\" or \"\" (none), got {th!r}")
    if th and th in (dec, delim):
        raise r.fail("thousands", f"the thousands separator {th!r} is also the "
                                  f"{'decimal mark' if th == dec else 'separator'}; expected "
                                  "different characters")
    date_format = r.get("date_format", str, what='a strftime format such as "%d/%m/%Y %H:%M"')
    if date_format is not None and "%" not in date_format:
        raise r.fail("date_format", f'expected a strftime format such as "%d/%m/%Y %H:%M", '
                                    f"got {date_format!r}")
    dayfirst = r.get("dayfirst", bool)
    if date_format is not None and dayfirst:
        raise r.fail("dayfirst", "give date_format or dayfirst = true, not both "
                                 "(date_format already says where the day is)")
    na = r.get("na_values", list, what="a list of strings")
    if not all(isinstance(v, str) for v in na):
        raise r.fail("na_values", f"expected a list of strings (tokens that mean 'no value'), got {na!r}")
    return dict(delimiter=delim, decimal=dec, thousands=th, date_format=date_format,
                dayfirst=dayfirst, na_values=tuple(na))
