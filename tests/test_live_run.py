"""Live changes to running loops (docs/live.md): a change lands at one tick and the cart
follows; rejected changes leave the run untouched; hostile bytes neither crash nor stall it."""

from __future__ import annotations

import contextlib
import json
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_client import wait_for

import ecp210
from ecp210.errors import ChangeRejected
from ecp210.rig.cli.main import main
from ecp210.rig.config import dump_config

pytestmark = pytest.mark.realtime

BAND = 0.5e-3
"""The settling band of docs/report.md (m)."""


def patient(tmp_path: Path, name: str = "robust") -> Path:
    """The shipped config with the shared VM's patient real-time limits."""
    cfg = tmp_path / f"{name}-patient.toml"
    cfg.write_text(dump_config(ecp210.load_config(name).with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    return cfg


def set_events(log: Any) -> list[dict[str, Any]]:
    return [json.loads(e.text) for e in log.events if e.kind == "set"]


def missed(log: Any) -> int:
    """Ticks the loop skipped, from the gaps in the logged tick numbers."""
    seq = log.ticks["seq"].astype(np.int64)
    return int(np.sum(np.diff(seq) - 1)) + int(seq[0])


def check_step(log: Any, tick: int, old: float, new: float) -> None:
    """x2d is ``old`` before ``tick`` and ``new`` from it on, and cart 2 ends in the band."""
    seq, x2d, x2 = log.ticks["seq"], log.ticks["x2d"], log.ticks["x2"]
    assert np.all(x2d[seq < tick] == old) and np.all(x2d[seq >= tick] == new)
    assert abs(x2[seq < tick][-1] - old) < BAND  # settled on the old setpoint first
    assert abs(x2[-1] - new) < BAND
    assert np.max(x2) < new + 2e-3


# -- real time, from the Python API ---------------------------------------------------------
# In real time: a lockstep run of the compiled loop is over in a fraction of a second, before
# a client thread has its answer; here the client has seconds of run on either side of its
# change, and what is asserted is where the change landed (the log's set event).

def realtime(tmp_path: Path, name: str) -> Any:
    return ecp210.load_config(patient(tmp_path, name)).with_overrides(loop={"clock": "realtime"})


@pytest.mark.slow
def test_a_change_lands_at_one_tick_and_the_cart_follows(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    sock, out = str(tmp_path / "c.sock"), tmp_path / "run.mcap"
    replies: dict[str, Any] = {}

    def client() -> None:
        with wait_for(sock, 3000) as rig:
            try:
                rig.set({"controller.beta": -1.0, "reference.x2d": 0.03})
            except ChangeRejected as exc:
                replies["rejected"] = str(exc)
            replies["set"] = rig.set({"reference.x2d": 0.03, "controller.beta": 0.5})
            replies["get"] = rig.get("reference.x2d", "controller.beta", "loop.rate")

    th = threading.Thread(target=client)
    th.start()
    result = ecp210.run(realtime(tmp_path, "robust"), control=sock, out=out, duration=7.0)
    th.join(10)
    assert result.exit_code == 0, result.message
    assert "beta = -1.0: must be a finite number in (0, 100]" in replies["rejected"]
    reply = replies["set"]
    assert reply["applied"] and reply["values"] == {"reference.x2d": 0.03,
                                                    "controller.beta": 0.5}
    assert replies["get"] == {"reference.x2d": 0.03, "controller.beta": 0.5, "loop.rate": 1000.0}
    log = ecp210.read_log(out)
    (event,) = set_events(log)
    assert event["tick"] == reply["tick"] >= 3000
    assert event["set"] == {"reference.x2d": 0.03, "controller.beta": 0.5}
    assert event["was"] == {"reference.x2d": 0.02, "controller.beta": 0.35}
    check_step(log, event["tick"], 0.02, 0.03)
    x1d = log.ticks["x1d"]
    assert x1d[-1] == pytest.approx(0.03 + ecp210.load_config("robust").model.c / 2)
    rejected = [e.text for e in log.events if e.kind == "set-rejected"]
    assert len(rejected) == 1 and "beta = -1.0" in rejected[0]
    assert result.x2d == 0.03
    capsys.readouterr()
    assert main(["log", "info", str(out)]) == 0
    assert (f"live set:    tick {event['tick']} (t = {event['tick'] / 1000:.3f} s): "
            "reference.x2d 0.02 -> 0.03, controller.beta 0.35 -> 0.5") in capsys.readouterr().out


@pytest.mark.slow
def test_a_tighter_force_limit_clamps_from_its_tick(tmp_path: Path) -> None:
    sock, out = str(tmp_path / "c.sock"), tmp_path / "run.mcap"

    def client() -> None:
        with wait_for(sock, 500) as rig:
            rig.set({"safety.force_limit": 0.2})

    th = threading.Thread(target=client)
    th.start()
    result = ecp210.run(realtime(tmp_path, "paper"), control=sock, out=out, duration=2.0)
    th.join(10)
    log = ecp210.read_log(out)
    (event,) = set_events(log)
    seq, u, u_cmd = log.ticks["seq"], log.ticks["u"], log.ticks["u_cmd"]
    after = seq >= event["tick"]
    assert np.max(np.abs(u[~after])) > 0.2  # the paper's law asks for more than 0.2 N
    assert np.max(np.abs(u[after])) <= 0.2 and np.max(np.abs(u_cmd[after])) > 0.2
    assert result.clamped > 0


# -- real time, through the command line -----------------------------------------------------

def start_run(tmp_path: Path, cfg: Path, sock: str, out: Path, duration: float
              ) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "ecp210", "run", "--realtime", "--config", str(cfg),
         "--duration", str(duration), "--control", sock, "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ecp210", *args], capture_output=True,
                          text=True, timeout=60)


@pytest.fixture
def runs() -> Iterator[Callable[[subprocess.Popen[str]], subprocess.Popen[str]]]:
    procs: list[subprocess.Popen[str]] = []
    yield lambda p: procs.append(p) or p  # type: ignore[func-returns-value]
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.communicate()


@pytest.mark.slow
def test_ecp210_set_during_a_realtime_run(tmp_path: Path, runs: Callable) -> None:
    """The run lasts until the cart has had 3 s on the new setpoint, then a SIGINT ends it (exit
    130, 0 N): each ``ecp210`` command here is a Python start-up, which a loaded VM may
    stretch past any fixed duration."""
    cfg, sock, out = patient(tmp_path), str(tmp_path / "rt.sock"), tmp_path / "rt.mcap"
    proc = runs(start_run(tmp_path, cfg, sock, out, 600.0))
    wait_for(sock, 3000, timeout=90).close()
    rejected = [
        (cli("set", "--control", sock, "controller.beta=0.5", "reference.x2d=0.07"),
         "x2d = 0.07: must be a finite number in [-0.05, 0.05]"),
        (cli("set", "--control", sock, "controller.beta=0.5", "loop.rate=500"),
         "'loop.rate': not live-settable"),
        (cli("set", "--control", sock, "safety.force_limit=50"), "only get tighter"),
        (cli("set", "--control", sock, "controller.beta=0.5x"), "the value must be JSON"),
    ]
    for done, why in rejected:
        assert done.returncode == 2, done.stderr
        assert why in done.stderr and done.stderr.count("\n") == 1
    with socket.socket(socket.AF_UNIX) as raw:  # malformed on the wire: a cut-off object
        raw.connect(sock)
        raw.sendall(b'{"op": "set", "set": {"controller.beta": 0.5\n')
        assert b"not JSON" in raw.recv(4096)
    got = cli("get", "--control", sock, "reference.x2d", "controller.beta")
    assert got.stdout.split("\n")[:2] == ["reference.x2d = 0.02", "controller.beta = 0.35"]
    done = cli("set", "--control", sock, "reference.x2d=0.03", "controller.beta=0.5")
    assert done.returncode == 0, done.stderr
    assert "accepted, applied at tick" in done.stdout
    tick = int(done.stdout.split("tick ")[1].split()[0])
    wait_for(sock, tick + 3000, timeout=90).close()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "2 changes accepted" not in stdout and "1 changes accepted, 3 rejected" in stdout
    log = ecp210.read_log(out)
    (event,) = set_events(log)
    assert event["tick"] == tick
    assert event["set"] == {"reference.x2d": 0.03, "controller.beta": 0.5}
    check_step(log, tick, 0.02, 0.03)
    kinds = [e.kind for e in log.events]
    assert kinds.count("set-rejected") == 3 and "fault" not in kinds
    stop = [e for e in log.events if e.kind != "telemetry"][-1]  # then the log's own summary
    assert stop.kind == "stop" and stop.text.startswith("sigint (exit 130); 0 N written")


HOSTILE_KINDS = ("garbage", "half", "connect", "huge", "bad-json", "pipelined")


def flood(sock: str, rng: random.Random) -> dict[str, int]:
    """1000 hostile messages; returns how many of each were sent and how many answers came
    back naming an error."""
    sent = dict.fromkeys(HOSTILE_KINDS, 0)
    sent["errors"] = 0
    bad_json = [b"[1, 2]", b'{"op": "nope"}', b'{"op": "set", "set": {"controller.beta": -1}}',
                b'{"op": "set", "set": {"loop.rate": 5}}', b'{"op": "get", "keys": "x"}',
                b'{"op": "set", "set": {"controller.beta": NaN}}', b"null", b'"x"']

    def conn() -> socket.socket:
        for _ in range(500):  # a full backlog refuses a connect at once: try again
            s = socket.socket(socket.AF_UNIX)
            s.settimeout(5)
            try:
                s.connect(sock)
                return s
            except BlockingIOError:
                s.close()
                time.sleep(0.002)
        raise AssertionError("the control socket took no connection for a second")

    def served() -> socket.socket:
        """A connection the server took (past 16 open ones it closes new ones at once: the
        closed hostile ones are reaped as it gets to them)."""
        for _ in range(200):
            s = conn()
            try:
                s.sendall(b'{"op": "get", "keys": []}\n')
                if s.recv(4096).startswith(b'{"ok":true'):
                    return s
            except OSError:
                pass
            s.close()
            time.sleep(0.01)
        raise AssertionError("the control socket served no connection for 2 s")

    def ask(s: socket.socket, line: bytes) -> None:
        """One line on a connection of its own (a line that is not JSON closes it)."""
        s.sendall(line + b"\n")
        reply = json.loads(s.makefile("rb").readline())  # a JSON-RPC batch: a list of errors
        sent["errors"] += all(r.get("error") for r in (reply if isinstance(reply, list)
                                                        else [reply]))

    for _ in range(300):
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
        with served() as s:
            ask(s, junk.replace(b"\n", b" "))
        sent["garbage"] += 1
    for _ in range(150):
        with conn() as s, contextlib.suppress(OSError):  # refused: 16 connections still open
            s.sendall(b'{"op": "set", "set": {"contr')
        sent["half"] += 1
    for _ in range(250):
        conn().close()
        sent["connect"] += 1
    for _ in range(20):
        with conn() as s:
            try:
                s.sendall(b"x" * 70_000)
                reply = s.recv(4096)
                sent["errors"] += b"longer than 65536 bytes" in reply
            except OSError:
                pass  # closed by the server before all of it was sent
        sent["huge"] += 1
    for i in range(200):
        with served() as s:
            ask(s, bad_json[i % len(bad_json)])
        sent["bad-json"] += 1
    with served() as s:  # 80 requests in one write, replies never read
        s.sendall(b"\x00garbage\n" * 80)
        sent["pipelined"] += 80
    return sent


@pytest.mark.slow
def test_hostile_bytes_neither_crash_nor_stall_the_loop(tmp_path: Path, runs: Callable) -> None:
    """The same real-time run twice, the second with 1000 hostile messages on its socket: it
    completes without a fault, answers a valid change afterwards, and misses no more ticks
    than the quiet run allows for (both on this machine, in this test)."""
    cfg = patient(tmp_path)
    logs = {}
    sent: dict[str, int] = {}
    for name in ("quiet", "flood"):
        sock, out = str(tmp_path / f"{name}.sock"), tmp_path / f"{name}.mcap"
        proc = runs(start_run(tmp_path, cfg, sock, out, 6.0))
        with wait_for(sock, 1000, timeout=90) as rig:
            if name == "flood":
                sent = flood(sock, random.Random(16))
            else:
                time.sleep(1.0)
            reply = rig.set({"reference.x2d": 0.03})
        assert reply["applied"]
        _, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 0, stderr
        logs[name] = ecp210.read_log(out)
    assert sum(sent[k] for k in HOSTILE_KINDS) == 1000
    assert sent["errors"] >= 300 + 200  # every garbage line and bad request was answered
    quiet, flooded = logs["quiet"], logs["flood"]
    for log in (quiet, flooded):
        kinds = [e.kind for e in log.events]
        assert "fault" not in kinds and "stop" in kinds
        assert len(set_events(log)) == 1
    counts = [e.text for e in flooded.events if e.kind == "control"][-1]
    assert "1 changes accepted" in counts and "malformed" in counts
    n_quiet, n_flood = missed(quiet), missed(flooded)
    # the server thread shares the GIL with the tick: the flood costs ticks on a 2-core VM
    # (CI here: 133 missed quiet, 520 flooded, before the server paused between requests),
    # a stalled loop would lose most of the 6 s
    assert n_flood <= 3 * n_quiet + 300, (n_quiet, n_flood)
    assert len(flooded.ticks["seq"]) >= 0.9 * len(quiet.ticks["seq"])
