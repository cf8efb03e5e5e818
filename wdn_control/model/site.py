"""A site ready to work on: its config checked against its network."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from wdn_control.model.config import SiteConfig, load_config
from wdn_control.model.network import NetworkInfo, check_config, describe, load_model


@dataclass(frozen=True)
class Site:
    """A validated site configuration and the description of its network."""

    cfg: SiteConfig
    info: NetworkInfo


def load_site(config_path: str | Path) -> Site:
    """Read the site TOML, read its INP, check one against the other.

    Raises
    ------
    ConfigError, NetworkError
        with the file, the key or line, and what was expected.
    """
    cfg = load_config(config_path)
    wn = load_model(cfg.network)
    info = describe(wn, cfg.network)
    return Site(check_config(cfg, info), info)
