"""Shared fixtures: the sample sites, opened once per test session."""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from wdn_control.model.site import Site, load_site
from wdn_control.ops.publish import repoint_latest
from wdn_control.ops.store import Store
from wdn_control.simulation.evaluator import Evaluator

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "deployments" / "demo" / "site.toml"
NET6 = ROOT / "deployments" / "net6" / "site.toml"
NET3_INP = ROOT / "sample_networks" / "net3" / "Net3.inp"


REQUIRE_BROWSER = "WDN_REQUIRE_BROWSER"
INSTALL_BROWSER = "apt-get install chromium"


def find_chromium() -> str | None:
    """The headless browser: ``WDN_CHROMIUM`` (a name or a path), else chromium on PATH."""
    wanted = os.environ.get("WDN_CHROMIUM")
    if wanted:
        return shutil.which(wanted)
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="session")
def chromium() -> str:
    """Chromium for the report tests. Without it they are skipped, saying how to install
    it, unless ``WDN_REQUIRE_BROWSER=1`` (CI): then a missing browser fails."""
    exe = find_chromium()
    if exe is None:
        why = (f"no Chromium on this machine, so the report is not opened in a browser; "
               f"install it with `{INSTALL_BROWSER}` (or set WDN_CHROMIUM to its path)")
        if os.environ.get(REQUIRE_BROWSER) == "1":
            pytest.fail(f"{REQUIRE_BROWSER}=1 and {why}", pytrace=False)
        pytest.skip(why)
    return exe


def pytest_xdist_auto_num_workers(config) -> int:
    """``-n auto``: one test process more than the cores this run may use. The fault tests
    wait on purpose (a stopped worker's time limit, a night's deadline, a signal's
    effect) while a core idles; the extra process fills those waits."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return cores + 1


def pytest_terminal_summary(terminalreporter) -> None:
    """Say it at the end, even under -q: the browser tests were skipped, and why. Read from
    the skip reports, which pytest-xdist's workers send back to this process (the
    fixture's own note stays in the worker that skipped)."""
    skipped = [r for r in terminalreporter.stats.get("skipped", []) if "no Chromium" in str(r.longrepr)]
    if skipped:
        lr = skipped[0].longrepr
        why = (lr[2] if isinstance(lr, tuple) else str(lr)).removeprefix("Skipped: ")
        terminalreporter.write_line(f"browser tests skipped ({len(skipped)} test(s) "
                                    f"needing Chromium): {why}", yellow=True)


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


def shared_folder(tmp_path_factory, name: str, build: Callable[[Path], object]) -> Path:
    """A folder built once per test run and shared by every pytest-xdist worker.

    The first worker to ask calls ``build(folder)`` on an empty folder, under a lock;
    the others wait for it and get the finished folder (built where it stays: paths
    written into it hold). A build that raises leaves nothing, so the next test to ask
    builds it again (and fails the same way). Without xdist it is a folder of the
    session's temp directory, built once. Tests must only read it.
    """
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the run's own temp directory, above each worker's
    root = base / "shared"
    root.mkdir(exist_ok=True)
    folder, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            try:
                build(folder)
            except BaseException:
                shutil.rmtree(folder, ignore_errors=True)
                raise
            done.touch()
    return folder


@pytest.fixture(scope="session")
def demo_report(demo_site, tmp_path_factory):
    """A small optimisation of the demo, written as a run folder (run.json, exports,
    report.html); returns the folder and run.json's content. Built once per test run
    (:func:`shared_folder`); the tests only read it."""
    import json

    from wdn_control.ops.jobs import optimize_folder, plan_of

    def build(d: Path) -> None:
        optimize_folder(demo_site, d / "run", plan_of(demo_site, budget=12, seed=4))

    out = shared_folder(tmp_path_factory, "demo_report", build) / "run"
    return out, json.loads((out / "run.json").read_text())


def proc_state(pid: int) -> str:
    """A process's state as ``/proc`` has it (its main thread's): R on a CPU or waiting
    for one, S asleep (a pool worker waiting for a task sleeps in a read of its queue),
    Z a zombie, T stopped; "" gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return ""


def dump_dom(chromium: str, path: Path, tmp_path: Path, *flags: str) -> str:
    """The page at ``path`` as headless Chromium has it after its scripts ran (offline:
    no host resolves, so a chart that needed the network could not render)."""
    import subprocess

    r = subprocess.run([chromium, *flags, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                        "--no-first-run", "--disable-background-networking",
                        "--disable-component-update", "--disable-sync",
                        f"--user-data-dir={tmp_path / 'chrome'}", "--virtual-time-budget=8000",
                        "--host-resolver-rules=MAP * ~NOTFOUND",
                        "--dump-dom", path.as_uri()], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


@pytest.fixture(scope="session")
def demo_dom(chromium, demo_report, tmp_path_factory) -> str:
    """The DOM of :func:`demo_report`'s report.html in Chromium: dumped once per test run
    (:func:`shared_folder`), read by every test that checks that page as drawn."""
    out, _ = demo_report

    def build(d: Path) -> None:
        (d / "dom.html").write_text(dump_dom(chromium, out / "report.html", d), encoding="utf-8")

    return (shared_folder(tmp_path_factory, "demo_dom", build) / "dom.html").read_text(encoding="utf-8")


def site_text(*replace: tuple[str, str]) -> str:
    """The demo config's text with some lines replaced (old, new), network path absolute."""
    text = DEMO.read_text().replace('"../../sample_networks/net3/Net3.inp"', f'"{NET3_INP}"')
    text = text.replace('"../../sample_networks/', f'"{ROOT}/sample_networks/')
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    return text


def nightly_site(tmp_path: Path, *replace: tuple[str, str], budget: int, margin: float,
                 store: Path | None = None, extra: str = "", cfg: str = "site.toml",
                 n_trees: int = 20) -> Path:
    """A small demo site (3 scenarios, initial design 5, two workers when its executor
    is "processes", whatever the machine's cores) whose [nightly] keeps everything in
    ``tmp_path``; ``replace`` as for :func:`site_text`. Returns the config's path.

    Its forests have ``n_trees`` trees (the demo's default is 100): what a fault test
    checks (a resumed night equal to the uninterrupted one, a clear refusal) does not
    depend on the model's quality, and a night of 20 trees costs half as much. A test
    that needs the optimizer to find cheaper rules asks for 100.

    Its method is the constrained SMBO, not the default's compass first: the custody
    tests need a night that publishes, and from five random points four proposals of the
    model publish on this site, where four compass moves from the design's best find a
    cheaper day that the 7-day check refuses."""
    text = site_text(("scenarios = 7", "scenarios = 3"),
                     ("initial_design = 10",
                      f'initial_design = 5\nn_trees = {n_trees}\nmethod = "constrained"'),
                     ("workers = 0 ", "workers = 2 "), *replace)
    text = text.split("\n[nightly]", 1)[0]  # the demo's own [nightly] (last table) is replaced
    text += f"""
[nightly]
store = "{store or tmp_path / 'store.sqlite'}"
outbox = "{tmp_path}/outbox"
workdir = "{tmp_path}/work"
log = "{tmp_path}/nightly.log"
schedule = "0 2 * * *"
timezone = "Europe/Rome"
budget = {budget}
deadline_minutes = 20
gate_margin = {margin}
{extra}
"""
    p = tmp_path / cfg
    p.write_text(text)
    return p


def clear_error(r, *words: str) -> None:
    """A clean refusal of a finished CLI process: exit 2, no traceback, each word said."""
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)


def fake_runs(tmp_path: Path, k: int, deploy: bool = True) -> list[int]:
    """``k`` done runs whose gate passed, each with a published folder (the files rollback
    and deploy check), deployed in order when ``deploy``; latest -> the last."""
    ids = []
    with Store(tmp_path / "store.sqlite", "demo", create=True) as st:
        for j in range(1, k + 1):
            folder = tmp_path / "outbox" / f"night-{j}"
            folder.mkdir(parents=True)
            for f in ("run.json", "rules.inp", "scada.csv", "report.html"):
                (folder / f).write_text("{}")
            rid = st.start_run("demo", f"2026-12-0{j}", "h", str)
            st.complete_run(rid, dict(gate_passed=1, gate_reason="published", published=str(folder)),
                            ("gate", str(folder), [{"run": j}]) if deploy else None)
            ids.append(rid)
        if deploy:
            repoint_latest(tmp_path / "outbox", folder)
    return ids


def consistent(tmp_path: Path) -> None:
    """The outbox and the store agree: no temporary leftovers, ``latest`` = the store's
    current deployment, every done run's folder whole, every run's indices 0..n-1 once."""
    outbox = tmp_path / "outbox"
    hidden = [p.name for p in outbox.iterdir() if p.name.startswith(".")]
    assert hidden == [], hidden
    with Store(tmp_path / "store.sqlite") as st:
        cur = st.current("demo")
        link = outbox / "latest"
        if cur is None:
            assert not link.exists()
        else:
            assert link.resolve() == Path(cur.folder).resolve()
        for r in st.runs("demo"):
            idx = [e["i"] for e in st.evaluations(r.id)]
            assert idx == list(range(len(idx)))
            if r.status == "done":
                assert (Path(r.published) / "report.html").is_file()
                assert (Path(r.published) / "run.json").is_file()
