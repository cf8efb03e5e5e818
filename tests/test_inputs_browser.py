"""The README's test command on a machine without Chromium: the browser tests are
skipped, saying why and how to install it; with WDN_REQUIRE_BROWSER=1 (CI) they fail."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import ROOT


def _pytest_without_browser(**env):
    e = {k: v for k, v in os.environ.items() if k != "WDN_REQUIRE_BROWSER"}
    e.update(WDN_CHROMIUM=str(ROOT / "no-such-browser"), **env)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "tests/test_report.py", "-k", "chromium"], cwd=ROOT, env=e,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_no_browser_skips_with_reason():
    r = _pytest_without_browser()
    assert r.returncode == 0, r.stdout[-3000:]
    assert "2 skipped" in r.stdout and "passed" not in r.stdout and "failed" not in r.stdout
    assert "browser tests skipped" in r.stdout and "apt-get install chromium" in r.stdout


@pytest.mark.slow
def test_no_browser_fails_when_required():
    r = _pytest_without_browser(WDN_REQUIRE_BROWSER="1")
    assert r.returncode == 1, r.stdout[-3000:]
    assert "2 error" in r.stdout and "WDN_REQUIRE_BROWSER=1" in r.stdout
