"""What a configuration key is: its name, what the file holds, unit, default and bounds.

Each table's module lists its keys as :class:`Key` records beside the code that checks
them; the reader takes defaults and bounds from these records, so the reference
(``docs/configuration.md``, written by :mod:`wdn_control.model.config.reference`) and
the checks cannot tell different stories.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()  # the key has no default: the file must give it


@dataclass(frozen=True)
class Key:
    """One key of one table.

    Parameters
    ----------
    name : the key as written in the file.
    kind : what the file holds ("number", "integer", "string", "true or false", "list",
        "table", 'clock time "HH:MM"', "path", "one of").
    doc : what it means, in one or two sentences.
    default : the value when the key is left out (in the file's terms), or ``REQUIRED``.
    unit : the unit of a number (SI: m, s, kWh; or the site's currency).
    lo, hi : inclusive bounds of a number (``lo`` exclusive when ``above``).
    choices : the strings a "one of" key accepts.
    none : what a default of ``None`` (the key left out) means.
    bound_why : why ``hi`` is where it is (said when a value exceeds it).
    """

    name: str
    kind: str
    doc: str
    default: Any = REQUIRED
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    above: bool = False
    choices: tuple[str, ...] = ()
    none: str = ""
    bound_why: str = ""


def keyed(*keys: Key) -> dict[str, Key]:
    """A table's keys by name, in the order the reference lists them."""
    out = {k.name: k for k in keys}
    if len(out) != len(keys):
        raise ValueError("a key is listed twice")
    return out
