"""INP files as EPANET 2.3 writes them, read into WNTR.

EPANET 2.3 saves sections and options that WNTR's reader does not know, and EPANET
reads bytes that are not UTF-8. :func:`read_network` reads any of them into a WNTR model
exactly where the difference cannot change the hydraulics, and refuses, with the line
and the reason, where it could:

- ``[LEAKAGE]`` (pipe leak area and expansion): dropped when every pipe's values are 0
  (what EPANET writes for a network without leakage); refused otherwise: WNTR models no
  leakage, so the tool could not price it.
- ``BACKFLOW ALLOWED YES`` in ``[OPTIONS]``: EPANET's default, dropped; ``NO`` refused.
- a pump written ``SPEED 0`` in ``[PUMPS]`` (EPANET's save of an initially closed pump):
  read as speed 1, closed at the start (its ``[STATUS]`` line, or one added), which is
  what EPANET runs.
- a title or comment in Latin-1 (not UTF-8): read as Latin-1, as EPANET takes the bytes.
- a UTF-8 byte order mark before ``[TITLE]`` (what Windows editors write): dropped, as
  EPANET skips it; WNTR reads it as text and fails on the first line.
- ``[TIMES]`` as EPANET reads it: the duration, the hydraulic, pattern, report, rule and
  quality steps, the pattern start and the start clock time are set to EPANET's own
  reading of the file where WNTR's differs. A step written ``0:00`` is EPANET's default (1 h for
  the hydraulic, pattern and report steps) where WNTR takes 1 s, which would make every
  run of the tool a run of one-second steps; and a 24-hour ``Start ClockTime 12:00`` is
  noon to EPANET where WNTR takes midnight.

- ``[OPTIONS]`` with ``MINIMUM PRESSURE`` or ``REQUIRED PRESSURE`` (pressure-driven
  demand) before ``UNITS``: the ``UNITS`` line is moved before them. EPANET converts the
  options once the file is read; WNTR converts these two as it reads them and fails with
  no units yet.
- a clock time written with AM or PM (``IF SYSTEM CLOCKTIME >= 2 PM`` in ``[RULES]``,
  ``AT CLOCKTIME 7.5 AM`` in ``[CONTROLS]``): written as the 24-hour ``H:MM:SS`` EPANET
  reads it, where WNTR's reading differs. WNTR refuses a rule's ``2 PM`` and a control's
  ``7.5 AM``, and takes a rule's ``12:30 AM`` for 12:30 and ``12:00 PM`` for midnight.

:func:`non_finite` finds a number that is not finite (``nan``, ``inf``, ``1e999``), which
EPANET and WNTR both read as a number; the network's loader refuses the file with its
line, section and field.
"""

from __future__ import annotations

import codecs
import math
import os
import re
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from wdn_control.errors import NetworkError

if TYPE_CHECKING:  # WNTR is imported where a model is read: a pool worker never reads one
    import wntr


def inp_text(path: Path) -> str:
    """The INP's text: UTF-8 (a BOM allowed), else Latin-1, the bytes as EPANET reads them."""
    raw = path.read_bytes()
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _sections(lines: list[str]) -> list[str]:
    """The section each line is in (upper case, with brackets; '' before the first)."""
    out, cur = [], ""
    for ln in lines:
        s = ln.strip()
        if s.startswith("["):
            cur = s.split("]")[0].upper() + "]"
        out.append(cur)
    return out


def _data(line: str) -> list[str]:
    """A line's tokens before its comment."""
    return line.split(";", 1)[0].split()


def _units_first(lines: list[str], notes: list[str]) -> None:
    """``[OPTIONS]`` with its ``UNITS`` line first, where an option before it is a value
    in them (in place). EPANET converts every option once the file is read; WNTR converts
    ``MINIMUM PRESSURE`` and ``REQUIRED PRESSURE`` as it reads them, with no units yet
    before ``UNITS`` (it fails)."""
    where = _sections(lines)
    rows = [k for k, s in enumerate(where) if s == "[OPTIONS]" and _data(lines[k])
            and not lines[k].strip().startswith("[")]
    units = [k for k in rows if _data(lines[k])[0].upper() == "UNITS"]
    if not units:
        return
    before = [k for k in rows if k < units[0] and _data(lines[k])[0].upper() in ("MINIMUM", "REQUIRED")]
    if before:
        notes.append(f"[OPTIONS] UNITS moved before {_data(lines[before[0]])[0].upper()} "
                     f"{_data(lines[before[0]])[1].upper() if len(_data(lines[before[0]])) > 1 else ''}".rstrip())
        lines.insert(before[0], lines.pop(units[0]))


def epanet_clock_s(value: str, units: str = "") -> float | None:
    """A clock time as EPANET reads it (s after midnight), or None where EPANET would not:
    decimal hours or ``h:mm[:ss]``, then ``AM``/``PM`` (12 AM is midnight, 12 PM noon;
    13 or more with either is an error)."""
    parts = value.split(":")
    if not 1 <= len(parts) <= 3:
        return None
    try:
        y = [float(v) for v in parts]
    except ValueError:
        return None
    if not all(math.isfinite(v) and v >= 0 for v in y):
        return None
    h = y[0] + sum(v / 60.0 ** k for k, v in enumerate(y[1:], 1))
    u = units.upper()
    if u in ("AM", "PM"):
        if h >= 13.0:
            return None
        h = h - 12.0 if u == "AM" and h >= 12.0 else h + 12.0 if u == "PM" and h < 12.0 else h
    elif u:
        return None
    return round(h * 3600.0, 6)


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _clock_24h(ln: str, tok: list[str], sec: str) -> str | None:
    """The line with its AM/PM clock time written ``H:MM:SS`` (24 h), or None where it has
    none, or one EPANET would not read (its own error is left to it)."""
    up = [t.upper() for t in tok]
    if sec == "[RULES]" and len(tok) == 6 and up[0] in ("IF", "AND", "OR") and up[1:3] == ["SYSTEM", "CLOCKTIME"]:
        k = 4
    elif sec == "[CONTROLS]" and len(tok) == 7 and up[0] == "LINK" and up[3:5] == ["AT", "CLOCKTIME"]:
        k = 5
    else:
        return None
    if up[k + 1] not in ("AM", "PM") or (s := epanet_clock_s(tok[k], tok[k + 1])) is None:
        return None
    # where WNTR's own reading is EPANET's, the line is left as it is
    hour = tok[k].split(":")[0]
    if sec == "[RULES]" and ":" in tok[k] and hour.lstrip("0") != "12":
        return None
    if sec == "[CONTROLS]" and "." not in tok[k]:
        return None
    body, _, comment = ln.partition(";")
    lead = body[:len(body) - len(body.lstrip())]
    return lead + " ".join([*tok[:k], _hms(s)]) + (f" ;{comment}" if comment else "")


def compatible(path: Path, text: str) -> tuple[str, list[str]]:
    """The INP's text with EPANET 2.3's additions WNTR cannot read made readable, and what
    was changed (empty: the file is read as it is).

    Raises
    ------
    NetworkError
        naming the line, where an addition would change the hydraulics (leakage, no
        backflow).
    """
    lines = text.splitlines()
    where = _sections(lines)
    out: list[str] = []
    notes: list[str] = []
    closed: list[str] = []
    status_ids = {(_data(ln) or [""])[0] for ln, s in zip(lines, where) if s == "[STATUS]"}
    for n, (ln, sec) in enumerate(zip(lines, where), 1):
        tok = _data(ln)
        if sec == "[LEAKAGE]":
            if ln.strip().startswith("["):
                notes.append(f"line {n}: [LEAKAGE] without leakage, dropped")
            elif tok:
                try:
                    values = [float(t) for t in tok[1:]]
                except ValueError:
                    values = [1.0]
                if any(v != 0 for v in values):
                    raise NetworkError(f"{path}: line {n}: [LEAKAGE] pipe {tok[0]} leaks "
                                       f"({' '.join(tok[1:])}): EPANET 2.3's pipe leakage is not "
                                       "modelled by WNTR, so its water and energy could not be "
                                       "priced; set it to 0 or remove the section")
            continue
        if sec == "[OPTIONS]" and [t.upper() for t in tok[:2]] == ["BACKFLOW", "ALLOWED"]:
            if len(tok) > 2 and tok[2].upper() == "NO":
                raise NetworkError(f"{path}: line {n}: BACKFLOW ALLOWED NO (EPANET 2.3) is not "
                                   "modelled by WNTR; remove it (EPANET's default is YES)")
            notes.append(f"line {n}: BACKFLOW ALLOWED YES, EPANET's default, dropped")
            continue
        if sec == "[PUMPS]" and tok and not ln.strip().startswith("["):
            up = [t.upper() for t in tok]
            if "SPEED" in up:
                k = up.index("SPEED")
                try:
                    speed = float(tok[k + 1])
                except (IndexError, ValueError):
                    speed = None
                if speed == 0.0:
                    body = ln.split(";", 1)[0]
                    ln = re.sub(r"(?i)\bSPEED\s+\S+", "SPEED 1", body, count=1)
                    if tok[0] not in status_ids:
                        closed.append(tok[0])
                    notes.append(f"line {n}: pump {tok[0]} SPEED 0: closed at the start, speed 1")
        if sec in ("[RULES]", "[CONTROLS]") and (fixed := _clock_24h(ln, tok, sec)) is not None:
            notes.append(f"line {n}: {sec} clock time {' '.join(tok[-2:])} written {_data(fixed)[-1]}")
            ln = fixed
        out.append(ln)
    _units_first(out, notes)
    if closed:  # EPANET's setting 0 is a closed pump: say so where WNTR reads it
        if "[STATUS]" in where:
            i = max(k for k, s in enumerate(_sections(out)) if s == "[STATUS]")
            out[i + 1:i + 1] = [f" {p}\tClosed" for p in closed]
        else:
            i = next(k for k, s in enumerate(_sections(out)) if s == "[END]") if "[END]" in where else len(out)
            out[i:i] = ["[STATUS]"] + [f" {p}\tClosed" for p in closed] + [""]
    return "\n".join(out) + "\n", notes


def read_network(path: str | Path) -> wntr.network.WaterNetworkModel:
    """A WNTR model of the INP at ``path``, EPANET 2.3's own saves included (see the
    module's docstring); WNTR's errors are left to the caller."""
    import wntr

    path = Path(path)
    text = inp_text(path)
    fixed, notes = compatible(path, text)
    # WNTR reads ASCII as it is; a BOM (Windows editors write one) it takes as text
    if not notes and text.isascii() and not path.read_bytes().startswith(codecs.BOM_UTF8):
        return epanet_times(wntr.network.WaterNetworkModel(str(path)), path)
    fd, tmp = tempfile.mkstemp(suffix=".inp", prefix="wdn-compat-")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(fixed)
        wn = wntr.network.WaterNetworkModel(tmp)
        wn.name = str(path)  # WNTR's name of the file read, written atop every INP it saves
        return epanet_times(wn, path)
    finally:
        os.unlink(tmp)


def epanet_times(wn: "wntr.network.WaterNetworkModel", path: Path) -> "wntr.network.WaterNetworkModel":
    """``wn`` with its time options as EPANET reads them from the INP at ``path`` (s),
    where WNTR's reading differs (see the module's docstring); unchanged where EPANET
    cannot open the file (the caller's check says why)."""
    from wdn_control import epanet

    try:
        proj = epanet.Project(path)
    except epanet.EpanetError:
        return wn
    try:
        got = {k: proj.time_param(code) for k, code in (
            ("duration", epanet.DURATION), ("hydraulic_timestep", epanet.HYDSTEP),
            ("pattern_timestep", epanet.PATTERNSTEP), ("pattern_start", epanet.PATTERNSTART),
            ("report_timestep", epanet.REPORTSTEP), ("rule_timestep", epanet.RULESTEP),
            ("quality_timestep", epanet.QUALSTEP),
            ("start_clocktime", epanet.STARTTIME))}
    finally:
        proj.close()
    t = wn.options.time
    for key, value in got.items():
        if int(getattr(t, key)) != value:
            setattr(t, key, value)
    return wn


# the numeric fields of an INP's data lines (0 is the line's first token), by section;
# "*" every token after the first (patterns), "value" every token after the first that
# reads as a number (options, times, energy, reactions: a key, then its value)
_NUMERIC: dict[str, tuple[tuple[int, str], ...] | str] = {
    "[JUNCTIONS]": ((1, "elevation"), (2, "demand")),
    "[RESERVOIRS]": ((1, "head"),),
    "[TANKS]": ((1, "elevation"), (2, "initial level"), (3, "minimum level"), (4, "maximum level"),
                (5, "diameter"), (6, "minimum volume")),
    "[PIPES]": ((3, "length"), (4, "diameter"), (5, "roughness"), (6, "minor loss")),
    "[VALVES]": ((3, "diameter"), (6, "minor loss")),
    "[CURVES]": ((1, "x"), (2, "y")),
    "[DEMANDS]": ((1, "demand"),),
    "[EMITTERS]": ((1, "coefficient"),),
    "[STATUS]": ((1, "setting"),),
    "[PATTERNS]": "*",
    "[CONTROLS]": "value", "[OPTIONS]": "value", "[TIMES]": "value", "[ENERGY]": "value",
    "[REACTIONS]": "value",
}


def non_finite(path: Path) -> str | None:
    """The first number of the INP at ``path`` that is not finite (``nan``, ``inf``, or
    one too large for a double), said with its line, section and field; None where
    there is none. EPANET and WNTR read ``nan`` as a number, so an elevation or a
    demand of ``nan`` would run and price nothing meaningful."""
    section = ""
    for n, line in enumerate(inp_text(path).splitlines(), 1):
        data = line.split(";", 1)[0].split()
        if not data:
            continue
        if data[0].startswith("["):
            section = data[0].upper()
            continue
        fields = _NUMERIC.get(section)
        if fields is None:
            continue
        if isinstance(fields, str):
            picks = [(k, "value" if fields == "value" else f"multiplier {k}") for k in range(1, len(data))]
        else:
            picks = [(k, name) for k, name in fields if k < len(data)]
        for k, name in picks:
            try:
                v = float(data[k])
            except ValueError:
                continue
            if not math.isfinite(v):
                what = f"{data[0]} {name}" if fields != "value" else " ".join(data[:k])
                return (f"line {n}: {section} {what}: expected a finite number, got "
                        f"{data[k]!r}")
    return None
