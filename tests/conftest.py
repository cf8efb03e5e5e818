"""Shared fixtures: the sample sites, opened once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from wdn_control.model.site import Site, load_site
from wdn_control.simulation.evaluator import Evaluator

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "deployments" / "demo" / "site.toml"
NET6 = ROOT / "deployments" / "net6" / "site.toml"
NET3_INP = ROOT / "sample_networks" / "net3" / "Net3.inp"


@pytest.fixture(scope="session")
def demo_site() -> Site:
    return load_site(DEMO)


@pytest.fixture(scope="session")
def demo_eval(demo_site: Site):
    ev = Evaluator(demo_site.cfg, demo_site.info)
    yield ev
    ev.close()


@pytest.fixture(scope="session")
def net6_site() -> Site:
    return load_site(NET6)


@pytest.fixture(scope="session")
def net6_eval(net6_site: Site):
    ev = Evaluator(net6_site.cfg, net6_site.info)
    yield ev
    ev.close()


def site_text(*replace: tuple[str, str]) -> str:
    """The demo config's text with some lines replaced (old, new), network path absolute."""
    text = DEMO.read_text().replace('"../../sample_networks/net3/Net3.inp"', f'"{NET3_INP}"')
    text = text.replace('"../../sample_networks/', f'"{ROOT}/sample_networks/')
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    return text
