"""Every configuration or INP mistake: a message naming file, key (or line) and what was
expected; exit code 2; no traceback."""

from __future__ import annotations

import forkcli
import pytest
from conftest import NET3_INP, site_text

from wdn_control.errors import ConfigError, NetworkError
from wdn_control.model.site import load_site

BAD = [
    ("missing_network", ((str(NET3_INP), "/nonexistent/net.inp"),), "[site] network", "net.inp: not found"),
    ("unknown_pump", (('id = "335"', 'id = "999"'),), "[[pumps]][2] id", "unknown pump '999'"),
    ("unknown_sensor", (('sensor = "40"', 'sensor = "4000"'),), "[[pumps]][2] sensor", "unknown junction '4000'"),
    ("empty_grid", (("lower = { min = 2.0, max = 6.0", "lower = { min = 7.0, max = 6.0"),),
     "[[pumps]][2] lower.max", "empty grid"),
    ("lower_above_upper", (("lower = { min = 2.0, max = 6.0", "lower = { min = 9.0, max = 12.0"),),
     "[[pumps]][2] lower", "entirely at or above the upper grid"),
    ("bad_time", (('start = "19:00", end = "23:00"', 'start = "19:00", end = "25:00"'),),
     "[tariff] blocks[3].end", 'clock time "HH:MM"'),
    ("unknown_key", (("seed = 1", "seed = 1\nsede = 2"),), "[optimizer] sede", "unknown key"),
    ("bad_type", (("budget = 200", 'budget = "lots"'),), "[optimizer] budget", "expected an integer"),
    ("bad_acq", (('acquisition = "ei"', 'acquisition = "ucb"'),), "[optimizer] acquisition", "one of ei, aei, lcb"),
    ("bad_local", (("seed = 1", "seed = 1\nlocal_points = -5"),), "[optimizer] local_points",
     "expected an integer >= 0"),
    ("bad_rule", (("seed = 1", 'seed = 1\nfeasibility_rule = "maybe"'),), "[optimizer] feasibility_rule",
     "one of threshold, product, svm"),
    ("bad_p_min", (("seed = 1", "seed = 1\np_min = 1.0"),), "[optimizer] p_min", "expected a number < 1"),
    ("bad_perturb_target", (("seed = 1", "seed = 1\ntrust_perturb_target = 1.5"),),
     "[optimizer] trust_perturb_target", "expected a number <= 1.0"),
    ("bad_step", (("step = 0.1 }\n\n# Pump 335", "step = 0.3 }\n\n# Pump 335"),), "[[pumps]][1] upper.step",
     "divides max - min"),
    ("tariff_gap", (('{ start = "19:00", end = "23:00", price = 0.16 },\n', ''),), "[tariff] blocks",
     "without gaps"),
    ("bypass", (('bypass = ["330"]', 'bypass = ["331x"]'),), "[[pumps]][2] bypass", "unknown link"),
    ("demand_pattern", (('patterns = ["1"]', 'patterns = ["99"]'),), "[demand] columns[1].patterns",
     "unknown pattern '99'"),
    ("demand_tz", (('timezone = "Europe/Rome"', 'timezone = "Mars/Olympus"'),), "[demand] timezone",
     "unknown time zone"),
    ("demand_objective", (('objective = "mean"', 'objective = "cvar:1.5"'),), "[demand] objective",
     "cvar:ALPHA"),
    ("demand_history", (("net3/history.csv", "net3/nope.csv"),), "[demand] history", "nope.csv: not found"),
    ("objective_days_zero", (('mode = "discrete"\n', 'mode = "discrete"\n\n[objective]\ndays = 0\n'),),
     "[objective] days", "expected an integer >= 1"),
    ("objective_days_above_check", (('mode = "discrete"\n', 'mode = "discrete"\n\n[objective]\ndays = 8\n'),),
     "[objective] days", "expected an integer <= 7, got 8: the multi-day check replays 7 days"),
    ("objective_days_text", (('mode = "discrete"\n', 'mode = "discrete"\n\n[objective]\ndays = "week"\n'),),
     "[objective] days", "expected an integer"),
]


@pytest.mark.parametrize("name,edits,key,expect", BAD, ids=[b[0] for b in BAD])
def test_config_mistakes(tmp_path, name, edits, key, expect):
    p = tmp_path / "site.toml"
    p.write_text(site_text(*edits))
    with pytest.raises(ConfigError) as ei:
        load_site(p)
    msg = str(ei.value)
    assert str(p) in msg and f"{key}:" in msg and expect in msg, msg


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_site(tmp_path / "nope.toml")


def test_not_toml(tmp_path):
    p = tmp_path / "site.toml"
    p.write_text("[site\nname=")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_site(p)


def _inp_variant(tmp_path, kind: str):
    src = NET3_INP.read_text()
    p = tmp_path / f"{kind}.inp"
    if kind == "truncated":
        p.write_text(src[: len(src) // 3])
    elif kind == "malformed":
        p.write_text(src.replace("[PIPES]\n", "[PIPES]\n 9999  NOPE  10  100 12 100\n", 1))
    elif kind == "garbage":
        p.write_text("this is not an EPANET file\n")
    return p


@pytest.mark.parametrize("kind,expect", [
    ("truncated", "line "), ("malformed", "line 116: Error 203: undefined node NOPE"),
    ("garbage", "no network found"), ("missing", "missing.inp: not found")])
def test_bad_inp(tmp_path, kind, expect):
    p = _inp_variant(tmp_path, kind) if kind != "missing" else tmp_path / "missing.inp"
    cfg = tmp_path / "site.toml"
    cfg.write_text(site_text((str(NET3_INP), str(p))))
    exc = ConfigError if kind == "missing" else NetworkError
    with pytest.raises(exc) as ei:
        load_site(cfg)
    assert str(p) in str(ei.value) and expect in str(ei.value), str(ei.value)


def _cli(*args):
    return forkcli.run([*args], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.slow
def test_cli_config_error_exit_2_no_traceback(tmp_path):
    p = tmp_path / "site.toml"
    p.write_text(site_text(('id = "335"', 'id = "999"')))
    r = _cli("evaluate", "--config", str(p))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr + r.stdout
    assert "[[pumps]][2] id" in r.stderr and "unknown pump" in r.stderr


@pytest.mark.slow
def test_cli_bad_inp_exit_2_no_traceback(tmp_path):
    p = _inp_variant(tmp_path, "malformed")
    r = _cli("info", str(p))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr + r.stdout
    assert "undefined node NOPE" in r.stderr and "line 116" in r.stderr


@pytest.mark.parametrize("key,shown", [
    ("optimizer.budget", "[optimizer] budget"), ("pumps[1].sensor", "[[pumps]][2] sensor"),
    ("pumps[0].periods[1].start", "[[pumps]][1] periods[2].start"), ("pumps", "[[pumps]]"),
    ("tariff.blocks[0].end", "[tariff] blocks[1].end"), ("demand", "[demand]"), ("-", "")])
def test_keys_shown_as_in_the_file(key, shown):
    from wdn_control.errors import format_key

    assert format_key(key) == shown
    msg = str(ConfigError("site.toml", key, "expected x, got y"))
    assert msg == (f"site.toml: {shown}: expected x, got y" if shown else "site.toml: expected x, got y")
