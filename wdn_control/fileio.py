"""File helpers at the bottom of the house: atomic text writes, and user CSV files read as
text (pandas) with errors that name the file."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pandas as pd

from wdn_control.errors import InputError


def read_csv_text(path: str | Path, what: str = "file") -> pd.DataFrame:
    """A CSV as strings (no NaN guessing), or an :class:`InputError` naming the file."""
    path = Path(path)
    try:
        return pd.read_csv(path, dtype=str, keep_default_na=False)
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected a CSV {what}") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable CSV file: {exc}") from None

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
