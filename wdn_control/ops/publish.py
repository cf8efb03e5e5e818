"""Writing a run's files, each once: ``run.json``, the exports, ``report.html``.

A night's folder is written whole under a temporary name in the outbox, flushed to disk,
and renamed into place in one step, so that a reader (and a resumed night) sees either
no folder or a complete one.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from wdn_control.export.files import write_exports
from wdn_control.fileio import write_atomic
from wdn_control.model.site import Site
from wdn_control.records.run import RUN_JSON, RunRecord
from wdn_control.report.html import render_report

REPORT = "report.html"


def write_run_folder(site: Site, run: RunRecord, folder: Path, *, exports: bool) -> Path:
    """``run.json``, the exports (when ``exports``) and ``report.html`` into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / RUN_JSON, run.dumps())
    if exports:
        write_exports(site, run, folder)
    write_atomic(folder / REPORT, render_report(run, unit=site.cfg.export.scada_pressure_unit,
                                                gate=run.gate))
    return folder


def night_folder(outbox: Path, night: str) -> Path:
    """``<outbox>/<night>``, or ``<night>-2``, ``-3``... when that name is taken."""
    d, k = outbox / night, 2
    while d.exists():
        d, k = outbox / f"{night}-{k}", k + 1
    return d


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_tree(folder: Path) -> None:
    """The files of a flat folder, then the folder itself."""
    for p in folder.iterdir():
        _fsync(p)
    _fsync(folder)


def publish_night(site: Site, run: RunRecord, outbox: Path, night: str) -> Path:
    """Write the night's folder (exports only if its gate passed) and move it into place.

    Returns
    -------
    Path
        the published folder ``<outbox>/<night>[-k]``.
    """
    outbox.mkdir(parents=True, exist_ok=True)
    final = night_folder(outbox, night)
    tmp = outbox / f".{final.name}.{os.getpid()}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        write_run_folder(site, run, tmp, exports=run.gate is not None and run.gate.passed)
        _fsync_tree(tmp)
        os.rename(tmp, final)
        _fsync(outbox)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def repoint_latest(outbox: Path, target: Path) -> None:
    """``<outbox>/latest`` -> ``target``, atomically (a reader never sees it missing)."""
    tmp = outbox / f".latest.{os.getpid()}"
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(os.path.relpath(target, outbox), tmp)
    os.replace(tmp, outbox / "latest")
