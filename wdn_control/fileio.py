"""File helpers at the bottom of the house: atomic text writes, and user CSV files read as
text (pandas) with errors that name the file."""

from __future__ import annotations

import csv
import errno
import json
import math
import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from wdn_control.errors import InputError, OutputError

if TYPE_CHECKING:  # pandas is imported where a CSV is read: a pool worker reads none
    import pandas as pd

SEPARATORS = (",", ";", "\t", "|")


def path_problem(p: Path) -> str | None:
    """Why ``p`` cannot be read as a file (None: it can): missing, a folder, a symlink
    loop, a broken link, or no permission to read it."""
    try:
        st = p.stat()
    except FileNotFoundError:
        return "is a symbolic link to nothing" if p.is_symlink() else "not found"
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "is a symbolic link loop"
        return f"cannot be read: {exc.strerror}"
    if stat.S_ISDIR(st.st_mode):
        return "is a folder, expected a file"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    try:
        with open(p, "rb"):
            pass
    except PermissionError:
        return "cannot be read: permission denied"
    except OSError as exc:
        return f"cannot be read: {exc.strerror}"
    return None


def _finite_json(v: object) -> object:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_json(x) for x in v]
    return v


def json_text(obj: object, indent: int | None = 2) -> str:
    """Strict JSON (RFC 8259): a NaN or an infinity (a failed simulation's cost) is
    ``null``, never the bare ``NaN`` that JSON readers refuse."""
    return json.dumps(_finite_json(obj), indent=indent, allow_nan=False)


FORMULA_START = ("=", "+", "-", "@", "\t", "\r")  # what a spreadsheet runs as a formula


def inert_cell(text: str) -> str:
    """A text cell that a spreadsheet shows and never runs: a leading ``=``, ``+``, ``-``,
    ``@``, tab or CR gets a leading ``'`` (OWASP's rule against CSV injection);
    :func:`read_cell` undoes it."""
    return "'" + text if text.startswith(FORMULA_START) else text


def read_cell(text: str) -> str:
    """A text cell as :func:`inert_cell` wrote it, back to the text itself."""
    return text[1:] if text.startswith("'") and text[1:].startswith(FORMULA_START) else text


def preamble(path: str | Path, limit: int = 20) -> tuple[int, str | None]:
    """Lines above a CSV's header that are not data: comment lines starting with ``#``
    (an unapproved export's warning, a historian's notes) and Excel's ``sep=;`` line.
    Returns how many to skip and the separator a ``sep=`` line names (or None)."""
    skip, sep = 0, None
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            for _, line in zip(range(limit), f):
                t = line.strip()
                if t.startswith("#"):
                    skip += 1
                elif t.lower().startswith("sep=") and len(t) in (4, 5):
                    sep = t[4:] or ","
                    skip += 1
                else:
                    break
    except OSError:
        pass
    return skip, sep


def detect_delimiter(path: str | Path, sample_lines: int = 50) -> str:
    """The separator of a CSV file, from its header line and the lines after it.

    The candidate (``,``, ``;``, tab, ``|``) that splits the header into the most
    columns and splits every sampled data line into at least as many wins, so that the
    decimal commas of a ``;``-separated file do not count; ``,`` when none does.
    """
    path = Path(path)
    skip, named = preamble(path)
    if named is not None:
        return named
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            lines = [ln.rstrip("\r\n") for _, ln in zip(range(skip + sample_lines + 1), f)][skip:]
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


def read_csv_text(path: str | Path, what: str = "file", sep: str | None = ",",
                  nrows: int | None = None) -> pd.DataFrame:
    """A CSV as strings (no NaN guessing), or an :class:`InputError` naming the file.

    ``sep=None`` detects the separator (:func:`detect_delimiter`). Comment lines and an
    Excel ``sep=`` line above the header are skipped (:func:`preamble`). A separator at
    the end of every data row but not of the header (a spreadsheet's or historian's
    export) is an empty field, dropped, where pandas alone would take the first column
    for an index and shift every name by one. The header's names as written are in
    ``attrs["header"]`` (pandas renames a repeated one): :func:`check_columns_once`.
    ``nrows``: the first rows only.
    """
    import pandas as pd

    path = Path(path)
    if (why := path_problem(path)) is not None:
        raise InputError(f"{path}: {what} {why}")
    skip, named = preamble(path)
    if sep is None:
        sep = named or detect_delimiter(path)
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False, sep=sep, encoding="utf-8-sig",
                         skiprows=skip, nrows=nrows)
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected a CSV {what}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a readable CSV {what}: not UTF-8 text (byte "
                         f"{exc.start}); expected UTF-8") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(f"{path}: not a readable CSV {what}: {exc}") from None
    if not isinstance(df.index, pd.RangeIndex) and len(df.columns):
        # every data row longer than the header: pandas took its first fields for an index
        names = list(df.columns)
        flat = df.reset_index()
        extra = flat.iloc[:, len(names):].fillna("")
        if extra.apply(lambda c: c.astype(str).str.strip().eq("")).all().all():
            df = flat.iloc[:, :len(names)].set_axis(names, axis=1)
        # else values past the header: pandas' reading stands (a first column of row names)
    with open(path, encoding="utf-8-sig", errors="replace", newline="") as f:
        for _ in range(skip):
            f.readline()
        df.attrs["header"] = next(csv.reader([f.readline()], delimiter=sep), [])
    return df


def check_columns_once(path: str | Path, df: pd.DataFrame, used: Iterable[str]) -> None:
    """:class:`InputError` where a column the reader uses is named twice in the header
    (pandas reads the first, renames the second ``NAME.1``); unused repeats stand."""
    header = [h.strip() for h in df.attrs.get("header", [])]
    for name in used:
        where = [k + 1 for k, h in enumerate(header) if h == str(name).strip()]
        if len(where) > 1:
            raise InputError(f"{path}: the header names column {str(name)!r} twice (fields "
                             f"{where[0]} and {where[1]}); expected each column it reads once")


def output_problem(path: str | Path, folder: bool = False) -> str | None:
    """Why ``path`` cannot be written as a file (``folder``: made as a folder), as far as
    can be told before the work that would fill it; None where it can."""
    path = Path(path)
    if folder and path.exists() and not path.is_dir():
        return "is a file; expected a folder (it is created if missing)"
    if not folder and path.is_dir():
        return "is a folder; expected the path of a file to write"
    up = path if folder else path.parent
    while not up.exists() and up != up.parent:
        up = up.parent
    if up.exists() and not up.is_dir():
        return f"cannot be made: {up} is a file, not a folder"
    if not os.access(up, os.W_OK | os.X_OK):
        return f"cannot be written: no permission to write in {up}"
    return None


def check_output(path: str | Path, option: str, folder: bool = False) -> None:
    """Raise :class:`OutputError` naming ``path`` and the ``option`` that gave it where
    it cannot be written (before any work is done for it)."""
    if (why := output_problem(path, folder)) is not None:
        raise OutputError(f"{path}: {option} {why}")


def make_folder(path: str | Path, what: str = "folder") -> Path:
    """``mkdir -p``, or :class:`OutputError` naming the folder and why."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: the {what} cannot be made: "
                          f"{output_problem(path, folder=True) or exc.strerror}") from None
    return path


def write_atomic(path: str | Path, text: str) -> Path:
    """Write a text file so that a reader never sees half of it; where it cannot be
    written, :class:`OutputError` naming it, and no temporary file left."""
    path = Path(path)
    if (why := output_problem(path)) is not None:
        raise OutputError(f"{path}: {why}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: its folder {path.parent} cannot be made: "
                          f"{exc.strerror or exc}") from None
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 is not what a shared report wants
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None and os.path.lexists(tmp):
            os.unlink(tmp)
        raise OutputError(f"{path}: cannot be written: {exc.strerror or exc}") from None
    return path


def fsync_path(path: str | Path) -> None:
    """Flush a file's or a folder's entry to disk (a folder: its renames and new names)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
