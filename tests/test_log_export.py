"""``ecp210 log export``: CSV, Parquet and MAT files load back with every tick and its value."""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import scipy.io

from ecp210.rig.cli.main import main
from ecp210.rig.config import Config
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS, Telemetry
from ecp210.rig.telemetry.mcap_sink import McapSink

FIELDS = (*TICK_BASE_FIELDS, "x1d", "x2d", "q1", "s", "uinf", "u_lam")
N = 2500


def rows() -> np.ndarray:
    """Ticks with values that a lossy export would change: 17 significant digits, tiny and
    huge magnitudes, -0.0, NaN and inf."""
    r = np.random.default_rng(7).normal(size=(N, len(FIELDS)))
    r *= 10.0 ** np.random.default_rng(8).integers(-300, 300, size=r.shape)
    r[:, 0] = np.arange(N)
    r[:, 1] = np.arange(N) * 1e-3
    r[::5, 4] = -0.0
    r[0, TICK_BASE_FIELDS.index("push_us")] = np.nan
    r[3, 6] = np.inf
    r[4, 7] = -np.inf
    return r


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("export") / "run.mcap"
    sink = McapSink(path, Config().to_dict(), {"driver_url": "sim://"}, chunk_size=1 << 16)
    with Telemetry(FIELDS, [sink]) as tel:
        for r in rows().tolist():
            tel.push((int(r[0]), *r[1:]))
        tel.event(1.25, "fault", "x1 above 0.06 m")
    return path


def same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit where it matters: values, NaN positions and the sign of zeros."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return (a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
            and np.array_equal(np.signbit(a), np.signbit(b)))


def export(run: Path, fmt: str, tmp_path: Path) -> Path:
    out = tmp_path / f"ticks.{fmt}"
    assert main(["log", "export", str(run), "--format", fmt, "--out", str(out)]) == 0
    return out


def test_csv_has_a_header_and_units_and_loads_back_exactly(run: Path, tmp_path: Path) -> None:
    out = export(run, "csv", tmp_path)
    names, units = out.read_text(encoding="utf-8").splitlines()[:2]
    assert names.split(",") == list(FIELDS)
    unit = dict(zip(FIELDS, units.split(","), strict=True))
    assert (unit["t"], unit["x1"], unit["x2d"], unit["u"], unit["u_lam"]) == (
        "s", "m", "m", "N", "N")
    assert unit["late_us"] == "µs"
    df = pd.read_csv(out, skiprows=[1])  # pandas >= 3 parses floats exactly by default
    assert list(df.columns) == list(FIELDS) and len(df) == N
    expected = rows()
    assert df["seq"].dtype.kind == "i" and np.array_equal(df["seq"], np.arange(N))
    for i, f in enumerate(FIELDS[1:], start=1):
        assert same(df[f].to_numpy(), expected[:, i]), f


def test_parquet_loads_back_exactly_with_units_and_config(run: Path, tmp_path: Path) -> None:
    table = pq.read_table(export(run, "parquet", tmp_path))
    assert table.column_names == list(FIELDS) and table.num_rows == N
    expected = rows()
    assert table.column("seq").to_pylist() == list(range(N))
    for i, f in enumerate(FIELDS[1:], start=1):
        assert same(table.column(f).to_numpy(), expected[:, i]), f
    assert table.schema.field("x1").metadata[b"unit"] == b"m"
    assert table.schema.field("u").metadata[b"unit"] == b"N"
    units = json.loads(table.schema.metadata[b"ecp210.units"])
    assert (units["x1"], units["u"], units["late_us"]) == ("m", "N", "µs")
    config = json.loads(table.schema.metadata[b"ecp210.config"])
    assert config["controller"]["beta"] == Config().controller.beta


def test_mat_has_one_variable_per_signal_and_the_config(run: Path, tmp_path: Path) -> None:
    mat = scipy.io.loadmat(export(run, "mat", tmp_path), simplify_cells=True)
    expected = rows()
    for i, f in enumerate(FIELDS):
        assert same(mat[f], expected[:, i]), f
    assert mat["seq"].dtype == np.int64
    assert mat["config"]["controller"]["beta"] == Config().controller.beta
    assert mat["config"]["loop"]["rate"] == Config().loop.rate
    assert mat["units"]["x1"] == "m" and mat["units"]["t"] == "s"
    events = mat["events"]
    faults = [t for t, k in zip(np.atleast_1d(events["t"]), np.atleast_1d(events["kind"]),
                                strict=True) if k == "fault"]
    assert faults == [pytest.approx(1.25)]


def test_default_output_and_an_existing_file(run: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "copy.mcap"
    log.write_bytes(run.read_bytes())
    assert main(["log", "export", str(log), "--format", "csv"]) == 0
    assert (tmp_path / "copy.csv").is_file()
    capsys.readouterr()
    assert main(["log", "export", str(log), "--format", "csv"]) == 2
    err = capsys.readouterr().err.strip()
    assert "exists" in err and "--force" in err and len(err.splitlines()) == 1
    assert main(["log", "export", str(log), "--format", "csv", "--force"]) == 0
    assert main(["log", "export", str(log), "--format", "mat", "--out", str(log)]) == 2
    assert main(["log", "export", str(log), "--format", "csv", "--out",
                 str(tmp_path / "no" / "x.csv")]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["log", "export", str(log), "--format", "xlsx"])
    assert exc.value.code == 2


def test_a_truncated_log_exports_the_ticks_it_holds(run: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    data = run.read_bytes()
    cut.write_bytes(data[:len(data) * 3 // 4])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = export(cut, "parquet", tmp_path)
    seq = pq.read_table(out).column("seq").to_numpy()
    assert 0 < len(seq) < N and np.array_equal(seq, np.arange(len(seq)))


def test_parquet_without_pyarrow_is_one_line(run: Path, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    assert main(["log", "export", str(run), "--format", "parquet", "--out",
                 str(tmp_path / "x.parquet")]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install pyarrow" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x.parquet").exists()
