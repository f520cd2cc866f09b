"""The lab tools run a file as it is written: ``ecp210 experiment sweep --config FILE`` and
``ecp210 tune --start FILE`` take its ``[plant]`` as the grid's base and its ``[model]`` as the
controller's, follow its ``[reference]`` in every scenario or refuse it in one line; ``tune``
searches the knobs of the law it starts from and no other setting."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import ecp210
from ecp210.rig.cli.main import main
from ecp210.rig.lab.experiment import study_config, variant_of
from ecp210.rig.lab.kernel import trajectories
from ecp210.rig.lab.knobs import knob_tables
from ecp210.rig.lab.sweep import load_result

ONE = ["--n", "1", "1", "1", "1", "--axis", "k=off"]
"""One scenario: the Fc and m2 factors 1, no w1: the file's own plant."""
DURATION = 3.0


def identified(tmp: Path, extra: str = "") -> Path:
    p = tmp / "identified.toml"
    p.write_text("[plant]\nm1 = 1.1\nfc2 = 0.15\nk = 300.0\n\n[model]\nm1 = 1.1\n\n"
                 f"[controller]\ntype = \"smc-hinf\"\n{extra}", encoding="utf-8")
    return p


def single_run(path: Path, tmp: Path) -> tuple[Any, np.ndarray]:
    """``ecp210 run --config FILE --lockstep`` of ``path``: its metrics and measured x2."""
    log = tmp / f"{path.stem}-single.mcap"
    assert main(["run", "--config", str(path), "--lockstep", "--duration", str(DURATION),
                 "--out", str(log), "-q"]) == 0
    cfg = ecp210.load_config(path).with_overrides(loop={"duration": DURATION,
                                                        "clock": "lockstep"})
    return ecp210.run(cfg, out=""), ecp210.read_log(log).ticks["x2"]


def swept(path: Path, tmp: Path, *extra: str) -> Any:
    out = tmp / f"sweep-{path.stem}-{len(extra)}"
    assert main(["experiment", "sweep", "--config", str(path), *ONE, "--duration",
                 str(DURATION), "--out", str(out), "--jobs", "1", "-q", *extra]) == 0
    return load_result(out / f"sweep-{path.stem}.npz")


def test_a_one_scenario_sweep_of_a_file_is_its_single_run(tmp_path: Path) -> None:
    path = identified(tmp_path)
    res, x2 = single_run(path, tmp_path)
    nominal = ecp210.run(ecp210.load_config("paper").with_overrides(
        loop={"duration": DURATION, "clock": "lockstep"}), out="")
    assert np.max(np.abs(nominal.ticks["x2"] - x2)) > 1e-5  # the file's plant and model act
    m = res.metrics()
    for backend in ("kernel", "runs"):
        r = swept(path, tmp_path, "--backend", backend)
        assert r.backend == backend and r.grid.size == 1
        assert float(r.metric("steady_error").flat[0]) == pytest.approx(m.steady_error,
                                                                        abs=1e-9)
        assert float(r.metric("settle_time").flat[0]) == pytest.approx(
            m.settle_time, abs=1e-9, nan_ok=True)
        assert float(r.metric("overshoot").flat[0]) == pytest.approx(m.overshoot, abs=1e-9)
    cfg = study_config(variant_of(str(path)), DURATION)
    assert cfg.plant.m1 == 1.1 and cfg.model.m1 == 1.1 and cfg.plant.k == 300.0
    _, X2, _, ends, codes = trajectories(cfg, [cfg.plant])
    assert codes[0] == 0 and ends[0] == len(x2)
    assert np.max(np.abs(X2[0] - x2)) <= 1e-9


def test_a_reference_profile_runs_in_every_scenario_or_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = identified(tmp_path, '\n[reference]\nprofile = "0.01@1.5, 0.02@1.5"\n')
    res, x2 = single_run(path, tmp_path)
    assert abs(x2[1400] - 0.01) < abs(x2[1400] - 0.02)  # the profile's first step is followed
    r = swept(path, tmp_path)
    assert r.backend == "runs"
    assert float(r.metric("steady_error").flat[0]) == pytest.approx(res.metrics().steady_error,
                                                                    abs=1e-9)
    capsys.readouterr()
    for extra in (["--backend", "kernel"], ["--axis", "x2d=0.01:0.02:2"]):
        rc = main(["experiment", "sweep", "--config", str(path), *ONE, "--duration", "1",
                   "--out", str(tmp_path / "refused"), *extra])
        err = capsys.readouterr().err
        assert rc == 2 and "[reference]" in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("start, knobs", [
    ("pd1", {"pd1_kp", "pd1_kd"}),
    ("lqr", {"lqr_q", "lqr_r"}),
    ("place", {"place_poles"}),
    ("pi", {"pi_kp", "pi_ki"}),
])
def test_tune_changes_only_the_knobs_of_the_law_it_starts_from(
        start: str, knobs: set[str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cma")
    out = tmp_path / "t.toml"
    rc = main(["tune", "--start", start, *ONE, "--duration", "1", "--budget", "5",
               "--popsize", "4", "--sigma", "0.3", "--jobs", "1", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    written = tomllib.loads(out.read_text(encoding="utf-8"))
    assert written.keys() == {"controller"}
    assert set(written["controller"]) == {"type", *knobs}
    was = study_config(variant_of(start), 1.0).to_dict()
    now = ecp210.load_config(out).with_overrides(loop={"duration": 1.0},
                                                 log={"out": ""}).to_dict()
    changed = {(s, k) for s in was for k in was[s] if was[s][k] != now[s][k]}
    assert {k for _, k in changed} <= knobs and {s for s, _ in changed} <= {"controller"}


def test_the_documented_search_spaces_are_the_registry_s() -> None:
    """docs/report.md's knob tables are generated (``python tools/knob_tables.py``)."""
    text = (Path(__file__).parents[1] / "docs" / "report.md").read_text(encoding="utf-8")
    block = text.split("<!-- begin knobs -->\n")[1].split("<!-- end knobs -->")[0]
    assert block.rstrip("\n") == knob_tables()
