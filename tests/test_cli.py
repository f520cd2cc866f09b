"""Command-line habits: -q/-v everywhere, --json summaries, plain-text help listing every
shipped config, command-specific help, an ETA that is never nan, shell completion."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from ecp210 import read_log
from ecp210.rig.cli.main import COMMANDS, build_parser, main
from ecp210.rig.cli.output import parsers
from ecp210.rig.lab.progress import eta

CLI = [sys.executable, "-m", "ecp210"]
REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted(p.stem for p in (REPO / "configs").glob("*.toml"))
"""The repository's configs/ (the shipped copies must list the same)."""


def cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120,
                          env=None if env is None else {**os.environ, **env})


def strict_json(text: str) -> Any:
    """One JSON object, rejecting NaN/Infinity (not JSON)."""
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return json.loads(lines[0], parse_constant=lambda c: pytest.fail(f"{c} in JSON"))


def every_help() -> dict[str, str]:
    """The --help text of every command and sub-command, by its command line."""
    out = {}
    for name in COMMANDS:
        for p in parsers(build_parser(name)):
            if p.add_help:  # not the bare entries that only list the other commands
                out[p.prog] = p.format_help()
    return out


def test_help_texts_are_plain_text_without_rest_markup() -> None:
    helps = every_help()
    assert {f"ecp210 {c}" for c in COMMANDS} <= set(helps)
    assert {"ecp210 log info", "ecp210 emulate can", "ecp210 experiment sweep"} <= set(helps)
    for prog, text in helps.items():
        assert "``" not in text, prog
        assert not re.search(r":(class|mod|func|meth|attr|data):`", text), prog


def test_every_config_option_lists_every_shipped_config() -> None:
    assert "robust" in CONFIGS
    helps = every_help()
    for prog in ("ecp210 run", "ecp210 config show", "ecp210 synth", "ecp210 emulate serial",
                 "ecp210 emulate can", "ecp210 rig check"):
        text = " ".join(helps[prog].split())
        listing = re.search(r"shipped name \(([^)]*)\)", text)
        assert listing, prog
        assert sorted(listing[1].split(", ")) == CONFIGS, prog


def test_emulate_help_is_specific_to_each_wire() -> None:
    helps = every_help()
    can, ser = helps["ecp210 emulate can"], helps["ecp210 emulate serial"]
    assert "--bitrate" in can and "--interface" in can and "slcan" in can
    assert "--listen" not in can and "--base-id" in can and "--firmware" in can  # C core: both
    assert "--listen" in ser and "--firmware" in ser and "--bitrate" not in ser
    assert "--base-id" not in ser


def test_emulate_can_refuses_a_serial_only_option() -> None:
    run = cli("emulate", "can", "--listen", "tcp://127.0.0.1:0")
    assert run.returncode == 2 and "--listen" in run.stderr


@pytest.mark.parametrize("argv", [["-q", "run"], ["run", "-q"], ["run", "--quiet"]])
def test_quiet_run_prints_nothing_and_succeeds(argv: list[str]) -> None:
    run = cli(*argv, "--duration", "0.3", "--out", "")
    assert run.returncode == 0
    assert run.stdout == "" and run.stderr == ""


def test_verbose_adds_the_traceback_to_the_one_line_error() -> None:
    plain = cli("run", "--config", "no-such-config")
    loud = cli("run", "-v", "--config", "no-such-config")
    assert plain.returncode == loud.returncode == 2
    assert len(plain.stderr.strip().splitlines()) == 1 and "Traceback" not in plain.stderr
    assert "Traceback" in loud.stderr
    assert loud.stderr.strip().splitlines()[-1] == plain.stderr.strip()


def test_quiet_and_verbose_together_are_refused() -> None:
    run = cli("run", "-q", "-v")
    assert run.returncode == 2 and "not allowed with" in run.stderr


def test_run_json_is_one_object_matching_the_log(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    run = cli("run", "--duration", "3", "--out", str(out), "--json")
    assert run.returncode == 0, run.stderr
    d = strict_json(run.stdout)
    log = read_log(out)
    assert d["status"] == "completed" and d["exit_code"] == 0 and d["fault"] is None
    assert d["ticks"] == len(log) == 3000 and d["log"] == str(out)
    assert d["x2d"] == pytest.approx(0.02)
    m = d["metrics"]
    assert 0.0 < m["settle_time"] < 3.0 and abs(m["steady_error"]) < 0.5e-3  # settled at x2d
    assert set(d["timing_us"]) >= {"read_us", "compute_us", "write_us"}


def test_run_json_of_a_run_that_never_settles_has_null_not_nan() -> None:
    run = cli("run", "--duration", "0.2", "--out", "", "--json")
    d = strict_json(run.stdout)
    assert d["metrics"]["settle_time"] is None and d["log"] is None


def test_run_json_of_a_refused_config_is_an_error_line_not_json() -> None:
    run = cli("run", "--duration", "-1", "--out", "", "--json")
    assert run.returncode == 2 and run.stdout == ""
    assert len(run.stderr.strip().splitlines()) == 1


def test_log_info_json_is_one_object_matching_the_log(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    assert cli("run", "-q", "--duration", "1", "--out", str(out)).returncode == 0
    run = cli("log", "info", str(out), "--json")
    assert run.returncode == 0, run.stderr
    d = strict_json(run.stdout)
    log = read_log(out)
    assert d["ticks"] == len(log) == 1000 and d["seq"] == [0, 999]
    assert d["events"] == {k: [e.kind for e in log.events].count(k) for k in d["events"]}
    assert set(d["events"]) == {e.kind for e in log.events}
    assert d["config"] == log.config and d["driver_url"] == "sim://"
    assert d["truncated"] is False and d["faults"]["ticks"] == 0
    text = cli("log", "info", str(out)).stdout
    assert f"ticks:       {len(log)}," in text  # the text says the same


def test_eta_never_shows_nan() -> None:
    assert "nan" not in eta(0.0, 0, 100) and "--" in eta(0.0, 0, 100)
    assert "nan" not in eta(1.0, 0, 100) and "nan" not in eta(float("nan"), 5, 100)
    assert eta(2.0, 50, 100) == "eta    2.0 s"  # as long again as so far
    assert eta(4.0, 100, 100) == "eta    0.0 s"


def complete(line: str) -> list[str]:
    """What ``ecp210``'s argcomplete hook answers for the command line ``line``."""
    pytest.importorskip("argcomplete")
    out = Path(os.environ.get("TMPDIR", "/tmp")) / f"ecp210-complete-{os.getpid()}"
    try:
        run = cli(env={"_ARGCOMPLETE": "1", "COMP_LINE": line, "COMP_POINT": str(len(line)),
                       "COMP_TYPE": "9", "_ARGCOMPLETE_IFS": "\n",
                       "_ARGCOMPLETE_STDOUT_FILENAME": str(out)})
        assert run.returncode == 0, run.stderr
        return out.read_text().split()
    finally:
        out.unlink(missing_ok=True)


def test_shell_completion_offers_commands_options_and_wires() -> None:
    assert "emulate" in complete("ecp210 emu")
    assert set(complete("ecp210 ")) >= set(COMMANDS)
    assert {"--config", "--controller"} <= set(complete("ecp210 run --con"))
    assert complete("ecp210 emulate serial --li") == ["--listen"]
    assert {"serial", "can"} <= set(complete("ecp210 emulate "))
    assert "--json" in complete("ecp210 log info run.mcap --j")


def test_main_returns_the_exit_code_in_process(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-q", "config", "show"]) == 0
    assert "[controller]" in capsys.readouterr().out  # -q keeps what was asked for


@pytest.mark.slow  # figures; test_report.py renders them in the fast subset
def test_quiet_report_and_export_write_their_files_and_print_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.mcap"
    assert cli("run", "-q", "--duration", "1", "--out", str(out)).returncode == 0
    assert main(["-q", "report", str(out), "--out", str(tmp_path / "rep")]) == 0
    assert main(["log", "export", str(out), "--format", "csv", "-q"]) == 0
    assert capsys.readouterr() == ("", "")
    assert (tmp_path / "rep" / "metrics.md").is_file() and out.with_suffix(".csv").is_file()
    assert main(["report", str(out), "--out", str(tmp_path / "rep2")]) == 0  # not quiet: says
    assert "wrote" in capsys.readouterr().out
