"""A European historian export: ``;`` separated, decimal commas with ``.`` thousands,
day-first dates, local time in Europe/Rome with the October clock change, a duplicated
row, ``n/a`` and other missing tokens, a negative reading and a spike. The cleaning
report and the cleaned values are checked day by day against values worked out by hand
from the generating formula."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wdn_control.errors import InputError
from wdn_control.scenarios.history import CsvFormat, read_history

DAYS = ["23/10/2026", "24/10/2026", "25/10/2026", "26/10/2026", "27/10/2026", "28/10/2026"]


def q(day: int, hour: int) -> float:
    """The true flow, L/s (two decimals, as a historian writes it)."""
    return round(2000.0 + 600.0 * math.sin(2 * math.pi * (hour - 6) / 24) + 10.0 * day, 2)


def european(v: float) -> str:
    """1983.18 -> '1.983,18'."""
    return f"{v:,.2f}".replace(",", "_").replace(".", ",").replace("_", ".")


def write_export(path):
    rows = ["Zeitstempel;Durchfluss_ls"]
    for d, date in enumerate(DAYS):
        for h in range(24):
            stamp = f"{date} {h:02d}:00"
            value = european(q(d, h))
            if d == 0 and h == 5:  # the historian wrote 05:00 twice: the first row counts
                rows.append(f"{stamp};{value}")
                value = european(9999.0)
            if d == 1 and h == 10:
                value = "n/a"
            if d == 3 and h == 14:
                value = european(-35.5)
            if d == 3 and h == 20:
                value = european(99_999.0)  # a spike: 50 x the median
            if d == 4 and 8 <= h < 12:
                value = "n/a"  # four hours: longer than max_gap_hours, the day goes
            if d == 5 and h == 3:
                value = "-"
            if d == 5 and h == 15:
                value = "#N/A"
            rows.append(f"{stamp};{value}")
            if d == 2 and h == 2:  # 25 Oct: 02:00 again, now in winter time (CET)
                rows.append(f"{stamp};{european(q(d, h) + 40.0)}")
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return len(rows) - 1


@pytest.mark.parametrize("fmt", [CsvFormat(dayfirst=True),
                                 CsvFormat(delimiter=";", decimal=",", thousands=".",
                                           date_format="%d/%m/%Y %H:%M")],
                         ids=["detected-dayfirst", "all-set"])
def test_european_export_cleaned_day_by_day(tmp_path, fmt):
    p = tmp_path / "export.csv"
    n_rows = write_export(p)
    pr = read_history(p, "Zeitstempel", ["Durchfluss_ls"], "Europe/Rome", 3600, 2.0, 4.0, fmt=fmt)
    r = pr.report
    assert r.format.startswith("separator semicolon (';'), decimal mark ','") and "thousands '.'" in r.format
    assert (r.rows, r.duplicates, r.missing, r.negative, r.spikes) == (n_rows, 1, 7, 1, 1)
    assert r.interpolated_steps == 5  # 24/10 10:00, 26/10 14:00 and 20:00, 28/10 03:00 and 15:00
    assert [(d.date, d.kept, d.reason) for d in r.days] == [
        ("2026-10-23", True, ""),
        ("2026-10-24", True, ""),
        ("2026-10-25", True, "25-h day (DST change)"),
        ("2026-10-26", True, ""),
        ("2026-10-27", False, "gap of 4 h (longer than 2 h)"),
        ("2026-10-28", True, ""),
    ]
    v = pr.values["Durchfluss_ls"]
    assert pr.dates == ("2026-10-23", "2026-10-24", "2026-10-25", "2026-10-26", "2026-10-28")
    expected = {k: np.array([q(d, h) for h in range(24)]) for k, d in enumerate([0, 1, 2, 3, 5])}
    expected[1][10] = (q(1, 9) + q(1, 11)) / 2  # n/a, interpolated
    expected[2][2] = q(2, 2) + 20.0  # the repeated hour: mean of its two readings
    expected[3][14] = (q(3, 13) + q(3, 15)) / 2  # negative, removed and interpolated
    expected[3][20] = (q(3, 19) + q(3, 21)) / 2  # spike, removed and interpolated
    expected[4][3] = (q(5, 2) + q(5, 4)) / 2  # "-"
    expected[4][15] = (q(5, 14) + q(5, 16)) / 2  # "#N/A"
    for k in range(5):
        np.testing.assert_allclose(v[k], expected[k], rtol=0, atol=1e-9, err_msg=pr.dates[k])
    assert v[0][5] == q(0, 5)  # the first of the duplicated rows, not 9999


def test_european_dates_without_the_key_name_the_row_and_the_key(tmp_path):
    p = tmp_path / "export.csv"
    write_export(p)
    with pytest.raises(InputError) as ei:
        read_history(p, "Zeitstempel", ["Durchfluss_ls"], "Europe/Rome", 3600)
    msg = str(ei.value)
    assert str(p) in msg and "row 1, column 'Zeitstempel'" in msg and "'23/10/2026 00:00'" in msg
    assert "[demand] date_format" in msg and "dayfirst = true" in msg


def test_extra_missing_tokens(tmp_path):
    p = tmp_path / "h.csv"
    lines = ["timestamp,flow"] + [f"2026-09-01 {h:02d}:00,{100 + h}" for h in range(24)]
    lines[5] = "2026-09-01 04:00,ERR"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"row 5, column 'flow'.*na_values.*got 'ERR'"):
        read_history(p, "timestamp", ["flow"], "UTC", 3600)
    pr = read_history(p, "timestamp", ["flow"], "UTC", 3600, fmt=CsvFormat(na_values=("ERR",)))
    assert pr.report.missing == 1 and pr.values["flow"][0][4] == pytest.approx(104.0)
