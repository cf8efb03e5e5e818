"""Read a site TOML file into a :class:`~.records.SiteConfig`, every table checked.

Every mistake raises :class:`~wdn_control.errors.ConfigError` naming the file, the key
and what was expected. Ids of pumps and nodes are checked against the network by
:func:`wdn_control.model.network.check_config`, which needs the INP loaded.
"""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path
from typing import Any

from wdn_control.errors import ConfigError
from wdn_control.fileio import path_problem
from wdn_control.model.config.demand import DEMAND_KEYS, read_demand
from wdn_control.model.config.feasibility import FEASIBILITY_KEYS, read_feasibility
from wdn_control.model.config.operations import (
    EXECUTION_KEYS,
    NIGHTLY_KEYS,
    read_execution,
    read_nightly,
)
from wdn_control.model.config.optimizer import OPTIMIZER_KEYS, read_optimizer
from wdn_control.model.config.pumps import PUMP_KEYS, check_lags, read_pump
from wdn_control.model.config.reader import TableReader, did_you_mean, nonfinite
from wdn_control.model.config.records import SiteConfig
from wdn_control.model.config.site import (
    EXPORT_KEYS,
    OBJECTIVE_KEYS,
    SECTION_KEYS,
    SIMULATION_KEYS,
    SITE_KEYS,
    read_export,
    read_objective,
    read_simulation,
)
from wdn_control.model.config.storage import STORAGE_KEYS, read_storage
from wdn_control.model.config.tariff import TARIFF_KEYS, read_tariff

SECTIONS = set(SECTION_KEYS)


def _check_sections(path: Path, data: dict[str, Any]) -> None:
    """Top-level tables: an unknown one is named, with the nearest valid name."""
    def shown(k: str, v: Any = None) -> str:
        if k == "pumps" or (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
            return f"[[{k}]]"
        return f"[{k}]" if (v is None or isinstance(v, dict)) else f"`{k}`"
    for k, v in data.items():
        if k not in SECTIONS:
            what = "table" if shown(k, v).startswith("[") else "top-level key"
            raise ConfigError(path, "-", f"unknown {what} {shown(k, v)}; "
                                         f"{did_you_mean(k, SECTIONS, shown)}")


def _read_text(path: Path) -> tuple[bytes, str]:
    """The file's bytes and its UTF-8 text, or an error that says how it is written."""
    if (why := path_problem(path)) not in (None, "not found"):  # a folder, a loop, no permission
        raise ConfigError(path, "-", f"the site config {why}")
    try:
        raw_bytes = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(path, "-", "file not found") from None
    except OSError as exc:
        raise ConfigError(path, "-", f"cannot read: {exc.strerror}") from None
    if raw_bytes[:2] in (b"\xff\xfe", b"\xfe\xff") or (len(raw_bytes) > 1 and b"\x00" in raw_bytes[:200]):
        raise ConfigError(path, "-", "the file is UTF-16 text (as some Windows editors save "
                                     "it); TOML is UTF-8: save it as UTF-8")
    try:
        return raw_bytes, raw_bytes.decode("utf-8-sig")  # a BOM, as Notepad writes it, is not TOML's
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "-", f"not UTF-8 text (byte {exc.start}: {raw_bytes[exc.start:exc.start + 1]!r}); "
                                     "TOML is UTF-8: save the file as UTF-8") from None


def load_config(path: str | Path, *, network: bool = True) -> SiteConfig:
    """Read and validate a site TOML file.

    Parameters
    ----------
    path : the site configuration file.
    network : False for the commands that read only the store and the outbox (``runs``,
        ``deploy``, ``rollback``): a missing or unreadable INP is then not an error (those
        commands must work exactly when the model is broken), and the config hash covers
        the TOML alone.

    Raises
    ------
    ConfigError
        on any mistake, naming the file and the key.
    """
    path = Path(path)
    raw_bytes, text = _read_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "-", f"not valid TOML: {exc}") from None
    root = TableReader(path, data, "", SECTION_KEYS)
    _check_sections(path, data)
    if (bad := nonfinite(data)) is not None:  # nan and inf pass every range check
        raise ConfigError(path, bad[0], f"expected a finite number, got {bad[1]!r}")
    if "site" not in data:
        raise ConfigError(path, "site", "missing table; expected [site] with name and network "
                                        "(the INP file, relative to this file)")
    site = root.sub("site", SITE_KEYS, required=True)
    site.check_keys()
    name = site.get("name", str)
    net_rel = site.get("network", str, what="a path to the INP file, relative to this file")
    inp = (site.readable("network", path.parent / net_rel, "INP file") if network
           else (path.parent / net_rel).resolve())
    currency = site.get("currency", str)
    tariff = read_tariff(root.sub("tariff", TARIFF_KEYS, required=True))
    feas = read_feasibility(root.sub("feasibility", FEASIBILITY_KEYS))
    raw_pumps = root.get("pumps", list, what="a list of [[pumps]] tables")
    if not raw_pumps:
        raise root.fail("pumps", "expected at least one [[pumps]] table")
    pumps = []
    for i, p in enumerate(raw_pumps):
        if not isinstance(p, dict):
            raise root.fail(f"pumps[{i}]", "expected a [[pumps]] table")
        pumps.append(read_pump(root.item("pumps", i, p, PUMP_KEYS)))
    ids = [p.pump for p in pumps]
    if len(set(ids)) != len(ids):
        raise root.fail("pumps", f"each pump may be listed once, got {ids}")
    for i, p in enumerate(pumps):
        for b in p.bypass:  # its rules would open and close the same link
            if b in ids:
                raise root.fail(f"pumps[{i}].bypass",
                                f"{b!r} is {'the pump itself' if b == p.pump else 'a controlled pump'}; "
                                "expected the links (pipes, valves) that the pump's rules switch "
                                "the other way, such as a bypass pipe")
    check_lags(root, pumps)
    opt = read_optimizer(root.sub("optimizer", OPTIMIZER_KEYS))
    export = read_export(root.sub("export", EXPORT_KEYS))
    demand = read_demand(root.sub("demand", DEMAND_KEYS), path.parent, check_path=network)
    nightly = read_nightly(root.sub("nightly", NIGHTLY_KEYS), path.parent)
    execution = read_execution(root.sub("execution", EXECUTION_KEYS))
    storage = read_storage(root.sub("storage", STORAGE_KEYS))
    simulation = read_simulation(root.sub("simulation", SIMULATION_KEYS))
    objective = read_objective(root.sub("objective", OBJECTIVE_KEYS))
    digest = hashlib.sha256(raw_bytes + (inp.read_bytes() if network else b"")).hexdigest()[:16]
    return SiteConfig(path.resolve(), name, inp, currency, tariff, feas, tuple(pumps),
                      opt, export, digest, demand, nightly, execution, storage, simulation,
                      objective)
