"""Bad input refused by name (issue 23, items 8 and 9): every case is one line on stderr naming
the key, file or URL and what is allowed, exit 2, before anything moves -- no traceback, no
silent rounding, no hang, no file content echoed."""

from __future__ import annotations

import contextlib
import os
import resource
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

import ecp210
from ecp210.errors import ChangeRejected, ConfigError
from ecp210.rig.cli.main import main
from ecp210.rig.remote.change import prepare_change
from ecp210.rig.remote.server import ControlServer


def refused(capsys: pytest.CaptureFixture, *args: str) -> str:
    """Run ``ecp210 run ARGS`` in-process; assert exit 2 and one stderr line; return it."""
    capsys.readouterr()
    try:
        code = main(["run", "--out", "", "-q", *args])
    except SystemExit as exc:  # argparse's refusal of an option: its usage, then one line
        code = int(exc.code or 0)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and err[-1].startswith("ecp210 run: error: argument "), err
        return err[-1]
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


def config(tmp_path: Path, text: str | bytes) -> str:
    p = tmp_path / "bad.toml"
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return str(p)


@pytest.mark.parametrize(("toml", "named"), [
    ("[controller]\np = 0.001\n", "p = 0.001"),
    ("[log]\nqueue = 1099511627776\n", "queue = 1099511627776"),
    ('[log]\nout = "a\\u0000b.mcap"\n', "out = "),
    ("[plant]\nx1_0 = 1e308\n", "x1_0 = 1e+308"),
    ("[plant.encoder]\nnoise = 1e308\n", "noise = 1e+308"),
    ("[plant]\nm1 = 1e-308\n", "m1 = 1e-308"),
    ("[model]\nm2 = 1e-308\n", "m2 = 1e-308"),
    ("[controller]\nobserver_poles = [0.0, 0.0, 0.0, 0.0]\n", "observer_poles"),
    ("[controller]\nplace_poles = [0.0, 0.0, 0.0, 0.0, 0.0]\n", "place_poles"),
    ("[loop]\nduration = 1e308\n", "duration = 1e+308"),
])
def test_out_of_range_keys_are_refused_by_name(tmp_path: Path, capsys: pytest.CaptureFixture,
                                               toml: str, named: str) -> None:
    line = refused(capsys, "--config", config(tmp_path, toml))
    assert named in line and "must be" in line


def test_a_config_that_is_not_utf8_is_refused(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    line = refused(capsys, "--config", config(tmp_path, b"[controller]\nx2d = 0.01 # \xff\xfe\n"))
    assert "bad.toml" in line and "not UTF-8" in line


def test_a_deeply_nested_toml_array_is_refused(tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    line = refused(capsys, "--config", config(tmp_path, "a = " + "[" * 5000 + "]" * 5000))
    assert "bad.toml" in line and "nested too deep" in line


@pytest.mark.parametrize(("args", "named"), [
    (("--duration", "1e308"), "duration = 1e+308"),
    (("--duration", "1e-9"), "at least one period"),
    (("--x2d", "1e-1000"), "below the resolution"),
    (("--duration", "1e-1000"), "below the resolution"),
    (("--reference", "sine:0.003/1e308@10"), "frequencies must be in"),
    (("--driver", "serial://socket://127.0.0.1:99999"), "PORT a number in 1..65535"),
])
def test_out_of_range_options_are_refused_by_name(capsys: pytest.CaptureFixture,
                                                  args: tuple[str, ...], named: str) -> None:
    line = refused(capsys, *args)
    assert named in line and "debug|info" not in line


def test_a_can_config_that_is_no_ini_file_is_refused_without_its_content(
        capsys: pytest.CaptureFixture) -> None:
    line = refused(capsys, "--driver", "can://?config=/etc/passwd")
    assert "config='/etc/passwd'" in line and "not a python-can config file" in line
    assert "root" not in line


@contextlib.contextmanager
def bounded(fifo: Path | None) -> Iterator[None]:
    """Fail, not hang or exhaust the machine, when the refusal regresses: the address space
    capped 1 GB above its size now (reading /dev/zero raises MemoryError), and a FIFO that a
    thread opens and closes after 30 s (a blocked reader then gets its end)."""
    with open("/proc/self/status") as f:
        vm = next(int(ln.split()[1]) for ln in f if ln.startswith("VmSize:")) * 1024
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (vm + (1 << 30), hard))
    stop = threading.Event()

    def unblock() -> None:
        if fifo is None or stop.wait(30.0):
            return
        while not stop.is_set():
            with contextlib.suppress(OSError):
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            stop.wait(0.1)

    th = threading.Thread(target=unblock, daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join()
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@pytest.mark.parametrize("kind", ["zero", "fifo", "folder", "big"])
def test_a_reference_csv_that_is_no_small_regular_file_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture, kind: str) -> None:
    path = {"zero": Path("/dev/zero"), "fifo": tmp_path / "pipe", "folder": tmp_path,
            "big": tmp_path / "big.csv"}[kind]
    if kind == "fifo":
        os.mkfifo(path)  # nobody writes it: opening it must not wait
    if kind == "big":
        with open(path, "wb") as f:
            f.truncate(64 << 20)  # sparse: 64 MB of nothing
    with bounded(path if kind == "fifo" else None):
        line = refused(capsys, "--reference", f"csv:{path}")
    assert str(path) in line
    assert ("too big" if kind == "big" else "not a regular file") in line


def test_a_live_change_of_p_that_overflows_is_rejected_by_name() -> None:
    cfg = ecp210.load_config("paper")
    with pytest.raises(ChangeRejected, match=r"p = 0.001: must be > 0.006"):
        prepare_change(cfg, None, {"controller.p": 0.001}, 1)


def test_a_stale_socket_that_cannot_be_removed_is_a_config_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import socket

    path = tmp_path / "c.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()  # a socket file nobody listens on

    def refuse(p: object, *a: object, **k: object) -> None:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(os, "unlink", refuse)  # as a file in a folder the user cannot write
    with pytest.raises(ConfigError, match="stale socket file that cannot be removed"):
        ControlServer(str(path))
