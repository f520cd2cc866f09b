"""Configuration: shipped files load, bad values are rejected with one line naming the key."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from ecp210.errors import ConfigError
from ecp210.rig.config import Config, config_from_dict, dump_config, load_config
from ecp210.rig.telemetry.reader import read_log

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def test_defaults_are_table1_and_section6() -> None:
    cfg = load_config(CONFIGS / "paper.toml")
    assert cfg == Config()  # the file only spells out the defaults
    m = cfg.model
    assert (m.m1, m.m2, m.c, m.sigma01, m.sigma02, m.fc1, m.fc2, m.k) == (
        1.0, 0.6, 0.01, 10.0, 17.0, 0.1, 0.1, 375.0)
    c = cfg.controller
    assert (c.beta, c.lam, c.delta0, c.alpha, c.p, c.x2d) == (0.35, 0.05, 0.1, 10.0, 10.0, 0.02)
    o = cfg.observer
    assert (o.k1, o.k2, o.k3, o.k4, o.k5, o.k6, o.k7, o.k8) == (1, 7, 1, 10, 1, 7, 1, 10)
    assert (cfg.hinf.gamma, cfg.hinf.rho, cfg.hinf.eps) == (1.0, 1.0, 0.0)


def test_w1_and_k105_configs() -> None:
    w1 = load_config(CONFIGS / "w1.toml")
    assert w1.plant.w1.kind == "sine" and w1.plant.w1.amplitude == 0.03
    assert w1.plant.w1(math.pi / 2) == pytest.approx(0.03)
    k = load_config(CONFIGS / "k105.toml")
    assert k.plant.k == 105.0 and k.model.k == 375.0


def test_shipped_names_resolve() -> None:
    assert load_config("k105").plant.k == 105.0


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[plant]\nm1 = 0.0\n", "[plant] m1 = 0.0: must be a finite number in [0.001, 1000] (kg)"),
        ("[model]\nk = -1.0\n", "[model] k = -1.0: must be a finite number >= 0"),
        ("[model]\nsigma01 = -0.5\n", "[model] sigma01 = -0.5"),
        ("[plant]\nm2 = nan\n", "[plant] m2 = nan"),
        ("[plant]\nm2 = \"heavy\"\n", "[plant] m2 = 'heavy'"),
        ("[plant]\nmass = 1.0\n", "unknown key 'mass'"),
        ("[plantt]\n", "unknown section [plantt]"),
        ("[plant.w1]\nkind = \"square\"\n", "[plant.w1] kind = 'square': must be one of"),
        ("[controller]\ndelta0 = 0.0\n", "[controller] delta0 = 0.0"),
        ("[controller]\nbeta = -0.35\n", "[controller] beta = -0.35"),
        ("[controller]\ntype = \"lqg\"\n", "'place', 'lqr' or 'python:"),
        ("[hinf]\ngamma = 0\n", "[hinf] gamma = 0"),
        ("[hinf]\nP = [[1.0, 2.0], [3.0, 4.0]]\n", "4x4 array"),
        ("[loop]\nrate = true\n", "[loop] rate = True"),
        ("[safety]\nx1_min = 0.1\n", "x1_min = 0.1: must be < x1_max"),
        ("[log]\nflush = 1.0\n", "[log] flush = 1.0"),
        ("plant = 3\n", "[plant]: must be a table"),
        ("[plant\n", "not valid TOML"),
    ],
)
def test_bad_values_rejected_with_one_line(tmp_path: Path, text: str, needle: str) -> None:
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    assert needle in msg
    assert "\n" not in msg
    assert str(p) in msg


def test_asymmetric_P_rejected() -> None:
    P = [[1.0, 2.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    with pytest.raises(ConfigError, match="symmetric"):
        config_from_dict({"hinf": {"P": P}})


def test_dump_round_trips(tmp_path: Path) -> None:
    cfg = load_config(CONFIGS / "w1.toml").with_overrides(controller={"x2d": 0.01})
    back = load_config(write(tmp_path, dump_config(cfg)))
    assert back == cfg
    assert back.controller.x2d == 0.01


def test_override_is_validated() -> None:
    with pytest.raises(ConfigError, match="x2d"):
        Config().with_overrides(controller={"x2d": float("inf")})


def test_missing_file_names_it() -> None:
    with pytest.raises(ConfigError, match=r"nope\.toml"):
        load_config("nope.toml")


def test_a_folder_named_like_a_shipped_config_does_not_shadow_it(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch
                                                                ) -> None:
    (tmp_path / "k105").mkdir()  # e.g. an output folder of an experiment
    monkeypatch.chdir(tmp_path)
    assert load_config("k105").plant.k == 105.0


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ecp210", *args], capture_output=True,
                          text=True, timeout=60, cwd=cwd)


def test_a_path_that_does_not_exist_is_refused_not_replaced_by_a_shipped_config(
        tmp_path: Path) -> None:
    run = cli("run", "--config", "/nonexistent/dir/paper.toml", "--duration", "0.01",
              "--out", "", cwd=tmp_path)
    last = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(last) == 1
    assert "/nonexistent/dir/paper.toml" in last[0] and "not found" in last[0]
    with pytest.raises(ConfigError, match="not found"):
        load_config("./paper.toml")  # a folder in it: a path, even the working directory
    assert load_config("paper.toml") == load_config("paper")  # a bare name: shipped


@pytest.mark.parametrize(("x2d", "window"), [(0.045, {"x2_max": 0.03}), (-0.05, {})])
def test_a_setpoint_outside_the_travel_window_is_refused(x2d: float, window: dict) -> None:
    with pytest.raises(ConfigError, match=r"\[controller\] x2d = .*travel window"):
        load_config("paper").with_overrides(controller={"x2d": x2d}, safety=window)


def test_beta_violating_the_sliding_condition_is_refused_unless_asked_for(
        tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"beta = 0.01: violates the sliding condition \(18\)"):
        load_config("paper").with_overrides(controller={"beta": 0.01})
    load_config("paper").with_overrides(controller={"beta": 0.01, "type": "pi"})  # no (18)
    cfg = tmp_path / "weak.toml"
    cfg.write_text(dump_config(load_config("paper").with_overrides(
        controller={"beta": 0.01, "sliding_check": "warn"})))
    run = cli("run", "--config", str(cfg), "--duration", "0.05", "--out", "w.mcap", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert any(ln.startswith("WARNING: [controller] beta = 0.01 violates the sliding")
               for ln in run.stderr.splitlines())
    log = read_log(tmp_path / "w.mcap")
    assert [e.text for e in log.events if e.kind == "warning"] == [
        ln.removeprefix("WARNING: ") for ln in run.stderr.splitlines()
        if ln.startswith("WARNING: ")]


def test_config_show_gives_each_unit_and_its_output_loads_back(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``ecp210 config show``: every key with its unit as a TOML comment, and the text is still
    a config file that loads to the same configuration."""
    from ecp210.rig.cli.main import main

    assert main(["config", "show", "paper"]) == 0
    shown = capsys.readouterr().out
    for line in ("k = 375.0  # N/m", "delay = 0.0  # s", "force_limit = 10.0  # N",
                 'integrator = "exact"\n'):
        assert line in shown
    f = tmp_path / "shown.toml"
    f.write_text(shown, encoding="utf-8")
    assert load_config(f) == load_config("paper")
