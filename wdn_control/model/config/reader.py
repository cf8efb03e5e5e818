"""Typed, checked access to one TOML table, with errors that name the file and the key.

A :class:`TableReader` knows its table's documented keys (:class:`~.keys.Key`): it
refuses a key the file gives that is not among them (with the nearest valid name), takes
each key's default and bounds from its record, and refuses to read a key that has no
record, so that no key can be accepted without being documented.
"""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Any

from wdn_control.errors import ConfigError
from wdn_control.fileio import path_problem
from wdn_control.model.config.keys import REQUIRED, Key

_TIME = re.compile(r"^(\d{1,2}):(\d{2})$")
_FROM_KEY: Any = object()  # "take it from the key's record"


def nonfinite(v: Any, key: str = "") -> tuple[str, float] | None:
    """The first nan or inf in a parsed TOML value, with its dotted key; None if none."""
    if isinstance(v, float) and not math.isfinite(v):
        return key, v
    items = v.items() if isinstance(v, dict) else (
        ((f"[{i}]", x) for i, x in enumerate(v)) if isinstance(v, list) else ())
    for k, x in items:
        sub = f"{key}{k}" if k.startswith("[") else (f"{key}.{k}" if key else k)
        if (bad := nonfinite(x, sub)) is not None:
            return bad
    return None


def did_you_mean(name: str, valid: set[str], fmt: Any = None) -> str:
    """``did you mean `budget`?`` (difflib's nearest valid name), or the valid names."""
    fmt = fmt or (lambda v: f"`{v}`")
    near = difflib.get_close_matches(name, sorted(valid), n=1, cutoff=0.6)
    if not near:
        near = [v for v in sorted(valid) if v.lower() == name.lower()]
    if near:
        return f"did you mean {fmt(near[0])}?"
    return "expected one of: " + ", ".join(fmt(v) for v in sorted(valid))


def _kind_name(kind: type | tuple[type, ...]) -> str:
    names = {str: "a string", float: "a number", int: "an integer", bool: "true or false",
             list: "a list", dict: "a table"}
    if isinstance(kind, tuple):
        return " or ".join(names.get(k, k.__name__) for k in kind)
    return names.get(kind, kind.__name__)


class TableReader:
    """One TOML table and its documented keys.

    Parameters
    ----------
    path : the site file (named in every error).
    table : the parsed table.
    prefix : its dotted key (``optimizer``, ``pumps[1]``), "" for the file's top level.
    keys : the table's documented keys, by name.
    """

    def __init__(self, path: Path, table: dict[str, Any], prefix: str,
                 keys: dict[str, Key]) -> None:
        self.path, self.table, self.prefix, self.keys = path, table, prefix, keys

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def fail(self, k: str, msg: str) -> ConfigError:
        return ConfigError(self.path, self.key(k), msg)

    def doc(self, k: str) -> Key:
        """The record of key ``k``; a key read without one is the code's mistake."""
        try:
            return self.keys[k]
        except KeyError:
            raise KeyError(f"[{self.prefix}] {k} is read but has no Key record: document it "
                           "beside its check") from None

    def check_keys(self) -> None:
        """Refuse a key the file gives that the table does not document."""
        for k in self.table:
            if k not in self.keys:
                raise self.fail(k, f"unknown key `{k}`; {did_you_mean(k, set(self.keys))}")

    def get(self, k: str, kind: type | tuple[type, ...], default: Any = _FROM_KEY, *,
            what: str = "") -> Any:
        doc = self.doc(k)
        if default is _FROM_KEY:
            default = doc.default
        if k not in self.table:
            if default is REQUIRED:
                raise self.fail(k, f"missing; expected {what or _kind_name(kind)}")
            return default
        v = self.table[k]
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, kind) or (isinstance(v, bool) and kind is not bool):
            raise self.fail(k, f"expected {what or _kind_name(kind)}, got {v!r}")
        return v

    def number(self, k: str) -> float:
        """A number within the key's bounds (an int is read as a float)."""
        doc = self.doc(k)
        v = self.get(k, float, what="a number")
        if v is None:
            return v
        lo, hi = doc.lo, doc.hi
        if lo is not None and (v < lo or (doc.above and v == lo)):
            raise self.fail(k, f"expected a number {'>' if doc.above else '>='} {lo}, got {v}")
        if hi is not None and v > hi:
            raise self.fail(k, f"expected a number <= {hi}, got {v}")
        return float(v)

    def integer(self, k: str) -> int:
        """An integer within the key's bounds."""
        doc = self.doc(k)
        v = self.get(k, int, what="an integer")
        if v is not None and doc.lo is not None and v < doc.lo:
            raise self.fail(k, f"expected an integer >= {int(doc.lo)}, got {v}")
        if v is not None and doc.hi is not None and v > doc.hi:
            raise self.fail(k, f"expected an integer <= {int(doc.hi)}, got {v}: "
                               f"{doc.bound_why}".rstrip(": "))
        return v

    def choice(self, k: str) -> str:
        """One of the key's choices."""
        options = self.doc(k).choices
        v = self.get(k, str, what=f"one of {', '.join(options)}")
        if v is not None and v not in options:
            raise self.fail(k, f"expected one of {', '.join(options)}, got {v!r}")
        return v

    def clock(self, k: str, *, allow_24: bool = False) -> int:
        """A clock time "HH:MM" as seconds after midnight."""
        v = self.get(k, str, what='a clock time "HH:MM"')
        if isinstance(v, int):
            return v
        m = _TIME.match(v)
        if not m:
            raise self.fail(k, f'expected a clock time "HH:MM", got {v!r}')
        h, mi = int(m.group(1)), int(m.group(2))
        if mi > 59 or h > 24 or (h == 24 and (mi or not allow_24)):
            raise self.fail(k, f'expected a clock time "HH:MM" between 00:00 and '
                               f'{"24:00" if allow_24 else "23:59"}, got {v!r}')
        return h * 3600 + mi * 60

    def sub(self, k: str, keys: dict[str, Key], required: bool = False) -> TableReader:
        """The sub-table ``k`` (an empty one when left out), with its own keys."""
        self.doc(k)
        v = self.table.get(k)
        if v is None:
            if required:
                raise self.fail(k, "missing table")
            v = {}
        if not isinstance(v, dict):
            raise self.fail(k, f"expected a table, got {v!r}")
        return TableReader(self.path, v, self.key(k), keys)

    def item(self, k: str, i: int, value: dict[str, Any], keys: dict[str, Key]) -> TableReader:
        """Item ``i`` of the list of tables ``k`` (``blocks[0]``)."""
        return TableReader(self.path, value, self.key(f"{k}[{i}]"), keys)

    def timezone(self) -> str:
        """The table's ``timezone`` key: an IANA name (``Europe/Rome``) or ``UTC``."""
        from zoneinfo import ZoneInfo

        tz = self.get("timezone", str, what="an IANA time zone such as Europe/Rome, or UTC")
        try:
            ZoneInfo(tz)
        except Exception:
            raise self.fail("timezone", f"unknown time zone {tz!r}; expected an IANA name such "
                                        "as Europe/Rome, or UTC") from None
        return tz

    def readable(self, k: str, p: Path, what: str) -> Path:
        """The path of key ``k``, resolved, or an error that names the key and the problem."""
        why = path_problem(p)
        if why is not None:
            raise self.fail(k, f"{what} {p}: {why}")
        return p.resolve()

    def per_tank(self, keys: dict[str, Key]) -> list[tuple[str, TableReader]]:
        """The ``tanks.ID`` sub-tables of this table, each checked to hold only ``keys``."""
        tr = self.sub("tanks", {})
        out = []
        for tid in tr.table:
            v = tr.table[tid]
            if not isinstance(v, dict):
                raise tr.fail(tid, f"expected a table, got {v!r}")
            t = TableReader(self.path, v, tr.key(tid), keys)
            if not t.table:
                raise tr.fail(tid, f"expected a table {{{', '.join(keys)}}}")
            t.check_keys()
            out.append((tid, t))
        return out
