"""Writing a run's files, each once: ``run.json``, the exports, ``report.html``.

A night's folder is written whole under a temporary name in the outbox
(``.<name>.<pid>.partial``), flushed to disk, and renamed into place in one step, so that
a reader (and a resumed night) sees either no folder or a complete one. A write that
fails (outbox read-only or full) removes what it wrote and is a :class:`PublishError`;
a folder left by a killed process is removed on the next start (:func:`sweep_outbox`).

``<outbox>/latest`` is a symbolic link, and only ever replaced by another one in one
step (:func:`repoint_latest`). What it is at a start (:func:`latest_of`: a link, a link to
nothing, missing, or a real folder or file someone put there) is read before anything
moves it; a real folder or file is moved aside whole (:func:`move_latest_aside`), never
deleted.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from wdn_control.errors import WdnError
from wdn_control.export.files import write_exports
from wdn_control.export.readme import readme_text
from wdn_control.fileio import fsync_path, write_atomic
from wdn_control.model.site import Site
from wdn_control.ops.faults import fault
from wdn_control.records.run import RUN_JSON, RunRecord
from wdn_control.report.economics import decision
from wdn_control.report.html import render_report

REPORT = "report.html"
README = "README.txt"
PARTIAL = ".partial"
LATEST = "latest"
REPLACED = "latest.replaced-"


class PublishError(WdnError, OSError):
    """The outbox cannot take the night's folder (read-only, full, not a folder)."""


def write_run_folder(site: Site, run: RunRecord, folder: Path, *, exports: bool) -> Path:
    """``run.json``, the exports (when ``exports``) and ``report.html`` into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / RUN_JSON, run.dumps())
    unit = site.cfg.export.unit_for(site.info.flow_units)
    d = decision(run)
    exports = exports and d.deploy  # what the operator loads is what was approved
    if exports:
        write_exports(site, run, folder)
    write_atomic(folder / README, readme_text(run, unit, exports, d.why, d.rollback))
    fault("publish-files")
    write_atomic(folder / REPORT, render_report(run, unit=unit, gate=run.gate))
    return folder


def night_folder(outbox: Path, night: str) -> Path:
    """``<outbox>/<night>``, or ``<night>-2``, ``-3``... when that name is taken -- or is
    where ``latest`` points though the folder is gone (a night published there would
    make the link name rules that were never deployed)."""
    latest = latest_of(outbox)
    d, k = outbox / night, 2
    while d.exists() or (latest.kind == "dangling" and latest.target == d.resolve()):
        d, k = outbox / f"{night}-{k}", k + 1
    return d


def _fsync_tree(folder: Path) -> None:
    """The files of a flat folder, then the folder itself."""
    for p in folder.iterdir():
        fsync_path(p)
    fsync_path(folder)


def check_outbox(outbox: Path) -> None:
    """The outbox can take a folder (made, written and removed), checked before a night's
    work so that a read-only outbox stops the job at once, not after the optimisation."""
    probe = outbox / f".probe.{os.getpid()}{PARTIAL}"
    try:
        outbox.mkdir(parents=True, exist_ok=True)
        probe.mkdir(exist_ok=True)
        (probe / "w").write_bytes(b"w")
    except OSError as exc:
        raise PublishError(f"{outbox}: the outbox cannot be written ({exc.strerror or exc}); "
                           "fix [nightly] outbox or its permissions, then run again") from None
    finally:
        shutil.rmtree(probe, ignore_errors=True)


def sweep_outbox(outbox: Path) -> list[Path]:
    """Remove what killed publications left: ``.*.partial`` folders and ``.latest.*``
    links. Call it holding the site's lock (no publication of this outbox is running)."""
    gone: list[Path] = []
    if not outbox.is_dir():
        return gone
    for p in outbox.iterdir():
        if p.name.startswith(".") and (p.name.endswith(PARTIAL) or p.name.startswith(".latest.")):
            if p.is_symlink() or p.is_file():
                p.unlink()
            else:
                shutil.rmtree(p, ignore_errors=True)
            gone.append(p)
    return gone


def publish_night(site: Site, run: RunRecord, final: Path) -> Path:
    """Write the night's folder ``final`` (exports only if its gate passed) and move it
    into place. A ``final`` already there is a publication completed before a kill: it
    is whole (it was renamed into place whole) and is kept as it is.

    Raises
    ------
    PublishError
        when the outbox cannot take it; nothing of it is left behind.
    """
    if final.is_dir():
        return final
    outbox = final.parent
    tmp = outbox / f".{final.name}.{os.getpid()}{PARTIAL}"
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        outbox.mkdir(parents=True, exist_ok=True)
        write_run_folder(site, run, tmp, exports=run.gate is not None and run.gate.passed)
        _fsync_tree(tmp)
        os.rename(tmp, final)
        fsync_path(outbox)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise PublishError(f"{outbox}: the night's folder could not be written ({exc.strerror or exc}); "
                           "nothing was published, latest is unchanged and the night's evaluations "
                           "are stored: free the outbox, then run again to publish") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    fault("published")
    return final


def repoint_latest(outbox: Path, target: Path) -> None:
    """``<outbox>/latest`` -> ``target``, atomically (a reader never sees it missing).

    Raises
    ------
    PublishError
        when the outbox cannot take the link (the store already says what is deployed:
        the next start repoints it).
    """
    tmp = outbox / f".latest.{os.getpid()}"
    try:
        outbox.mkdir(parents=True, exist_ok=True)
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        os.symlink(os.path.relpath(target, outbox), tmp)
        os.replace(tmp, outbox / LATEST)
    except OSError as exc:
        try:
            if tmp.is_symlink():
                tmp.unlink()
        except OSError:
            pass
        raise PublishError(f"{outbox / LATEST}: could not be repointed to {target} "
                           f"({exc.strerror or exc}); the deployment is recorded in the store, and the "
                           "next nightly, deploy or rollback repoints latest to it before anything else "
                           "(and stops with this message while the outbox refuses the link)") from None


@dataclass(frozen=True)
class Latest:
    """What ``<outbox>/latest`` is: ``kind`` "link" (to an existing folder), "dangling"
    (a link to nothing), "missing", "folder" or "file" (a real one, not a link);
    ``target`` the folder a link names (absolute)."""

    path: Path
    kind: str
    target: Path | None = None

    def describe(self) -> str:
        if self.kind == "link":
            return f"latest -> {self.target}"
        if self.kind == "dangling":
            return f"latest -> {self.target}, which does not exist (the link dangles)"
        if self.kind == "missing":
            return "no latest link"
        return f"latest is a real {self.kind}, not a link"


def latest_of(outbox: Path) -> Latest:
    """What ``<outbox>/latest`` is now (nothing is changed)."""
    link = outbox / LATEST
    if link.is_symlink():
        try:
            target = (outbox / os.readlink(link)).resolve()
        except OSError:
            return Latest(link, "dangling")
        return Latest(link, "link" if target.is_dir() else "dangling", target)
    if link.is_dir():
        return Latest(link, "folder")
    if link.exists():
        return Latest(link, "file")
    return Latest(link, "missing")


def move_latest_aside(outbox: Path) -> Path:
    """A real folder or file named ``latest`` moved aside whole, to
    ``latest.replaced-<UTC time>`` (nothing of it is deleted), so that the link can be
    made again. Call it holding the site's lock.

    Raises
    ------
    PublishError
        when the outbox refuses the rename; nothing was moved.
    """
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    aside, k = outbox / f"{REPLACED}{stamp}", 2
    while aside.exists() or aside.is_symlink():
        aside, k = outbox / f"{REPLACED}{stamp}-{k}", k + 1
    try:
        os.rename(outbox / LATEST, aside)
        fsync_path(outbox)
    except OSError as exc:
        raise PublishError(f"{outbox / LATEST}: a real {'folder' if (outbox / LATEST).is_dir() else 'file'}, "
                           f"not the link, and it could not be moved aside to {aside.name} "
                           f"({exc.strerror or exc}); nothing was changed: move it yourself, then run "
                           "again") from None
    return aside


@dataclass(frozen=True)
class Published:
    """A night folder of the outbox as its ``run.json`` names it (fields it lacks: empty)."""

    folder: Path
    site: str
    run_id: int | None
    night: str
    gate_passed: bool


def published_nights(outbox: Path) -> list[Published]:
    """The outbox's night folders (those with a ``run.json``; ``latest`` and what was
    moved aside excluded), by name. Read only."""
    out: list[Published] = []
    if not outbox.is_dir():
        return out
    for p in sorted(outbox.iterdir()):
        if p.name.startswith(".") or p.name == LATEST or p.name.startswith(REPLACED) or p.is_symlink():
            continue
        d = _run_json(p)
        if d is not None:
            g = d.get("gate") if isinstance(d.get("gate"), dict) else {}
            rid = g.get("run_id")
            out.append(Published(p, str(d.get("site") or ""), rid if isinstance(rid, int) else None,
                                 str(d.get("night") or ""), bool(g.get("passed"))))
    return out


def _run_json(folder: Path) -> dict | None:
    try:
        d = json.loads((folder / RUN_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None
