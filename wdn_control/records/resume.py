"""Whether a run folder may be resumed by this run: same config, same seed, same method."""

from __future__ import annotations

import json
from pathlib import Path

from wdn_control.errors import InputError
from wdn_control.records.run import RUN_JSON


def check_resume(folder: str | Path, *, config_hash: str, seed: int, mode: str,
                 acquisition: str) -> None:
    """Refuse to continue a run that was made with another config, seed or method.

    The earlier run's ``run.json`` (written when it stopped, Ctrl-C included) holds what
    it was made with; a resumed run that differs would mix two runs in one log and record
    the new values as if they had made it. A folder without ``run.json`` (a run that was
    killed) has nothing to compare and is resumed as it is.

    Raises
    ------
    InputError
        naming the folder, each value that differs, the earlier and the new one.
    """
    p = Path(folder) / RUN_JSON
    if not p.is_file():
        return
    try:
        old = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        raise InputError(f"{p}: not valid JSON ({exc}); cannot tell what the run to resume "
                         "was made with") from None
    now = {"config_hash": config_hash, "seed": seed, "mode": mode, "acquisition": acquisition}
    diff = [f"{k} {old.get(k)!r} in {RUN_JSON}, {v!r} now" for k, v in now.items()
            if k in old and old[k] != v]
    if diff:
        hint = ("the site config or its network changed since; resume with the same files or "
                "start a new run with another --out" if any(d.startswith("config_hash") for d in diff)
                else "resume with the same --seed, --mode and --acquisition, or start a new run "
                     "with another --out")
        raise InputError(f"{folder}: cannot resume: {'; '.join(diff)}; {hint}")
