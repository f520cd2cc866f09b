"""The controller registry: a law of a test module (tests/plugin_law.py, one file) registered
once -- as an entry point of ``ecp210.controller`` or with ``register()`` -- runs with
``ecp210 run``, takes live changes, sweeps and tunes; the built-in laws declare their knobs,
live keys and signals there; no signal is read by a literal position."""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

import ecp210
from ecp210.control.registry import GROUP, Knob, find, names, register, unregister
from ecp210.errors import ConfigError
from ecp210.rig.cli.main import main
from ecp210.rig.lab.sweep import Grid, sweep
from ecp210.rig.remote.change import live_keys, prepare_change
from ecp210.rig.session import controller_for

ROOT = Path(__file__).parents[1]
TESTS = Path(__file__).parent


@pytest.fixture
def p2() -> Iterator[None]:
    """tests/plugin_law.py's law registered for this test."""
    sys.path.insert(0, str(TESTS))
    import plugin_law

    register(plugin_law.LAW)
    try:
        yield
    finally:
        unregister("p2")
        sys.path.remove(str(TESTS))


def p2_file(tmp: Path, **keys: float) -> Path:
    p = tmp / "p2.toml"
    extra = "".join(f"{k} = {v!r}\n" for k, v in keys.items())
    p.write_text(f'[controller]\ntype = "p2"\n\n[controller.options]\nkp = 200.0\n{extra}',
                 encoding="utf-8")
    return p


def test_a_law_of_an_entry_point_runs_with_ecp210_run(tmp_path: Path) -> None:
    """A package on the path whose metadata names ``p2 = plugin_law:LAW`` in the group: `ecp210
    run --controller p2` runs it and logs its signals; cart 2 moves to the setpoint."""
    dist = tmp_path / "site" / "mylab-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mylab\nVersion: 0.1\n",
                                   encoding="utf-8")
    (dist / "entry_points.txt").write_text(f"[{GROUP}]\np2 = plugin_law:LAW\n",
                                           encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(tmp_path / "site"), str(TESTS), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    log = tmp_path / "p2.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "ecp210.rig.cli.main", "run", "--controller", "p2", "--lockstep",
         "--duration", "3", "--out", str(log), "-q"],
        capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    run = ecp210.read_log(log)
    assert {"x2d", "e2", "u_p"} <= set(run.fields)
    assert abs(run.ticks["x2"][-1] - 0.02) < 2e-3  # 20 mm step, a P law's offset
    # without the entry point the name is refused, one line, exit 2
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-m", "ecp210.rig.cli.main", "run", "--controller",
                           "p2", "--lockstep", "--duration", "0.1", "--out", ""],
                          capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    assert proc.returncode == 2 and "'p2'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_registered_law_takes_live_changes_of_its_live_keys(p2: None) -> None:
    cfg = ecp210.load_config(None).with_overrides(controller={"type": "p2"},
                                                  loop={"duration": 0.5})
    keys = live_keys(cfg)
    assert {"reference.x2d", "controller.options.kp", "controller.options.umax"} <= set(keys)
    assert "controller.beta" not in keys and "controller.pd2_kp" not in keys
    session = ecp210.build(cfg.with_overrides(loop={"clock": "lockstep"}), out="")
    try:
        ctrl = session.controller
        change = prepare_change(cfg, ctrl, {"controller.options.kp": 50.0,
                                            "reference.x2d": 0.01}, 1)
        assert change.config.controller.options == {"kp": 50.0}
        assert change.controller is not None
        change.controller(0.4)
        sample = ecp210.Sample(0, 0.5, 0.0, 0.0, 0)
        out = ctrl.step(0.5, sample)
        assert out.u == pytest.approx(50.0 * 0.01)
    finally:
        session.close()
    with pytest.raises(Exception, match="not live-settable"):
        prepare_change(cfg, None, {"controller.beta": 1.0}, 2)
    with pytest.raises(Exception, match="must be a finite number > 0"):
        prepare_change(cfg, None, {"controller.options.kp": -1.0}, 3)


def test_a_registered_law_sweeps_through_single_runs(p2: None) -> None:
    cfg = ecp210.load_config(None).with_overrides(controller={"type": "p2"},
                                                  loop={"duration": 2.0}, log={"out": ""})
    res = sweep(cfg, Grid(k=(200.0, 375.0)), name="p2", jobs=1)
    assert res.backend == "runs"
    single = ecp210.run(cfg.with_overrides(plant={"k": 200.0}, loop={"clock": "lockstep"}),
                        out="")
    assert res.metric("steady_error")[0] == pytest.approx(single.metrics().steady_error,
                                                          abs=1e-12)
    with pytest.raises(ConfigError, match="has no kernel"):
        sweep(cfg, Grid(k=(200.0,)), backend="kernel")


def test_a_registered_law_tunes_its_own_knobs(p2: None, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cma")
    out = tmp_path / "t.toml"
    rc = main(["tune", "--start", str(p2_file(tmp_path)), "--n", "1", "1", "1", "1",
               "--duration", "1", "--budget", "3", "--popsize", "2", "--jobs", "1",
               "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    written = tomllib.loads(out.read_text(encoding="utf-8"))
    assert written.keys() == {"controller"}
    assert set(written["controller"]) == {"type", "options"}
    assert set(written["controller"]["options"]) == {"kp"}
    assert 10.0 <= written["controller"]["options"]["kp"] <= 1000.0


def test_a_law_s_own_settings_are_checked_with_its_units(p2: None, tmp_path: Path) -> None:
    cfg = ecp210.load_config(p2_file(tmp_path, umax=2.5))
    assert cfg.controller.options == {"kp": 200.0, "umax": 2.5}
    with pytest.raises(ConfigError, match=r"\[controller.options\] kp = -1.0: must be a finite "
                       r"number > 0 \(N/m\)"):
        cfg.with_overrides(controller={"options": {"kp": -1.0}})
    with pytest.raises(ConfigError, match="unknown key 'ki'"):
        cfg.with_overrides(controller={"options": {"ki": 1.0}})
    with pytest.raises(ConfigError, match="has no settings of its own"):
        cfg.with_overrides(controller={"type": "pd1"})
    assert ecp210.load_config(None).controller.options == {}


def test_a_law_is_refused_with_one_line_when_it_is_not_one() -> None:
    pd1 = find("pd1")
    assert pd1 is not None
    with pytest.raises(ConfigError, match="already registered"):
        register(dataclasses.replace(pd1, doc="another pd1"))
    with pytest.raises(ConfigError, match="must be one of"):
        ecp210.load_config(None).with_overrides(controller={"type": "nope"})
    with pytest.raises(ConfigError, match="one sign"):
        Knob("controller", ("place_poles",), -1.0, 1.0, True, "", index=0)
    assert names()[:3] == ("smc-hinf", "hinf", "smc")


def test_the_built_in_laws_declare_what_the_tools_read() -> None:
    for name in names():
        law = find(name)
        assert law is not None
        cfg = ecp210.load_config(None).with_overrides(controller={"type": name})
        ctrl = controller_for(cfg)
        assert tuple(ctrl.fields) == law.fields, name
        assert all(k in cfg.controller.to_dict() for k in (*law.settings, *law.live)), name
        assert law.knobs, name
        for k in law.knobs:
            if k.section == "controller":
                assert k.keys[0] in law.settings, (name, k.name)


LITERAL = re.compile(r"\b(sig|signals|sg)\[\s*-?\d+\s*\]")


def test_no_signal_is_read_by_a_literal_position() -> None:
    hits = []
    for folder in ("control", "rig", "drivers", "sim"):
        for f in (ROOT / folder).rglob("*.py"):
            for n, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1):
                if LITERAL.search(line):
                    hits.append(f"{f.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_the_safety_contract_reads_the_velocity_estimates_by_name() -> None:
    """Output.v1 / v2 of a built-in law are q̂2 / q̂4 of its signals, found by name."""
    for name in ("smc-hinf", "pd2"):
        ctrl = controller_for(ecp210.load_config(None).with_overrides(
            controller={"type": name}))
        ctrl.reset(ecp210.Sample(0, 0.0, 0.0, 0.0))
        for k in range(500):
            out = ctrl.step(k * 1e-3, ecp210.Sample(k, k * 1e-3, 1e-3 * k / 500, 0.0))
        sig = dict(zip(ctrl.fields, out.signals, strict=True))
        assert out.v1 == sig["q2"] != 0.0 and out.v2 == sig["q4"], name
