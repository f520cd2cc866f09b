"""Who may use a run's control socket and how (docs/live.md, "Authentication", "JSON-RPC 2.0"):
the TCP token, Unix peer credentials, a browser's request, idle connections' slots, the gains'
bounds and step limit. The server runs without a loop here (no loop takes its queue)."""

from __future__ import annotations

import contextlib
import http.client
import json
import os
import re
import signal
import socket
import stat
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

import ecp210
from ecp210.control.registry import laws
from ecp210.control.settings import ControllerSettings
from ecp210.errors import ChangeRejected, ConfigError
from ecp210.rig.cli.main import main
from ecp210.rig.remote.change import prepare_change
from ecp210.rig.remote.server import ControlServer
from ecp210.rig.session import controller_for

DOC = Path(__file__).parent.parent / "docs" / "live.md"


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@contextlib.contextmanager
def serving(address: str | None = None, **options: Any) -> Iterator[ControlServer]:
    """A control server of the paper's run, without a loop (a set is queued, not applied)."""
    cfg = ecp210.load_config("paper")
    session = SimpleNamespace(config=cfg, controller=controller_for(cfg), telemetry=None)
    with ControlServer(address or f"tcp://127.0.0.1:{free_port()}", ack_timeout=0.1,
                       **options) as server:
        server.serve(session)
        yield server


def raw(server: ControlServer) -> socket.socket:
    s = socket.create_connection((server.address.host, server.address.port), timeout=10)
    return s


def lines(s: socket.socket, *requests: bytes) -> list[Any]:
    """Send ``requests`` (one line each), read the replies until the server closes."""
    s.sendall(b"".join(r + b"\n" for r in requests))
    out = b""
    with contextlib.suppress(ConnectionResetError):
        while chunk := s.recv(65536):
            out += chunk
    return [json.loads(x) for x in out.splitlines()]


def closed(s: socket.socket, within: float = 20.0) -> bool:
    """The server closed ``s`` within ``within`` seconds (nothing sent)."""
    s.settimeout(within)
    try:
        return s.recv(1) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


SET = b'{"op": "set", "set": {"reference.x2d": 0.03}}'


# -- item 1: TCP needs the run's token ---------------------------------------------------------

def test_an_unauthenticated_tcp_client_changes_nothing() -> None:
    with serving() as server:
        assert server.token and len(server.token) >= 40
        with raw(server) as s:  # a set straight away: refused, then closed
            (reply,) = lines(s, SET, SET)
        assert reply["ok"] is False and "not authenticated" in reply["error"]
        with raw(server) as s:  # a wrong token: refused, then closed
            (reply,) = lines(s, b'{"op": "auth", "token": "guess"}', SET)
        assert reply == {"ok": False, "error": "token refused; disconnected"}
        with raw(server) as s:
            (reply,) = lines(s, b'{"op": "get"}')
        assert reply["ok"] is False and "not authenticated" in reply["error"]
        assert not server.queue.inbox and server.accepted == 0
        with pytest.raises(ConfigError, match="needs the run's token"):
            ecp210.connect(str(server.address))
        with pytest.raises(ConfigError, match="token refused"):
            ecp210.connect(str(server.address), token="guess")
        with ecp210.connect(str(server.address), token=server.token) as rig:
            assert rig.set(reference__x2d=0.03)["applied"] is False  # queued: no loop here
        assert len(server.queue.inbox) == 1
    assert "4 unauthenticated" in server.summary()  # the client without one never sent


def test_the_token_file_sits_beside_the_log_mode_0600(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    token_file = tmp_path / "run.mcap.token"
    with serving(token_file=token_file) as server:
        assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
        data = json.loads(token_file.read_text())
        assert data == {"control": str(server.address), "token": server.token,
                        "pid": os.getpid()}
        with ecp210.connect(str(server.address), log=log) as rig:
            assert rig.get("reference.x2d") == {"reference.x2d": 0.02}
        assert main(["get", "--control", str(server.address), "--log", str(log),
                     "reference.x2d"]) == 0
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("ECP210_TOKEN", server.token)
            assert main(["set", "--control", str(server.address), "reference.x2d=0.01"]) == 0
        assert main(["get", "--control", str(server.address), "--token", "nope"]) == 2
        assert main(["get", "--control", str(server.address)]) == 2
    assert not token_file.exists()  # removed with the socket


def test_a_token_file_of_a_live_run_is_refused_a_stale_one_replaced(tmp_path: Path) -> None:
    token_file = tmp_path / "run.mcap.token"
    token_file.write_text(json.dumps({"control": "tcp://127.0.0.1:1", "token": "x",
                                      "pid": os.getppid()}))
    with pytest.raises(ConfigError, match=f"the run of pid {os.getppid()} uses it"):
        ControlServer(f"tcp://127.0.0.1:{free_port()}", token_file=token_file)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    token_file.write_text(json.dumps({"control": "tcp://127.0.0.1:1", "token": "x",
                                      "pid": int(dead.stdout)}))
    with serving(token_file=token_file) as server:
        assert json.loads(token_file.read_text())["token"] == server.token


def test_a_token_file_of_another_address_is_named(tmp_path: Path) -> None:
    with (serving(token_file=tmp_path / "a.mcap.token"), serving() as other,
          pytest.raises(ConfigError, match=r"is the token of tcp://127\.0\.0\.1:")):
        ecp210.connect(str(other.address), log=tmp_path / "a.mcap")


def as_nobody(path: str, data: bytes) -> bytes:
    """What a process of user ``nobody`` reads back after sending ``data`` to ``path``."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: no Python clean-up, only os._exit
        code = 1
        try:
            os.close(read)
            os.setgid(65534)
            os.setuid(65534)
            s = socket.socket(socket.AF_UNIX)
            s.settimeout(10)
            s.connect(path)
            code = 2  # connected
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):  # closed before
                s.sendall(data)                                    # or after the line
                os.write(write, s.recv(4096) or b"")
            code = 0
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read, "rb") as f:
        got = f.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, "the child could not connect"
    return got


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to connect as another user")
def test_a_unix_peer_of_another_user_changes_nothing() -> None:
    """The socket file is 0600; opened up here on purpose, the peer's uid still refuses."""
    folder = tempfile.mkdtemp(prefix="ecp210-peer-")
    os.chmod(folder, 0o755)
    path = os.path.join(folder, "c.sock")
    try:
        with serving(path) as server:
            os.chmod(path, 0o666)
            assert as_nobody(path, SET + b"\n") == b""  # closed unanswered
            assert not server.queue.inbox and server.unauthorized == 1
            with ecp210.connect(path) as rig:  # the run's own user (root) is served
                assert rig.get("reference.x2d") == {"reference.x2d": 0.02}
    finally:
        with contextlib.suppress(OSError):
            os.rmdir(folder)


def test_control_remote_is_for_tcp_only(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["run", "--duration", "0.1", "--out", "", "--control-remote", "--control",
                 str(tmp_path / "c.sock")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--control-remote is for a tcp://HOST:PORT address" in err and "\n" not in err


# -- item 2: anything that is not the protocol closes the connection --------------------------

def test_a_browser_style_request_changes_nothing() -> None:
    """A no-cors POST as a web page sends it, its body the valid lines (the token included,
    which a page cannot know): the request line closes the connection, nothing is read on."""
    with serving() as server:
        body = (json.dumps({"op": "auth", "token": server.token}).encode() + b"\n" + SET
                + b"\n")
        conn = http.client.HTTPConnection(server.address.host, server.address.port, timeout=10)
        with pytest.raises((http.client.HTTPException, OSError)):
            conn.request("POST", "/", body=body, headers={"Content-Type": "text/plain"})
            conn.getresponse().read()
        conn.close()
        with raw(server) as s:  # a header line alone is not the protocol either
            (reply,) = lines(s, b"Host: 127.0.0.1", SET)
        assert reply["ok"] is False and "not JSON" in reply["error"]
        assert not server.queue.inbox and server.accepted == 0
        assert server.malformed == 2


# -- item 4: idle connections cannot hold the slots -------------------------------------------

def test_sixteen_idle_connections_do_not_lock_the_operator_out() -> None:
    with serving(max_clients=16, idle=60.0, auth_timeout=60.0) as server:
        idle = [raw(server) for _ in range(16)]
        try:
            with ecp210.connect(str(server.address), token=server.token) as rig:
                assert rig.get("reference.x2d") == {"reference.x2d": 0.02}
                more = [raw(server) for _ in range(20)]  # the operator's session holds
                assert rig.set(reference__x2d=0.03)["values"] == {"reference.x2d": 0.03}
                for s in more:
                    s.close()
        finally:
            for s in idle:
                s.close()
        assert len(server.queue.inbox) == 1


def test_idle_and_unauthenticated_connections_are_closed() -> None:
    with serving(idle=0.5, auth_timeout=0.5) as server:
        with raw(server) as waiting:
            waiting.sendall(b'{"op": "se')  # half a line: not a request, no authentication
            assert closed(waiting)
        with ecp210.connect(str(server.address), token=server.token) as rig:
            assert closed(rig._sock)  # authenticated, then silent for longer than idle


# -- item 3: bounds and the step limit of a live change ---------------------------------------

def paper(**controller: object) -> ecp210.rig.config.Config:
    return ecp210.load_config("paper").with_overrides(controller=controller)


@pytest.mark.parametrize(("key", "value", "why"), [
    ("controller.ki3", 1e308, r"ki3 = 1e\+308: must be a finite number in \[0, 10000\]"),
    ("controller.lam", 1e308, r"lam = 1e\+308: must be a finite number in \[0, 1000\]"),
    ("controller.beta", 1e9, r"beta = 1000000000.0: must be a finite number in \(0, 100\]"),
    ("controller.alpha", 1e300, r"alpha = 1e\+300: must be a finite number in \(0, 1e\+12\]"),
    ("controller.i3_zone", 5.0, r"i3_zone = 5.0: must be a finite number in \(0, 0.1\]"),
])
def test_a_gain_past_its_bound_is_refused_by_name(key: str, value: float, why: str) -> None:
    cfg = paper()
    with pytest.raises(ChangeRejected, match=why):
        prepare_change(cfg, controller_for(cfg), {key: value}, 1)


def test_a_gain_moves_at_most_tenfold_in_one_change() -> None:
    cfg = paper()
    ctrl = controller_for(cfg)
    with pytest.raises(ChangeRejected, match=r"beta = 5.0: a live change moves a gain at most "
                                             r"10x from its value 0.35"):
        prepare_change(cfg, ctrl, {"controller.beta": 5.0}, 1)
    assert dict(prepare_change(cfg, ctrl, {"controller.beta": 3.5}, 1).values) == {
        "controller.beta": 3.5}
    assert prepare_change(cfg, ctrl, {"controller.ki3": 300.0}, 1)  # from 0: its bound only
    pi = paper(type="pi")
    assert prepare_change(pi, controller_for(pi), {"controller.pi_kp": 0.0}, 1)  # to 0: off
    place = paper(type="place")
    with pytest.raises(ChangeRejected, match="place_poles"):
        prepare_change(place, controller_for(place),
                       {"controller.place_poles": [-8.0, -10.0, -12.0, -20.0, -2500.0]}, 1)


def test_a_config_file_past_a_bound_is_refused(tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[controller]\nbeta = 1e9\n')
    assert main(["run", "--config", str(bad), "--duration", "0.1", "--out", ""]) == 2
    assert "beta = 1000000000.0: must be a finite number in (0, 100]" in capsys.readouterr().err


def test_the_bounds_are_documented_as_the_settings_say() -> None:
    """docs/live.md's table of bounds: every live gain, each bound the one the settings take
    (the value itself accepted, 1 % past it refused)."""
    section = DOC.read_text().split("## Bounds", 1)[1].split("\n## ", 1)[0]
    rows = dict(re.findall(r"^\| `(\w+)` \| (-?[\d.e+]+) \|", section, re.M))
    keys = set(ControllerSettings.__dataclass_fields__)  # a test's own law may be registered
    gains = {g for law in laws() for g in (*law.live, *law.hinf_keys) if g in keys}
    assert gains <= set(rows), gains - set(rows)
    defaults = ControllerSettings()
    for name in gains:
        bound = float(rows[name])
        default = getattr(defaults, name)
        at = [bound] * len(default) if isinstance(default, tuple) else bound
        past = [bound * 1.01] * len(default) if isinstance(default, tuple) else bound * 1.01
        ControllerSettings(**{name: at})
        with pytest.raises(ConfigError, match=name):
            ControllerSettings(**{name: past})


# -- JSON-RPC 2.0 -------------------------------------------------------------------------------

def rpc(s: socket.socket, message: object) -> Any:
    s.sendall(json.dumps(message).encode() + b"\n")
    return json.loads(s.makefile("rb").readline())


def test_json_rpc_requests_are_answered() -> None:
    with serving() as server, raw(server) as s:
        reply = rpc(s, {"jsonrpc": "2.0", "method": "set", "params": {"reference.x2d": 0.03},
                        "id": 1})
        assert reply["id"] == 1 and reply["error"]["code"] == -32000
        assert "not authenticated" in reply["error"]["message"]
        assert closed(s) and not server.queue.inbox
    with serving() as server, raw(server) as s:
        assert rpc(s, {"jsonrpc": "2.0", "method": "auth", "params": [server.token],
                       "id": "a"}) == {"jsonrpc": "2.0", "result": {"auth": True}, "id": "a"}
        got = rpc(s, {"jsonrpc": "2.0", "method": "get", "params": ["reference.x2d"], "id": 2})
        assert got["id"] == 2 and got["result"]["values"] == {"reference.x2d": 0.02}
        assert got["result"]["tick"] == -1 and "controller.beta" in got["result"]["live"]
        done = rpc(s, {"jsonrpc": "2.0", "method": "set",
                       "params": {"reference.x2d": 0.03}, "id": 3})
        assert done["result"]["values"] == {"reference.x2d": 0.03}
        assert done["result"]["applied"] is False  # queued: no loop here
        bad = rpc(s, {"jsonrpc": "2.0", "method": "set", "params": {"controller.ki3": 1e308},
                      "id": 4})
        assert bad["error"]["code"] == -32001 and "ki3 = 1e+308" in bad["error"]["message"]
        assert rpc(s, {"jsonrpc": "2.0", "method": "jump", "id": 5})["error"]["code"] == -32601
        assert rpc(s, {"jsonrpc": "2.0", "method": "get", "params": {"keys": "x"},
                       "id": 6})["error"]["code"] == -32602
        assert rpc(s, {"jsonrpc": "1.0", "method": "get", "id": 7})["error"]["code"] == -32600
        batch = rpc(s, [{"jsonrpc": "2.0", "method": "get", "params": ["loop.rate"], "id": 8},
                        {"jsonrpc": "2.0", "method": "set",
                         "params": {"controller.beta": 0.5}},  # a notification: no reply
                        {"jsonrpc": "2.0", "method": "get", "params": ["controller.beta"],
                         "id": 9}])
        assert [r["id"] for r in batch] == [8, 9]
        assert batch[0]["result"]["values"] == {"loop.rate": 1000.0}
        assert rpc(s, [])["error"]["code"] == -32600
        assert len(server.queue.inbox) == 2


# -- end to end: `ecp210 run --control tcp://...` ----------------------------------------------

@pytest.mark.slow
def test_a_tcp_run_prints_its_token_and_takes_it_from_beside_the_log(tmp_path: Path) -> None:
    """The token line on stderr, the 0600 file beside the log while the run lives, `ecp210
    set --log` applying a change, a browser's POST changing nothing, the file gone at the end."""
    from ecp210.rig.config import dump_config

    cfg, log = tmp_path / "patient.toml", tmp_path / "run.mcap"
    cfg.write_text(dump_config(ecp210.load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    address = f"tcp://127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "ecp210", "run", "--realtime", "--config",
                             str(cfg), "--duration", "600", "--control", address, "--out",
                             str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stderr.readline()
        assert line.startswith(f"control {address}: token "), line
        token = line.split("token ")[1].split()[0]
        token_file = tmp_path / "run.mcap.token"
        assert json.loads(token_file.read_text())["token"] == token
        assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
        cli = [sys.executable, "-m", "ecp210"]
        for _ in range(600):  # the socket answers once the run is built
            got = subprocess.run([*cli, "get", "--control", address, "--log", str(log)],
                                 capture_output=True, text=True, timeout=120)
            if got.returncode == 0:
                break
        assert got.returncode == 0, got.stderr
        conn = http.client.HTTPConnection("127.0.0.1", int(address.rpartition(":")[2]),
                                          timeout=30)
        with pytest.raises((http.client.HTTPException, OSError)):
            conn.request("POST", "/", body=SET + b"\n")
            conn.getresponse().read()
        done = subprocess.run([*cli, "set", "--control", address, "--log", str(log),
                               "controller.beta=0.5"], capture_output=True, text=True,
                              timeout=120)
        assert done.returncode == 0 and "applied at tick" in done.stdout, done.stderr
    finally:
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert not (tmp_path / "run.mcap.token").exists()
    events = ecp210.read_log(log).events
    sets = [json.loads(e.text)["set"] for e in events if e.kind == "set"]
    assert sets == [{"controller.beta": 0.5}]  # the browser's x2d never landed
    assert token not in "".join(e.text for e in events)  # the log never holds the token
