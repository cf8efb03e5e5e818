"""Reading user CSV files as text (pandas), with errors that name the file."""

from __future__ import annotations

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
