"""``fleet.toml``: how a fleet folder's nights run together (optional; beside its sites).

``[fleet] nights_at_once`` sites' nights run at the same time, their evaluations sharing
the fleet's executor; ``[execution]`` (the keys of a site's own table) is that executor,
set in place of every site's own for the fleet's nights: ``executor = "dask"`` with a
``scheduler`` address shares one cluster, without one the fleet starts a local cluster
of ``workers`` processes for the night.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from wdn_control.errors import ConfigError
from wdn_control.model.config.keys import Key, keyed
from wdn_control.model.config.operations import EXECUTION_KEYS, read_execution
from wdn_control.model.config.reader import TableReader, nonfinite
from wdn_control.model.config.records import ExecutionSettings

FLEET_FILE = "fleet.toml"


@dataclass(frozen=True)
class FleetSettings:
    """A fleet's own settings: how many nights at once, and their shared executor (None:
    each site's own ``[execution]``)."""

    nights_at_once: int = 1
    execution: ExecutionSettings | None = None


FLEET_TABLES = keyed(
    Key("fleet", "table", "How many sites' nights run at once.", None, none="one at a time"),
    Key("execution", "table", "The executor every site's night uses during the fleet's night "
        "(a site's own `[execution]` keys).", None, none="each site's own `[execution]`"),
)
FLEET_KEYS = keyed(
    Key("nights_at_once", "integer", "Sites whose nights run at the same time, their "
        "evaluations sharing the executor (more than one wants a shared Dask cluster).",
        FleetSettings().nights_at_once, "nights", 1, 64),
)


def load_fleet(path: str | Path) -> FleetSettings:
    """Read ``fleet.toml``; a missing file is the defaults.

    Raises
    ------
    ConfigError
        naming the file and the key.
    """
    path = Path(path)
    if not path.is_file():
        return FleetSettings()
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(path, "-", f"not valid TOML: {exc}") from None
    if (bad := nonfinite(data)) is not None:
        raise ConfigError(path, bad[0], f"expected a finite number, got {bad[1]!r}")
    root = TableReader(path, data, "", FLEET_TABLES)
    root.check_keys()
    f = root.sub("fleet", FLEET_KEYS)
    f.check_keys()
    ex = read_execution(root.sub("execution", EXECUTION_KEYS)) if "execution" in data else None
    return FleetSettings(f.integer("nights_at_once"), ex)


__all__ = ["FLEET_FILE", "FLEET_KEYS", "FleetSettings", "load_fleet"]
