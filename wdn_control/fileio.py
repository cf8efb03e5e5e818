"""File helpers at the bottom of the house: atomic text writes, and user CSV files read as
text (pandas) with errors that name the file."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pandas as pd

from wdn_control.errors import InputError

SEPARATORS = (",", ";", "\t", "|")


def detect_delimiter(path: str | Path, sample_lines: int = 50) -> str:
    """The separator of a CSV file, from its header line and the lines after it.

    The candidate (``,``, ``;``, tab, ``|``) that splits the header into the most
    columns and splits every sampled data line into at least as many wins, so that the
    decimal commas of a ``;``-separated file do not count; ``,`` when none does.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            lines = [ln.rstrip("\r\n") for _, ln in zip(range(sample_lines + 1), f)]
    except OSError:
        return ","  # read_csv_text names the problem
    lines = [ln for ln in lines if ln.strip()]
    if not lines:
        return ","
    header, rest = lines[0], lines[1:]
    best, best_n = ",", 0
    for sep in SEPARATORS:
        n = header.count(sep)
        if n > best_n and all(ln.count(sep) >= n for ln in rest):
            best, best_n = sep, n
    return best


def read_csv_text(path: str | Path, what: str = "file", sep: str | None = ",") -> pd.DataFrame:
    """A CSV as strings (no NaN guessing), or an :class:`InputError` naming the file.

    ``sep=None`` detects the separator (:func:`detect_delimiter`).
    """
    path = Path(path)
    if sep is None:
        sep = detect_delimiter(path)
    try:
        return pd.read_csv(path, dtype=str, keep_default_na=False, sep=sep, encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected a CSV {what}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a readable CSV {what}: not UTF-8 text (byte "
                         f"{exc.start}); expected UTF-8") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(f"{path}: not a readable CSV {what}: {exc}") from None


def write_atomic(path: str | Path, text: str) -> Path:
    """Write a text file so that a reader never sees half of it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
        f.write(text)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 is not what a shared report wants
    os.replace(tmp, path)
    return path


def fsync_path(path: str | Path) -> None:
    """Flush a file's or a folder's entry to disk (a folder: its renames and new names)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
