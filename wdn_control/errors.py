"""Exception types. Each also subclasses the matching built-in, as WNTR does."""

from __future__ import annotations

import re

# top-level keys that are arrays of tables ([[pumps]]): shown as ``[[pumps]][2]``
ARRAY_TABLES = frozenset({"pumps"})

_PART = re.compile(r"^(?P<name>[^\[\]]*)(?P<idx>(?:\[\d+\])*)$")


class WdnError(Exception):
    """Base of every error the tool reports to a user (exit code 2, no traceback)."""


def _one_based(part: str) -> str:
    """``columns[0]`` -> ``columns[1]``: TOML has no indices, a user counts from 1."""
    m = _PART.match(part)
    if not m or not m.group("idx"):
        return part
    idx = "".join(f"[{int(i) + 1}]" for i in re.findall(r"\[(\d+)\]", m.group("idx")))
    return m.group("name") + idx


def format_key(key: str) -> str:
    """A dotted config key as a user finds it in the file: ``[table] key``.

    ``optimizer.budget`` -> ``[optimizer] budget``; ``pumps[1].sensor`` ->
    ``[[pumps]][2] sensor`` (1 = the first ``[[pumps]]`` table); ``tariff.blocks[0].end``
    -> ``[tariff] blocks[1].end``; ``demand`` -> ``[demand]``; ``""`` or ``"-"`` (the file
    as a whole) -> ``""``.
    """
    if key in ("", "-"):
        return ""
    parts = key.split(".")
    head, rest = parts[0], ".".join(_one_based(p) for p in parts[1:])
    m = _PART.match(head)
    name, idx = (m.group("name"), m.group("idx")) if m else (head, "")
    if name in ARRAY_TABLES:
        table = f"[[{name}]]" + _one_based(f"x{idx}")[1:] if idx else f"[[{name}]]"
    else:
        table = f"[{name}]" + (_one_based(f"x{idx}")[1:] if idx else "")
    return f"{table} {rest}" if rest else table


class ConfigError(WdnError, ValueError):
    """A site configuration is wrong: names the file, the key and what was expected.

    ``key`` is dotted (``optimizer.budget``, ``pumps[1].sensor``, 0-based indices); the
    message shows it as the user finds it in the file (:func:`format_key`).
    """

    def __init__(self, path: object, key: str, message: str) -> None:
        self.path = str(path)
        self.key = key
        self.message = message
        where = format_key(key)
        super().__init__(f"{self.path}: {where}: {message}" if where else f"{self.path}: {message}")


class NetworkError(WdnError, ValueError):
    """An INP file cannot be read or run."""


class InputError(WdnError, ValueError):
    """A user-supplied data file (thresholds CSV, run folder, history) is wrong."""


class OutputError(WdnError, OSError):
    """A file or folder the user asked for cannot be written there (a folder where a file
    is named, a file where a folder is, no permission); nothing was written."""
