"""The compiled tick (``ecp210/native.py``, ``setup.py``): when it is used, and that it computes
exactly what the pure-Python modules compute."""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ecp210 import native
from ecp210.rig.logread import read_log
from ecp210.rig.loop import TIMING_FIELDS

TESTS = Path(__file__).parent


def test_pure_on_request_and_bad_values_named() -> None:
    assert native.decide({"ECP210_PURE": "1"}, None) == (False, "pure Python (ECP210_PURE=1)")
    assert native.decide({"ECP210_PURE": "0"}, None) == (True, "")
    assert native.decide({}, None) == (True, "")
    with pytest.raises(ValueError, match="ECP210_PURE = 'yes': must be 0 or 1"):
        native.decide({"ECP210_PURE": "yes"}, None)


def test_an_edited_source_is_never_shadowed_by_its_compiled_copy(tmp_path: Path) -> None:
    src = tmp_path / "exact.py"
    src.write_text("X = 1\n")
    record = {"sources": {str(src): native.digest(src)}}
    assert native.decide({}, record) == (True, "")
    src.write_text("X = 2\n")
    use, why = native.decide({}, record)
    assert not use and str(src) in why and "pip install -e ." in why
    src.unlink()
    assert native.decide({}, record)[0] is False
    assert native.decide({}, {"sources": None})[0] is False


def test_the_pure_finder_loads_the_source_of_a_compiled_module(tmp_path: Path) -> None:
    (tmp_path / "leaf.py").write_text("WHERE = 'source'\n")
    finder = native.PureFinder(["pkg.leaf"])
    spec = finder.find_spec("pkg.leaf", [str(tmp_path)])
    assert spec is not None and spec.origin == str(tmp_path / "leaf.py")
    assert isinstance(spec.loader, importlib.machinery.SourceFileLoader)
    assert finder.find_spec("pkg.other", [str(tmp_path)]) is None


def test_the_build_compiled_every_module_of_the_tick_when_asked_to() -> None:
    """CI installs with ``ECP210_COMPILE=1``: there the tick must really be compiled."""
    if os.environ.get("ECP210_COMPILE") != "1":
        pytest.skip("ECP210_COMPILE=1 not set: the build may have fallen back to pure Python")
    assert native.compiled() and native.describe() == "compiled (mypyc)"
    for name in native.COMPILED:
        spec = importlib.util.find_spec(name)
        assert spec is not None
        assert isinstance(spec.loader, importlib.machinery.ExtensionFileLoader), name


def _cli_run(tmp_path: Path, controller: str, pure: bool) -> Path:
    out = tmp_path / f"{controller}-{'pure' if pure else 'native'}.mcap"
    env = {**os.environ, "ECP210_PURE": "1" if pure else "0"}
    res = subprocess.run([sys.executable, "-m", "ecp210.rig.cli", "run", "--config", "paper",
                          "--controller", controller, "--duration", "3", "--out", str(out)],
                         env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    return out


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["smc-hinf", "pi"])
def test_compiled_and_pure_runs_log_bit_identical_ticks(tmp_path: Path, controller: str) -> None:
    """The paper's lockstep experiment (plant, firmware, controller, safety, MCAP): every logged
    value but the timing columns is the same float in both builds."""
    if not native.compiled():
        pytest.skip("the tick is not compiled in this install: nothing to compare")
    logs = [read_log(_cli_run(tmp_path, controller, pure)) for pure in (True, False)]
    starts = [next(e.text for e in log.events if e.kind == "start") for log in logs]
    assert starts[0].endswith("tick pure Python (ECP210_PURE=1)")
    assert starts[1].endswith("tick compiled (mypyc)")
    pure, comp = (log.ticks for log in logs)
    assert set(pure) == set(comp) and len(pure["seq"]) == len(comp["seq"]) == 3000
    assert np.ptp(pure["x2"]) > 1e-3  # the carts moved
    for name in pure:
        if name not in TIMING_FIELDS:
            assert np.array_equal(pure[name], comp[name], equal_nan=True), name


@pytest.mark.slow
def test_pure_marked_tests_pass_in_a_pure_interpreter() -> None:
    """The tests that patch the tick's internals (skipped beside compiled modules) run in a
    pure-Python interpreter."""
    if not native.compiled():
        pytest.skip("not compiled: the pure-marked tests ran in this session directly")
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "pure", "-p",
                          "no:cacheprovider", str(TESTS)], env={**os.environ, "ECP210_PURE": "1"},
                         cwd=TESTS.parent, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:]
    summary = res.stdout.strip().splitlines()[-1]
    passed = re.search(r"(\d+) passed", summary)
    assert passed is not None and int(passed.group(1)) >= 7, summary
    assert "skipped" not in summary and "failed" not in summary, summary
