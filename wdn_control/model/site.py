"""A site ready to work on: its config checked against its network."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from wdn_control.errors import OutputError
from wdn_control.fileio import check_output
from wdn_control.model.config import SiteConfig, load_config
from wdn_control.model.network import NetworkInfo, check_config, describe, load_model


@dataclass(frozen=True)
class Site:
    """A validated site configuration and the description of its network.

    ``info`` is None only for a site loaded for the commands that read the store and the
    outbox alone (:func:`load_site` with ``network=False``), which never read the model.
    """

    cfg: SiteConfig
    info: NetworkInfo


def site_of(cfg: SiteConfig) -> Site:
    """The site of a parsed config: its INP (``cfg.network``) read and checked against it."""
    wn = load_model(cfg.network)
    info = describe(wn, cfg.network)
    return Site(check_config(cfg, info), info)


def load_site(config_path: str | Path, *, network: bool = True) -> Site:
    """Read the site TOML, read its INP, check one against the other.

    Parameters
    ----------
    config_path : the site TOML.
    network : False for ``runs``, ``deploy`` and ``rollback``, which read only the store
        and the outbox: the INP (and the history) are then neither read nor required, so
        that a rollback works exactly when the model is broken.

    Raises
    ------
    ConfigError, NetworkError
        with the file, the key or line, and what was expected.
    """
    if not network:
        return Site(load_config(config_path, network=False), None)  # type: ignore[arg-type]
    return site_of(load_config(config_path))


def site_files(cfg: SiteConfig) -> dict[Path, str]:
    """The files a site reads and keeps (resolved), each with what it is to the site."""
    files = {cfg.path: "the site's config", cfg.network: "the site's network"}
    if cfg.demand is not None:
        files[cfg.demand.history] = "the site's demand history"
    if cfg.nightly is not None:
        files[cfg.nightly.store] = "the site's store"
        files[cfg.nightly.log] = "the site's night log"
    return {Path(p).resolve(): what for p, what in reversed(files.items())}


def check_target(target: str | Path, cfg: SiteConfig, option: str) -> None:
    """Raise :class:`OutputError` where ``target`` (given by ``option``) cannot be written,
    or is one of the site's own files (:func:`site_files`), which it would replace."""
    check_output(target, option)
    if (what := site_files(cfg).get(Path(target).resolve())) is not None:
        raise OutputError(f"{target}: {option} names {what}; writing there would replace it: "
                          "choose another path")
