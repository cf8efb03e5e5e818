"""Read thresholds that a user or an operator hands in as CSV.

Two shapes are accepted: ``pump, period, on_below_m, off_above_m`` (metres), or the
SCADA export itself (``pump_id, period, switch_on_below, switch_off_above, unit``). The
separator is detected (``,``, ``;``, tab), decimal commas are accepted; a pump and period
given twice with different values is refused.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from wdn_control.errors import InputError
from wdn_control.fileio import check_columns_once, read_cell, read_csv_text
from wdn_control.model.problem import ThresholdSpace
from wdn_control.model.units import FACTORS_M, length_to_metres, to_metres


def _number(text: str) -> float:
    """A number as written, with a decimal comma accepted (``12,5`` from a ``;`` file)."""
    t = str(text).strip()
    if re.fullmatch(r"[-+]?\d+,\d+", t):
        t = t.replace(",", ".")
    v = float(t)
    if not np.isfinite(v):
        raise ValueError(t)
    return v


def read_thresholds_csv(path: str | Path, space: ThresholdSpace, site: str | None = None) -> np.ndarray:
    """Thresholds CSV -> decision vector (m).

    A SCADA export's ``site``, ``sensor_id`` and ``quantity`` columns, where present,
    must be this site's (``site``: its name), the pair's sensor and what it measures: a
    file of another site, or of other sensors, is refused rather than applied. The metre
    columns take no unit but ``m``.

    Raises
    ------
    InputError
        naming the file, the row (1 = first data row) and the column.
    """
    path = Path(path)
    df = read_csv_text(path, "thresholds file", sep=None)
    cols = {c.strip().lower(): c for c in df.columns}
    pump_c = cols.get("pump") or cols.get("pump_id")
    period_c = cols.get("period")
    if "on_below_m" in cols:
        on_c, off_c, unit_c = cols["on_below_m"], cols.get("off_above_m"), None
        if (u := cols.get("unit")) is not None and (bad := [(r, v) for r, v in enumerate(df[u], 1)
                                                           if read_cell(v.strip()) not in ("", "m")]):
            raise InputError(f"{path}: row {bad[0][0]}, column {u}: unit {bad[0][1]!r} beside "
                             "on_below_m / off_above_m, which are metres; expected m (or the SCADA "
                             "export's columns switch_on_below, switch_off_above with their unit)")
    else:
        on_c, off_c, unit_c = cols.get("switch_on_below"), cols.get("switch_off_above"), cols.get("unit")
    missing = [n for n, c in (("pump", pump_c), ("period", period_c), ("on_below_m", on_c),
                              ("off_above_m", off_c)) if c is None]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; expected "
                         "pump, period, on_below_m, off_above_m (or the SCADA export's columns)")
    check_columns_once(path, df, [c for c in (pump_c, period_c, on_c, off_c, unit_c, cols.get("unit"),
                                              cols.get("site"), cols.get("sensor_id"),
                                              cols.get("quantity")) if c is not None])
    x = np.full(space.dim, np.nan)
    index = {(q.pump, q.period.name): j for j, q in enumerate(space.pairs)}
    seen: dict[tuple[str, str], int] = {}
    for row, rec in enumerate(df.to_dict("records"), start=1):
        key = (read_cell(rec[pump_c].strip()), read_cell(rec[period_c].strip()))
        if key not in index:
            raise InputError(f"{path}: row {row}, columns {pump_c}/{period_c}: {key[0]}/{key[1]} "
                             f"is not a controlled pump/period of this site; expected one of "
                             f"{', '.join(f'{p}/{q}' for p, q in index)}")
        q = space.pairs[index[key]]
        for name, want in (("site", site), ("sensor_id", q.sensor),
                           ("quantity", "level" if q.sensor_is_tank else "pressure")):
            c = cols.get(name)
            got = read_cell(rec[c].strip()) if c is not None else ""
            if want is not None and got not in ("", "None", want):  # "None": a run with no site name
                raise InputError(f"{path}: row {row}, column {c}: {got!r}, expected {want!r} "
                                 f"(this site's, for {key[0]}/{key[1]}): a file of another site "
                                 "or sensor is not applied")
        unit = read_cell(rec[unit_c].strip()) if unit_c else "m"
        if unit not in FACTORS_M and unit != "ft":
            raise InputError(f"{path}: row {row}, column {unit_c}: unknown unit {unit!r}; "
                             f"expected one of {', '.join(FACTORS_M)}, ft")
        j = index[key]
        pair = []
        for col in (on_c, off_c):
            try:
                v = _number(rec[col])
                pair.append(length_to_metres(v, unit) if unit == "ft" else to_metres(v, unit))
            except ValueError:
                raise InputError(f"{path}: row {row}, column {col}: expected a number, "
                                 f"got {rec[col]!r}") from None
        if key in seen:  # a repeated row is harmless only when it says the same
            if not np.allclose(pair, [x[j], x[j + space.tau]], rtol=0, atol=1e-9):
                raise InputError(f"{path}: rows {seen[key]} and {row}: two different "
                                 f"thresholds for {key[0]}/{key[1]}; expected one row per "
                                 "controlled pump and period")
            continue
        seen[key] = row
        x[j], x[j + space.tau] = pair
        if not x[j] < x[j + space.tau]:
            raise InputError(f"{path}: row {row}: {on_c} ({rec[on_c]}) must be below "
                             f"{off_c} ({rec[off_c]})")
    missing_pairs = [f"{q.pump}/{q.period.name}" for j, q in enumerate(space.pairs) if np.isnan(x[j])]
    if missing_pairs:
        raise InputError(f"{path}: no row for {', '.join(missing_pairs)}; every controlled "
                         "pump and period needs one")
    return x
