"""The exports read right in the tools a lab uses (issue 24): the ``.mat`` file's strings whole
in Octave and pymatreader, the Parquet units where DuckDB and polars look (the examples of
docs/logs.md, run here), the ``--excel`` CSV with its byte order mark and units in the
header."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import ecp210
from ecp210.rig.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
TIMING = ("late_us", "read_us", "compute_us", "write_us", "push_us", "host_us")
"""The six timing fields, in µs."""


@pytest.fixture(scope="module")
def log_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short run whose events hold non-ASCII text: a warning ending in 'm/s²'."""
    d = tmp_path_factory.mktemp("exports")
    cfg = d / "warn.toml"
    cfg.write_text('[controller]\nbeta = 0.05\nsliding_check = "warn"\n')
    out = d / "run.mcap"
    ecp210.run(cfg, duration=0.2, out=out)
    return out


def _as_mat_writes(text: str) -> str:
    """The documented ASCII spelling of the two non-ASCII signs the log holds."""
    return text.replace("µ", "u").replace("²", "^2")


def _export(log: Path, fmt: str, out: Path, *extra: str) -> Path:
    assert main(["-q", "log", "export", str(log), "--format", fmt, "--out", str(out),
                 *extra]) == 0
    return out


def _expected_events(log_path: Path) -> list[tuple[str, str]]:
    events = ecp210.read_log(log_path).events
    assert any(ev.text.endswith("m/s²") for ev in events)  # the case that was read short
    return [(ev.kind, _as_mat_writes(ev.text)) for ev in events]


@pytest.mark.skipif(shutil.which("octave-cli") is None,
                    reason="octave-cli not installed (.ci/run installs Debian's octave)")
def test_octave_reads_every_unit_and_event_text_whole(log_path: Path, tmp_path: Path) -> None:
    mat = _export(log_path, "mat", tmp_path / "run.mat")
    script = tmp_path / "read.m"
    script.write_text(
        "s = load('run.mat'); fid = fopen('out.txt', 'w'); f = fieldnames(s.units);\n"
        "for i = 1:numel(f) fprintf(fid, 'unit\\t%s\\t%s\\n', f{i}, s.units.(f{i})); end\n"
        "for i = 1:numel(s.events.text)\n"
        "  fprintf(fid, 'event\\t%s\\t%s\\n', s.events.kind{i}, s.events.text{i}); end\n"
        "fclose(fid);\n")
    subprocess.run(["octave-cli", "--no-gui", "--norc", "-q", script.name], cwd=tmp_path,
                   check=True, timeout=120, capture_output=True)
    assert mat.exists()
    rows = [line.split("\t") for line in (tmp_path / "out.txt").read_text().splitlines()]
    units = {r[1]: r[2] if len(r) > 2 else "" for r in rows if r[0] == "unit"}
    assert {units[f] for f in TIMING} == {"us"}
    assert (units["x1"], units["u"], units["uinf"], units["q2"]) == ("m", "N", "m/s^2", "m/s")
    assert [(r[1], r[2]) for r in rows if r[0] == "event"] == _expected_events(log_path)


def test_pymatreader_reads_every_unit_and_event_text_whole(log_path: Path,
                                                          tmp_path: Path) -> None:
    from pymatreader import read_mat

    data = read_mat(str(_export(log_path, "mat", tmp_path / "run.mat")))
    assert {data["units"][f] for f in TIMING} == {"us"}
    assert data["units"]["uinf"] == "m/s^2"
    events = data["events"]
    assert list(zip(events["kind"], events["text"], strict=True)) == _expected_events(log_path)
    assert np.array_equal(np.ravel(data["x2"]), ecp210.read_log(log_path).ticks["x2"])


def _doc_blocks() -> list[str]:
    exports = (ROOT / "docs" / "logs.md").read_text(encoding="utf-8").split("## Exports")[1]
    return re.findall(r"```python\n(.*?)```", exports.split("\n## ")[0], re.S)


def test_the_duckdb_and_polars_examples_of_the_docs_run_and_show_the_units(
        log_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    _export(log_path, "parquet", tmp_path / "run.parquet")
    monkeypatch.chdir(tmp_path)
    blocks = _doc_blocks()
    assert [("duckdb" in b, "polars" in b) for b in blocks] == [(True, False), (False, True)]
    outputs = []
    for block in blocks:
        exec(compile(block, "docs/logs.md", "exec"), {})
        outputs.append(capsys.readouterr().out)
    duck, polars = outputs
    assert re.search(r"late_us\s*│\s*µs\s*│\s*start lateness", duck), duck
    assert re.search(r"x2\s*│\s*m\s*│", duck) and "late_us_max" in duck
    assert "{'t': 's', 'x2': 'm', 'late_us': 'µs'}" in polars


def test_parquet_fields_carry_unit_and_description(log_path: Path, tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    schema = pq.read_schema(_export(log_path, "parquet", tmp_path / "run.parquet"))
    meta = schema.field("late_us").metadata
    assert meta[b"unit"].decode() == "µs" and meta[b"description"]


def test_excel_csv_has_a_bom_and_the_units_in_its_one_header_row(log_path: Path,
                                                                tmp_path: Path) -> None:
    import pandas as pd

    out = _export(log_path, "csv", tmp_path / "run.csv", "--excel")
    raw = out.read_bytes()
    assert raw.startswith(b"\xef\xbb\xbf")
    header = raw[3:].split(b"\r\n")[0].decode("utf-8").split(",")
    assert header[:4] == ["seq [1]", "t [s]", "x1 [m]", "x2 [m]"]
    assert "late_us [µs]" in header
    frame = pd.read_csv(out, encoding="utf-8-sig")
    log = ecp210.read_log(log_path)
    assert len(frame) == len(log)
    assert np.array_equal(frame["x2 [m]"].to_numpy(), log.ticks["x2"])


def test_excel_is_a_csv_option(log_path: Path, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "export", str(log_path), "--format", "mat", "--excel", "--out",
                 str(tmp_path / "x.mat")]) == 2
    assert "--excel" in capsys.readouterr().err and not (tmp_path / "x.mat").exists()
