"""``ecp210 log repair`` (issue 24): a truncated log, which indexed readers cannot open, repaired
into a complete MCAP that ``rerun mcap check`` passes and mcap's SeekingReader reads with every
tick ``read_log`` recovers, values and events unchanged."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import SeekingReader

import ecp210
from ecp210.rig.cli.main import main


@pytest.fixture(scope="module")
def cut(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 3 s run and a copy of its first 60 % (as SIGKILL leaves a log: no summary, no
    footer, a chunk cut in the middle). Chunks of 16 kB, so the cut keeps whole chunks however
    fast the run was (a chunk is also closed every ``[log] flush`` s of wall time)."""
    d = tmp_path_factory.mktemp("repair")
    full = d / "run.mcap"
    cfg = ecp210.load_config("paper").with_overrides(log={"chunk_size": 16384})
    ecp210.run(cfg, duration=3.0, out=full)
    data = full.read_bytes()
    truncated = d / "cut.mcap"
    truncated.write_bytes(data[:len(data) * 6 // 10])
    return full, truncated


def _recovered(path: Path) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ecp210.read_log(path)


def _rerun_check(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rerun", "mcap", "check", "--full", str(path)],
                          capture_output=True, text=True, timeout=120)


def test_a_truncated_log_is_closed_to_indexed_readers(cut: tuple[Path, Path]) -> None:
    _, truncated = cut
    with open(truncated, "rb") as f, pytest.raises(Exception):  # noqa: B017 (mcap's own)
        list(SeekingReader(f).iter_messages())
    assert _rerun_check(truncated).returncode != 0


def test_repair_writes_every_recovered_tick_into_a_file_rerun_and_mcap_index(
        cut: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    full, truncated = cut
    recovered = _recovered(truncated)
    assert 0 < len(recovered) < len(_recovered(full))  # the cut lost the end, kept the rest
    out = tmp_path / "fixed.mcap"
    assert main(["log", "repair", str(truncated), "--out", str(out)]) == 0
    said = capsys.readouterr()
    assert "truncated" in said.err and f"{len(recovered)} ticks" in said.out

    check = _rerun_check(out)
    assert check.returncode == 0, check.stdout + check.stderr
    assert "/ecp210/tick" in check.stdout

    with open(out, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        ticks = list(reader.iter_messages(topics=["/ecp210/tick"]))
        events = list(reader.iter_messages(topics=["/ecp210/event"]))
    assert len(ticks) == len(recovered)
    assert len(events) == len(recovered.events)
    times = [m.log_time for _, _, m in ticks]
    assert times == sorted(times)

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # complete: no truncation warning
        again = ecp210.read_log(out)
    assert not again.truncated and again.fields == recovered.fields
    for name in recovered.fields:
        assert np.array_equal(again.ticks[name], recovered.ticks[name], equal_nan=True), name
    assert [(e.t, e.kind, e.text) for e in again.events] == [
        (e.t, e.kind, e.text) for e in recovered.events]
    assert again.config == recovered.config and again.meta["epoch_ns"] == (
        recovered.meta["epoch_ns"])


def test_repair_refuses_to_overwrite_or_to_write_over_its_input(
        cut: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, truncated = cut
    out = tmp_path / "exists.mcap"
    out.write_bytes(b"keep")
    assert main(["log", "repair", str(truncated), "--out", str(out)]) == 2
    assert out.read_bytes() == b"keep"
    assert main(["log", "repair", str(truncated), "--out", str(truncated)]) == 2
    assert "is the log itself" in capsys.readouterr().err
    assert main(["log", "repair", str(tmp_path / "none.mcap"), "--out",
                 str(tmp_path / "o.mcap")]) == 2


def test_a_damaged_chunk_stays_out_and_the_rest_is_repaired(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    cfg = ecp210.load_config("paper").with_overrides(log={"chunk_size": 16384})
    ecp210.run(cfg, duration=1.0, out=path)
    whole = len(_recovered(path))
    with open(path, "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes
    middle = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    data[middle.chunk_start_offset + middle.chunk_length // 2] ^= 0x10  # its compressed ticks
    path.write_bytes(data)
    damaged = _recovered(path)
    assert damaged.damaged and 0 < len(damaged) < whole
    out = tmp_path / "fixed.mcap"
    assert main(["-q", "log", "repair", str(path), "--out", str(out)]) == 0
    assert _rerun_check(out).returncode == 0
    with open(out, "rb") as f:
        ticks = list(SeekingReader(f, validate_crcs=True).iter_messages(topics=["/ecp210/tick"]))
    assert len(ticks) == len(damaged)
