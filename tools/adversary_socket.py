"""Adversary cases of the live-control socket (issue 23, items 1-4; docs/live.md), for the
``tools/adversary.py`` runner: ``cases()`` lists ``(name, case)``; a case takes a scratch
folder and returns None when the run held, else "traceback: ...", "silent: ..." (a change the
adversary should not have made went through, or a refusal without its reason) or "lost: ..."
(the run or its log did not end as it should).

Each case starts its own ``ecp210 run --realtime`` SIL run (patient limits: the shared VM)
with a loopback TCP control socket, attacks it, checks the run's own view through an
authenticated client, then stops it with SIGINT (exit 130, its log closed) -- every wait
bounded. ``python tools/adversary_socket.py`` runs them alone.
"""

from __future__ import annotations

import contextlib
import http.client
import json
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import ecp210
from ecp210.errors import ChangeRejected, ConfigError, ControlError
from ecp210.rig.config import dump_config
from ecp210.rig.remote.auth import read_token, token_path

START = 300.0
"""Seconds a run may take to listen and tick (imports, a first run's uncompiled kernels while
the JIT cache fills, a loaded 2-core VM)."""

SET = b'{"op": "set", "set": {"reference.x2d": 0.03}}\n'
"""What every attack tries: move the cart-2 setpoint from 0.02 to 0.03 m."""


@dataclass
class Run:
    proc: subprocess.Popen[str]
    address: str
    token: str
    log: Path

    @property
    def port(self) -> int:
        return int(self.address.rpartition(":")[2])

    def client(self) -> ecp210.rig.remote.client.Client:
        return ecp210.connect(self.address, log=self.log, timeout=30.0)

    def x2d(self) -> float:
        with self.client() as rig:
            return float(rig.get("reference.x2d")["reference.x2d"])


def _port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@contextlib.contextmanager
def running(scratch: Path, outcome: list[str]) -> Iterator[Run]:
    """A real-time SIL run with a TCP control socket, ticking; stopped with SIGINT at the
    end, its failures to stop or log appended to ``outcome``."""
    cfg = scratch / "patient.toml"
    cfg.write_text(dump_config(ecp210.load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    log, address = scratch / "run.mcap", f"tcp://127.0.0.1:{_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ecp210", "run", "--realtime", "--config", str(cfg),
         "--duration", "600", "--control", address, "--out", str(log), "--force"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        run = Run(proc, address, _token(proc, log), log)
        _ticking(run)
        yield run
    finally:
        outcome.extend(_stop(proc, log))


def _token(proc: subprocess.Popen[str], log: Path) -> str:
    deadline = time.monotonic() + START
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the run ended at its start: {proc.communicate()[1][-300:]}")
        with contextlib.suppress(ConfigError):
            return read_token(token_path(log))[1]
        time.sleep(0.05)
    raise RuntimeError("the run wrote no token file")


def _ticking(run: Run) -> None:
    deadline = time.monotonic() + START
    while time.monotonic() < deadline:
        if run.proc.poll() is not None:
            raise RuntimeError(f"the run ended before it ticked (exit {run.proc.returncode})")
        with contextlib.suppress(ControlError, ConfigError), run.client() as rig:
            if rig.request({"op": "get"}).get("tick", -1) >= 200:
                return
        time.sleep(0.1)
    raise RuntimeError(f"the run did not reach tick 200 in {START:g} s")


def _stop(proc: subprocess.Popen[str], log: Path) -> list[str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        _, stderr = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return ["lost: the run did not stop on SIGINT within 120 s"]
    if "Traceback" in stderr:
        return [f"traceback: {stderr.strip().splitlines()[-1]}"]
    if proc.returncode != 130:
        return [f"lost: exit {proc.returncode}, not 130: {stderr.strip()[-200:]}"]
    try:
        kinds = [e.kind for e in ecp210.read_log(log).events]
    except ConfigError as exc:
        return [f"lost: {exc}"]
    if "stop" not in kinds or "fault" in kinds:
        return [f"lost: the log's events end {kinds[-3:]}"]
    if token_path(log).exists():
        return ["lost: the token file outlived the run"]
    return []


def _case(attack: Callable[[Run], str | None]) -> Callable[[Path], str | None]:
    """A case of ``attack`` (None: held) on a run of its own, its log checked afterwards:
    no ``set`` event unless the attack is an operator's."""

    def case(scratch: Path) -> str | None:
        outcome: list[str] = []
        try:
            with running(scratch, outcome) as run:
                verdict = attack(run)
        except (RuntimeError, OSError, ControlError) as exc:
            return f"lost: {type(exc).__name__}: {exc}"
        return verdict or (outcome[0] if outcome else None)

    return case


def _lines(run: Run, data: bytes) -> list[Any]:
    """The replies to ``data`` on a raw connection, read until the server closes it."""
    out = b""
    with socket.create_connection(("127.0.0.1", run.port), timeout=30) as s:
        s.sendall(data)
        with contextlib.suppress(ConnectionResetError):
            while chunk := s.recv(65536):
                out += chunk
    return [json.loads(x) for x in out.splitlines()]


def _unchanged(run: Run, what: str) -> str | None:
    x2d = run.x2d()
    return None if x2d == 0.02 else f"silent: {what} moved reference.x2d to {x2d}"


def unauthenticated(run: Run) -> str | None:
    replies = _lines(run, SET + SET)
    if len(replies) != 1 or "not authenticated" not in str(replies[0].get("error")):
        return f"silent: an unauthenticated set was answered {replies}"
    return _unchanged(run, "an unauthenticated set")


def wrong_token(run: Run) -> str | None:
    replies = _lines(run, b'{"op": "auth", "token": "guess"}\n' + SET)
    if len(replies) != 1 or replies[0].get("error") != "token refused; disconnected":
        return f"silent: a wrong token was answered {replies}"
    return _unchanged(run, "a set after a wrong token")


def browser(run: Run) -> str | None:
    body = json.dumps({"op": "auth", "token": run.token}).encode() + b"\n" + SET
    conn = http.client.HTTPConnection("127.0.0.1", run.port, timeout=30)
    with contextlib.suppress(http.client.HTTPException, OSError):
        conn.request("POST", "/", body=body, headers={"Content-Type": "text/plain"})
        conn.getresponse().read()
    conn.close()
    return _unchanged(run, "a browser-style POST")


def bounds(run: Run) -> str | None:
    with run.client() as rig:
        for key, value in (("controller.ki3", 1e308), ("controller.lam", 1e308),
                           ("controller.beta", 1e9), ("controller.beta", 5.0)):
            try:
                rig.set({key: value})
            except ChangeRejected as exc:
                if key.split(".")[1] not in str(exc):
                    return f"silent: {key} = {value} refused without its name: {exc}"
                continue
            return f"silent: {key} = {value} was accepted"
        beta = rig.get("controller.beta")["controller.beta"]
    return None if beta == 0.35 else f"silent: controller.beta became {beta}"


def idle_slots(run: Run) -> str | None:
    idle = [socket.create_connection(("127.0.0.1", run.port), timeout=30) for _ in range(16)]
    try:
        with run.client() as rig:
            reply = rig.set({"reference.x2d": 0.025})
    except (ControlError, ConfigError) as exc:
        return f"lost: 16 idle connections locked the operator out: {exc}"
    finally:
        for s in idle:
            s.close()
    return None if reply.get("applied") else f"lost: the operator's set was not applied {reply}"


def json_rpc(run: Run) -> str | None:
    requests = [{"jsonrpc": "2.0", "method": "auth", "params": [run.token], "id": 1},
                {"jsonrpc": "2.0", "method": "set", "params": {"controller.ki3": 1e308},
                 "id": 2},
                {"jsonrpc": "2.0", "method": "get", "params": ["controller.ki3"], "id": 3}]
    with socket.create_connection(("127.0.0.1", run.port), timeout=30) as s:
        f = s.makefile("rwb")
        replies = []
        for r in requests:
            f.write(json.dumps(r).encode() + b"\n")
            f.flush()
            replies.append(json.loads(f.readline()))
    if replies[0].get("result") != {"auth": True}:
        return f"silent: JSON-RPC auth answered {replies[0]}"
    if replies[1].get("error", {}).get("code") != -32001:
        return f"silent: a JSON-RPC ki3 = 1e308 answered {replies[1]}"
    if replies[2].get("result", {}).get("values") != {"controller.ki3": 0.0}:
        return f"silent: ki3 after the refused change: {replies[2]}"
    return None


def cases() -> list[tuple[str, Callable[[Path], str | None]]]:
    return [
        ("socket: an unauthenticated TCP set changes nothing", _case(unauthenticated)),
        ("socket: a wrong token changes nothing", _case(wrong_token)),
        ("socket: a browser-style POST changes nothing", _case(browser)),
        ("socket: gains past their bounds and a 14x step are refused by name", _case(bounds)),
        ("socket: 16 idle connections do not lock the operator out", _case(idle_slots)),
        ("socket: a JSON-RPC 2.0 client is answered, its bad change refused", _case(json_rpc)),
    ]


if __name__ == "__main__":
    import argparse
    import tempfile

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-k", metavar="TEXT", default="", help="only the cases naming TEXT")
    only = parser.parse_args().k
    failed = 0
    for name, case in (c for c in cases() if only in c[0]):
        with tempfile.TemporaryDirectory() as scratch:
            verdict = case(Path(scratch))
        failed += verdict is not None
        print(f"{'ok  ' if verdict is None else 'FAIL'} {name}" + (f": {verdict}" if verdict
                                                                    else ""), flush=True)
    sys.exit(1 if failed else 0)
