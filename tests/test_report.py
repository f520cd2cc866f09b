"""``ecp210 report``: figures and a metrics table from MCAP logs, checked against a direct
computation from the same logs (plain numpy on the ``read_log`` arrays)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from ecp210.errors import ConfigError
from ecp210.rig.cli.main import main as cli
from ecp210.rig.config import load_config
from ecp210.rig.lab.experiment import run_sil
from ecp210.rig.lab.report import load_run, markdown_table, run_label
from ecp210.rig.telemetry.reader import read_log

pytestmark = pytest.mark.xdist_group("test_report")
"""The module's fixtures are built once: its tests run on one worker (pytest-xdist)."""

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Short SIL logs: the paper's law (settles at ~1.6 s), the PI baseline, and the k = 105
    plant (the paper's law runs away and trips the travel limit)."""
    d = tmp_path_factory.mktemp("logs")
    base = load_config("paper").with_overrides(loop={"duration": 2.5})
    out = {}
    for name, cfg in (("smc", base), ("pi", base.with_overrides(controller={"type": "pi"})),
                      ("k105", load_config("k105").with_overrides(loop={"duration": 1.5}))):
        out[name] = d / f"{name}.mcap"
        run_sil(cfg, out[name], {"label": "" if name == "smc" else name})
    return out


def direct(path: Path) -> dict[str, float]:
    """The table's quantities from the raw arrays, written out independently of
    ecp210.rig.lab.metrics (band 0.5 mm, last second, 20 ms still window, 1 µm)."""
    log = read_log(path)
    tk = log.ticks
    t, x1, x2, u = tk["t"], tk["x1"], tk["x2"], tk["u"]
    x2d = float(tk["x2d"][-1])
    err = np.abs(x2 - x2d)
    outside = np.nonzero(err > 0.5e-3)[0]
    if len(outside) == 0:
        settle = 0.0
    elif outside[-1] == len(t) - 1:
        settle = math.nan
    else:
        settle = t[outside[-1] + 1] - t[0]
    last = t > t[-1] - 1.0 + 0.5e-3
    still = ((np.abs(x1[20:] - x1[:-20]) <= 1e-6) & (np.abs(x2[20:] - x2[:-20]) <= 1e-6))
    return {"settle": settle, "steady": err[last].mean() * 1e3,
            "overshoot": max(0.0, float(np.max(x2 - x2d))) * 1e3,
            "u_rms": math.sqrt(float(np.mean(u * u))), "u_max": float(np.max(np.abs(u))),
            "chattering": float(np.sum(np.abs(np.diff(u))) / (t[-1] - t[0])),
            "stuck": still.sum() * 1e-3, "faults": int(np.count_nonzero(tk["fault"][:1]) +
                                                       np.count_nonzero(np.diff(tk["fault"]) > 0)),
            "overruns": sum(e.kind == "overrun" for e in log.events)}


DIGITS = {"settle": 3, "steady": 3, "overshoot": 3, "u_rms": 3, "u_max": 3, "chattering": 1,
          "stuck": 2, "faults": 0, "overruns": 0}
KEYS = ("run", "status", "settle", "steady", "overshoot", "u_rms", "u_max", "chattering",
        "stuck", "faults", "overruns", "missed")


def parse_table(md: str) -> list[dict[str, str]]:
    lines = [ln for ln in md.splitlines() if ln.startswith("|")]
    return [dict(zip(KEYS, (c.strip() for c in ln.strip("|").split("|")), strict=True))
            for ln in lines[2:]]


def test_report_writes_figures_and_a_table_matching_the_logs(logs: dict[str, Path],
                                                            tmp_path: Path,
                                                            capsys: pytest.CaptureFixture
                                                            ) -> None:
    out = tmp_path / "rep"
    paths = [str(logs[n]) for n in ("smc", "pi", "k105")]
    assert cli(["report", *paths, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    for name in ("positions", "control", "error", "terms-pi", "terms-k105"):
        png = (out / f"{name}.png").read_bytes()
        assert png.startswith(PNG) and len(png) > 10_000, name
    md = (out / "metrics.md").read_text()
    assert parse_table(md) == parse_table(printed)
    rows = parse_table(md)
    assert [r["run"] for r in rows] == ["smc-hinf", "pi", "k105"]
    for row, path in zip(rows, paths, strict=True):
        want = direct(Path(path))
        for key, digits in DIGITS.items():
            if math.isnan(want[key]):
                assert row[key] == "—", (path, key)
            else:
                assert float(row[key]) == pytest.approx(want[key], abs=0.51 * 10.0 ** -digits), \
                    (path, key, row[key], want[key])
    # what the runs did, by physics: the paper's law settles, k = 105 trips a travel limit
    assert rows[0]["status"] == "ok" and float(rows[0]["settle"]) < 2.0
    assert re.fullmatch(r"fault travel-(dx|x1|x2) at \d\.\d{3} s", rows[2]["status"])
    assert rows[2]["settle"] == "—" and rows[2]["faults"] == "1"


def _legends(svg: Path) -> int:
    """How many legends matplotlib drew in an SVG figure (one ``legend_N`` group each)."""
    return len(re.findall(r'<g id="legend_\d+"', svg.read_text()))


@pytest.mark.slow  # two more renderings; the PNG report is the fast one
def test_report_as_svg_or_pdf_at_a_given_size(logs: dict[str, Path], tmp_path: Path) -> None:
    paths = [str(logs[n]) for n in ("smc", "pi")]
    svg, pdf = tmp_path / "svg", tmp_path / "pdf"
    assert cli(["report", "-q", *paths, "--out", str(svg), "--format", "svg",
                "--size", "6x4"]) == 0
    assert cli(["report", "-q", *paths, "--out", str(pdf), "--format", "pdf",
                "--size", "6x4"]) == 0
    names = sorted(f.name for f in svg.iterdir())
    assert names == ["control.svg", "error.svg", "metrics.json", "metrics.md",
                     "positions.svg", "terms-pi.svg", "terms-smc-hinf.svg"]
    assert not any("=" in n for n in names)  # no shell- or URL-hostile file names
    for f in svg.glob("*.svg"):  # 6 x 4 inches = 432 x 288 pt
        assert re.search(r'<svg [^>]*width="432pt" height="288pt"', f.read_text()), f
    for f in pdf.glob("*.pdf"):
        data = f.read_bytes()
        assert data.startswith(b"%PDF") and b"MediaBox [ 0 0 432 288 ]" in data, f
    # a legend in every panel that overlays the two runs; none where one curve is named by
    # its axis (each term of u has a panel of its own)
    assert _legends(svg / "positions.svg") == 6 and _legends(svg / "control.svg") == 4
    assert _legends(svg / "error.svg") == 1 and _legends(svg / "terms-pi.svg") == 0
    positions = (svg / "positions.svg").read_text()
    assert "x1d setpoint" in positions and "x2d setpoint" in positions


def test_png_size_is_inches_times_dpi(logs: dict[str, Path], tmp_path: Path) -> None:
    assert cli(["report", "-q", str(logs["pi"]), "--out", str(tmp_path), "--size", "8x5",
                "--dpi", "50", "--no-terms"]) == 0
    head = (tmp_path / "error.png").read_bytes()[:24]
    assert head.startswith(PNG)
    assert int.from_bytes(head[16:20], "big") == 400 and int.from_bytes(head[20:24], "big") \
        == 250


def test_terms_figure_has_a_panel_per_term_and_a_zoomed_window(logs: dict[str, Path],
                                                              tmp_path: Path) -> None:
    assert cli(["report", "-q", str(logs["smc"]), "--out", str(tmp_path), "--format",
                "svg"]) == 0
    text = (tmp_path / "terms-smc-hinf.svg").read_text()
    fields = [f for f in read_log(logs["smc"]).fields if f.startswith("u_") and f != "u_cmd"]
    assert len(fields) >= 4
    for f in fields:  # each term names its own panel
        assert f"{f} (N)" in text, f
    assert text.count('<g id="axes_') == 2 * (len(fields) + 1)  # whole run + zoom, and u
    assert "sample by sample" in text


@pytest.mark.parametrize(("args", "words"), [
    (["--size", "8"], ("--size '8'", "WxH")),
    (["--size", "0x5"], ("--size '0x5'", "WxH")),
])
def test_bad_figure_options_are_one_line_errors(logs: dict[str, Path], tmp_path: Path,
                                                args: list[str], words: tuple[str, ...],
                                                capsys: pytest.CaptureFixture) -> None:
    assert cli(["report", str(logs["pi"]), "--out", str(tmp_path), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(w in err for w in words)


def test_labels_are_short_and_come_from_the_config_message() -> None:
    k105 = load_config("k105").to_dict()
    assert run_label(k105, {}) == "smc-hinf"
    assert run_label(k105, {"argv": ["run", "--config", "configs/k105.toml"]}) == \
        "smc-hinf (k105)"
    assert run_label(k105, {"argv": ["run", "--config=robust", "--duration", "3"]}) == \
        "smc-hinf (robust)"
    lqr = load_config("robust").with_overrides(controller={"type": "lqr"}).to_dict()
    assert run_label(lqr, {"argv": ["run", "--config", "/tmp/lqr.toml"]}) == "lqr"
    assert run_label(lqr, {"label": "mine"}) == "mine"


def test_two_runs_of_one_label_are_told_apart_by_their_logs(logs: dict[str, Path]) -> None:
    from ecp210.rig.lab.report import load_runs

    runs = load_runs([logs["smc"], logs["pi"], logs["smc"]])
    assert [r.label for r in runs] == ["smc-hinf [smc]", "pi", "smc-hinf [smc]"]
    assert [r.label for r in load_runs([logs["smc"], logs["pi"]], ["a", "b"])] == ["a", "b"]


def test_missing_ticks_or_fields_are_one_line_errors(tmp_path: Path, logs: dict[str, Path]
                                                     ) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(ConfigError, match="not an MCAP"):
        load_run(bad)
    assert cli(["report", str(bad), "--out", str(tmp_path / "r")]) == 2
    with pytest.raises(ConfigError, match="labels"):
        from ecp210.rig.lab.report import load_runs

        load_runs([logs["smc"], logs["pi"]], ["only one"])


def test_markdown_table_marks_missing_values() -> None:
    md = markdown_table([{"run": "a", "settle": math.nan, "faults": 2}],
                        (("run", "run"), ("settle", "settle (s)"), ("faults", "faults")))
    assert md.splitlines() == ["| run | settle (s) | faults |", "|---|---:|---:|",
                               "| a | — | 2 |"]
