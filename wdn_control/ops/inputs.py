"""What a night learns from, fixed when it starts: the site file, the INP, the demand days.

A night's key in the store is its :class:`NightInputs` (content hashes of the three), so
that a resumed night uses the very inputs it started with, or is abandoned with a message
naming what changed (the config edited, the model edited, the history revised). The INP
is also *pinned*: copied, under its own name, into the work folder by its hash, and the
whole night -- every worker, the exports, ``run.json`` -- reads that copy, so that an INP
edited while the night runs reaches neither the evaluations nor the published rules.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

from wdn_control.errors import InputError
from wdn_control.model.site import Site

_WHAT = {"config": "the site config ({path}) was edited",
         "network": "the network model ({path}) was edited",
         "demand": "the demand history ({path}) was revised: the night's demand days differ"}


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


@dataclass(frozen=True)
class NightInputs:
    """Content hashes of what a night learns from (16 hex digits each).

    ``demand`` hashes the night's scenarios (their names, weights and multipliers), so that
    rows appended to the history after the night's date change nothing, and "" stands for
    a site without ``[demand]``.
    """

    config: str
    network: str
    demand: str

    def key(self) -> str:
        """The text the store keeps as the run's key."""
        return json.dumps({"config": self.config, "network": self.network,
                           "demand": self.demand}, sort_keys=True)

    @staticmethod
    def of_key(text: str) -> "NightInputs | None":
        """The inputs a stored key names; None for a key of an earlier release (one hash of
        the config and the INP together)."""
        try:
            d = json.loads(text)
            return NightInputs(str(d["config"]), str(d["network"]), str(d["demand"]))
        except (ValueError, KeyError, TypeError):
            return None

    def changed(self, then: "NightInputs | None", site: Site) -> list[str]:
        """What differs from ``then`` (the inputs a stored run started with), in words."""
        paths = {"config": site.cfg.path, "network": site.cfg.network,
                 "demand": site.cfg.demand.history if site.cfg.demand else "-"}
        if then is None:
            return ["the run was started by an earlier release, which kept no hashes of its inputs"]
        return [_WHAT[k].format(path=paths[k]) for k in ("config", "network", "demand")
                if getattr(then, k) != getattr(self, k)]


def scenarios_digest(scenarios) -> str:
    """A hash of demand scenarios: names, weights and multipliers (rounded to 1e-9)."""
    h = hashlib.sha256()
    for s in scenarios:
        h.update(repr((s.name, round(float(s.weight), 9),
                       sorted((k, tuple(round(float(v), 9) for v in vals))
                              for k, vals in s.patterns.items()))).encode())
    return h.hexdigest()[:16]


def night_inputs(site: Site, scenarios) -> NightInputs:
    """The inputs of a night on ``scenarios`` (the night's demand days)."""
    demand = scenarios_digest(scenarios) if site.cfg.demand is not None else ""
    return NightInputs(_sha(site.cfg.path.read_bytes()), _sha(site.cfg.network.read_bytes()), demand)


def pin_network(site: Site, folder: Path) -> Site:
    """The site reading a copy of its INP that no edit can reach.

    The copy is ``<folder>/inputs/<hash>/<the INP's name>`` (the name kept: it is what
    ``run.json`` and the report show). Raises InputError when the INP changed since the
    site was loaded (an edit in the instant between the two reads).
    """
    data = site.cfg.network.read_bytes()
    digest = _sha(data)
    copy = folder / "inputs" / digest / site.cfg.network.name
    if not copy.is_file() or copy.read_bytes() != data:
        copy.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=copy.parent, prefix=f".{copy.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:  # bytes: an INP may be Latin-1
            f.write(data)
        os.replace(tmp, copy)
    if site.cfg.config_hash != _sha(site.cfg.path.read_bytes() + data):
        raise InputError(f"{site.cfg.path}: the site config or its network model "
                         f"({site.cfg.network}) changed between reading and pinning them, as "
                         "the night started; nothing was done: run the night again")
    cfg = replace(site.cfg, network=copy)
    return Site(cfg, replace(site.info, path=copy))


def network_changed(site: Site, original: Path) -> bool:
    """Whether the INP at ``original`` differs now from the pinned copy the site reads."""
    try:
        return original.read_bytes() != site.cfg.network.read_bytes()
    except OSError:
        return True
