"""Live changes without a loop: addresses, framing, the key table and validation, the
controllers' prepared changes, the CLI's KEY=VALUE parsing (docs/live.md)."""

from __future__ import annotations

import json
import math
import socket
from pathlib import Path

import pytest

import ecp210
from ecp210.errors import ChangeRejected, ConfigError, ControlError
from ecp210.rig.cli.main import main
from ecp210.rig.cli.set import parse_assignments
from ecp210.rig.remote.change import live_keys, prepare_change
from ecp210.rig.remote.server import ControlServer
from ecp210.rig.remote.wire import MAX_LINE, decode, parse_address
from ecp210.rig.session import controller_for
from ecp210.sample import Sample


def paper(**controller: object) -> ecp210.rig.config.Config:
    return ecp210.load_config("paper").with_overrides(controller=controller)


# -- addresses and framing ---------------------------------------------------------------------

def test_addresses_are_loopback_unless_allowed() -> None:
    assert parse_address("/tmp/x.sock").path == "/tmp/x.sock"
    assert parse_address("unix:/tmp/y.sock").path == "/tmp/y.sock"
    a = parse_address("tcp://127.0.0.1:5000")
    assert (a.family, a.host, a.port) == ("tcp", "127.0.0.1", 5000)
    assert parse_address("tcp://[::1]:5000").host == "::1"
    assert parse_address("tcp://localhost:1").port == 1
    for bad in ("tcp://0.0.0.0:5000", "tcp://192.168.1.4:5000", "tcp://example.com:80"):
        with pytest.raises(ConfigError, match="not a loopback address"):
            parse_address(bad)
        assert parse_address(bad, allow_remote=True).family == "tcp"
    for bad in ("tcp://127.0.0.1", "tcp://127.0.0.1:0", "tcp://127.0.0.1:99999",
                "tcp://:80", "udp://127.0.0.1:5", "", "x" * 200):
        with pytest.raises(ConfigError):
            parse_address(bad)


@pytest.mark.parametrize(("line", "why"), [
    (b"\xff\xfe garbage", "not UTF-8"),
    (b"{\"op\": \"set\", \"set\": {\"controller.beta\": 0.5", "not JSON"),
    (b"hello", "not JSON"),
    (b"{\"op\": \"set\", \"set\": {\"controller.beta\": NaN}}", "not JSON"),
    (b"[" * 100_000, "not JSON"),
])
def test_bad_lines_are_named(line: bytes, why: str) -> None:
    with pytest.raises(ChangeRejected, match=why):
        decode(line)


def test_a_request_decodes() -> None:
    assert decode(b'{"op": "get"}') == {"op": "get"}


# -- the key table and validation --------------------------------------------------------------

def test_live_keys_follow_the_law() -> None:
    smc = live_keys(paper())
    assert {"reference.x2d", "controller.beta", "controller.lam", "safety.force_limit"} <= set(smc)
    assert "controller.type" not in smc and "loop.rate" not in smc
    assert "controller.pi_kp" not in smc
    pi = live_keys(paper(type="pi"))
    assert "controller.pi_kp" in pi and "controller.beta" not in pi
    user = live_keys(paper(type="python:mod:Law"))
    assert "reference.x2d" not in user and "safety.v_limit" in user


def test_a_group_is_validated_and_built() -> None:
    cfg = paper()
    change = prepare_change(cfg, controller_for(cfg),
                            {"controller.beta": 0.5, "controller.x2d": 0.01}, 7)
    assert dict(change.values) == {"controller.beta": 0.5, "reference.x2d": 0.01}
    assert dict(change.was) == {"controller.beta": 0.35, "reference.x2d": 0.02}
    assert change.config.controller.beta == 0.5 and change.config.controller.x2d == 0.01
    assert change.safety is None and change.controller is not None
    assert cfg.controller.beta == 0.35  # the running configuration is untouched
    event = json.loads('{"tick": 3, "t": 0.003, ' + change.text)
    assert event["id"] == 7 and event["set"]["controller.beta"] == 0.5


@pytest.mark.parametrize(("request_", "why"), [
    ({"controller.beta": -1}, r"beta = -1: must be a finite number in \(0, 100\]"),
    ({"controller.beta": "fast"}, "beta = 'fast'"),
    ({"controller.beta": 0.05}, r"sliding condition \(18\)"),
    ({"reference.x2d": 0.2}, r"x2d = 0.2: must be a finite number in \[-0.05, 0.05\]"),
    ({"reference.x2d": 0.03, "safety.x2_max": 0.025}, "outside the \\[safety\\] travel window"),
    ({"safety.force_limit": 20.0}, "only get tighter; it cannot be raised past 10"),
    ({"safety.x1_min": -0.05}, "cannot be lowered past -0.04"),
    ({"controller.type": "pi"}, "'controller.type': not live-settable"),
    ({"loop.rate": 500.0}, "'loop.rate': not live-settable"),
    ({"controller.pi_kp": 10.0}, "'controller.pi_kp': not live-settable with controller "
                                 "'smc-hinf'"),
    ({"nosuch.key": 1}, "'nosuch.key': no such key"),
    ({"controller.x2d": 0.01, "reference.x2d": 0.02}, "given twice"),
    ({}, "non-empty object"),
    ([1, 2], "non-empty object"),
    ({"controller.beta": math.inf}, "beta = inf"),
])
def test_a_bad_change_is_rejected_with_one_line(request_: object, why: str) -> None:
    cfg = paper()
    with pytest.raises(ChangeRejected, match=why) as err:
        prepare_change(cfg, controller_for(cfg), request_, 1)
    assert "\n" not in str(err.value)


def test_tighter_safety_limits_are_accepted() -> None:
    cfg = paper()
    change = prepare_change(cfg, controller_for(cfg),
                            {"safety.force_limit": 5.0, "safety.x2_min": -0.01,
                             "safety.stale_ticks": 3}, 1)
    assert change.safety.force_limit == 5.0 and change.safety.x2_min == -0.01
    assert change.controller is None


def test_a_design_that_fails_is_rejected() -> None:
    cfg = paper(type="lqr")
    with pytest.raises(ChangeRejected, match="lqr_q"):
        prepare_change(cfg, controller_for(cfg), {"controller.lqr_q": [0, 0, 1e5, 0, 0]}, 1)


# -- the controllers' prepared changes ---------------------------------------------------------

def _settled(ctrl: object, x1: float, x2: float) -> None:
    """Step a controller a while on a frozen sample (the observer converges on it)."""
    for k in range(1000):
        ctrl.step(k * 1e-3, Sample(k, k * 1e-3, x1, x2, 0))  # type: ignore[attr-defined]


@pytest.mark.parametrize("kind", ["smc-hinf", "pi", "pd1", "lqr"])
def test_a_setpoint_change_keeps_the_carts_where_they_are(kind: str) -> None:
    """A new x2d moves the coordinates q = x - xd (8), not the estimated carts: after the
    change the observer's x̂ = q̂ + xd is unchanged, and x1d follows by (9)/(10)."""
    cfg = paper(type=kind)
    ctrl = controller_for(cfg)
    ctrl.reset(Sample(0, 0.0, 0.015, 0.012, 0))
    _settled(ctrl, 0.015, 0.012)
    ob = ctrl.observer
    before = (ob.q1 + ob.x1d, ob.q3 + ob.x2d)
    apply = prepare_change(cfg, ctrl, {"reference.x2d": -0.01}, 1).controller
    assert ctrl.x2d == 0.02  # built, not applied
    apply(1.0)
    c = cfg.model.c
    assert ctrl.x2d == -0.01 and ctrl.x1d == pytest.approx(-0.01 - c / 2)
    assert (ob.q1 + ob.x1d, ob.q3 + ob.x2d) == pytest.approx(before, abs=1e-15)
    out = ctrl.step(1.0, Sample(1000, 1.0, 0.015, 0.012, 0))
    fields = ctrl.fields
    assert out.signals[fields.index("x2d")] == -0.01
    assert out.signals[fields.index("q3")] == pytest.approx(0.012 + 0.01)


def test_a_gain_change_reaches_the_law() -> None:
    cfg = paper(type="pi")
    ctrl = controller_for(cfg)
    ctrl.reset(Sample(0, 0.0, 0.0, 0.0, 0))
    ctrl.step(0.0, Sample(0, 0.0, 0.0, 0.0, 0))  # the warm-up starts
    out = ctrl.step(0.5, Sample(1, 0.5, 0.0, 0.0, 0))  # past it: u_p = kp (x2d - x2)
    assert out.signals[ctrl.fields.index("u_p")] == pytest.approx(150.0 * 0.02)
    prepare_change(cfg, ctrl, {"controller.pi_kp": 50.0}, 1).controller(0.5)
    out = ctrl.step(0.501, Sample(2, 0.501, 0.0, 0.0, 0))
    assert out.signals[ctrl.fields.index("u_p")] == pytest.approx(50.0 * 0.02)



def test_a_sliding_gain_change_lands_when_applied_not_when_prepared() -> None:
    """The new β reaches law (15)'s discontinuous term at the tick it is applied (the
    change is built on the socket's thread; until then the running law is untouched)."""
    cfg = paper(type="smc")
    ctrl = controller_for(cfg)
    m1 = cfg.model.m1

    def disc(t: float, seq: int) -> float:
        out = ctrl.step(t, Sample(seq, t, 0.0, 0.0, 0))  # 20 mm short of x2d
        u_disc, n_s = (out.signals[ctrl.fields.index(k)] for k in ("u_disc", "n_s"))
        return abs(u_disc * n_s / m1)  # β |sign s|

    ctrl.reset(Sample(0, 0.0, 0.0, 0.0, 0))
    ctrl.step(0.0, Sample(0, 0.0, 0.0, 0.0, 0))
    assert disc(0.5, 1) == 0.0  # the activation tick: s = 0 (s0 = paper-literal)
    assert disc(0.501, 2) == pytest.approx(0.35)
    apply = prepare_change(cfg, ctrl, {"controller.beta": 0.5}, 1).controller
    assert disc(0.502, 3) == pytest.approx(0.35)
    apply(0.503)
    assert disc(0.503, 4) == pytest.approx(0.5)


# -- the CLI's parsing and a server without a loop ---------------------------------------------

def test_assignments_parse() -> None:
    assert parse_assignments(["controller.beta=0.5", "reference.x2d=-1e-3",
                              "controller.lqr_q=[0, 0, 1, 0, 1]"]) == {
        "controller.beta": 0.5, "reference.x2d": -1e-3, "controller.lqr_q": [0, 0, 1, 0, 1]}
    for bad, why in (("controller.beta", "KEY=VALUE"), ("=1", "KEY=VALUE"),
                     ("controller.beta=fast", "must be JSON")):
        with pytest.raises(ChangeRejected, match=why):
            parse_assignments([bad])


def test_set_without_a_run_is_one_line_exit_1(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    assert main(["set", "--control", str(tmp_path / "none.sock"), "controller.beta=0.5"]) == 1
    err = capsys.readouterr().err.strip()
    assert "cannot connect" in err and "\n" not in err
    with pytest.raises(ControlError):
        ecp210.connect(str(tmp_path / "none.sock"))


def test_set_with_a_malformed_value_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["set", "--control", str(tmp_path / "x.sock"), "controller.beta=fast"]) == 2
    assert "rejected: 'controller.beta=fast'" in capsys.readouterr().err


def test_the_socket_is_refused_when_busy_or_not_a_socket(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    with ControlServer(str(path)), pytest.raises(ConfigError, match="another run is listening"):
        ControlServer(str(path))
    assert not path.exists()  # removed on close
    stale = socket.socket(socket.AF_UNIX)
    stale.bind(str(path))
    stale.close()  # a socket file nobody listens on: taken over
    ControlServer(str(path)).close()
    path.write_text("not a socket")
    with pytest.raises(ConfigError, match="exists and is not a socket"):
        ControlServer(str(path))
    with pytest.raises(ConfigError, match="not a loopback"):
        ControlServer("tcp://10.1.2.3:4000")


def test_run_refuses_a_remote_control_address_before_anything_moves(
        capsys: pytest.CaptureFixture) -> None:
    assert main(["run", "--duration", "0.1", "--out", "", "--control",
                 "tcp://8.8.8.8:4000"]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a loopback address" in err and "--control-remote" in err


def test_max_line_is_documented() -> None:
    doc = (Path(__file__).parent.parent / "docs" / "live.md").read_text()
    assert f"{MAX_LINE}" in doc
    for key in live_keys(paper()):
        assert f"`{key.split('.')[1]}`" in doc or f"`{key}`" in doc, key


class _Law:
    """A user's controller: no live gains, no live setpoint."""

    name = "mine"

    def step(self, t: float, sample: Sample) -> float:
        return 0.0


def test_a_user_controller_takes_the_safety_keys_only() -> None:
    cfg = paper()
    with pytest.raises(ChangeRejected, match=r"'reference\.x2d': not live-settable with "
                                             r"controller 'mine'"):
        prepare_change(cfg, _Law(), {"reference.x2d": 0.01}, 1)
    assert prepare_change(cfg, _Law(), {"safety.v_limit": 0.5}, 1).safety.v_limit == 0.5


def test_the_q3_integral_is_live_only_while_u_inf_runs() -> None:
    assert "controller.ki3" in live_keys(paper())
    off = ecp210.load_config("paper").with_overrides(hinf={"enabled": False})
    assert "controller.ki3" not in live_keys(off) and "controller.beta" in live_keys(off)


def test_a_tcp_socket_without_a_loop_answers_and_queues(tmp_path: Path) -> None:
    """The server alone (no loop takes the queue): get reads the running values, a valid set
    is queued and said to be so, garbage is answered with the reason; over loopback TCP."""
    from types import SimpleNamespace

    with socket.socket() as probe:  # a free port
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    cfg = paper()
    session = SimpleNamespace(config=cfg, controller=controller_for(cfg), telemetry=None)
    address = f"tcp://127.0.0.1:{port}"
    with ControlServer(address, ack_timeout=0.2) as server:
        queue = server.serve(session)
        with ecp210.connect(address, token=server.token) as rig:
            assert rig.get("reference.x2d", "loop.rate") == {"reference.x2d": 0.02,
                                                             "loop.rate": 1000.0}
            reply = rig.set(reference__x2d=0.03)
            assert reply["applied"] is False and "queued" in reply["note"]
            assert rig.request({"op": "jump"})["error"] == ("op 'jump': must be 'set', 'get' or "
                                                            "'auth'")
            with pytest.raises(ChangeRejected, match="cannot be raised"):
                rig.set({"safety.force_limit": 11.0})
        (change,) = queue.inbox
        assert dict(change.values) == {"reference.x2d": 0.03}
        assert rig.address.port == port
        with socket.create_connection(("127.0.0.1", port)) as raw:
            raw.sendall(b"\x00\x01\x02\n")
            assert json.loads(raw.recv(4096)) == {
                "ok": False, "error": "request is not JSON (one JSON object per line)"}
    assert server.summary() == (f"control {address}: 6 requests, 1 changes accepted, "
                                "1 rejected, 2 malformed, 0 connections refused, "
                                "0 unauthenticated")


def test_a_state_feedback_gain_is_designed_again_and_the_estimate_stays() -> None:
    cfg = paper(type="lqr")
    ctrl = controller_for(cfg)
    ctrl.reset(Sample(0, 0.0, 0.01, 0.008, 0))
    _settled(ctrl, 0.01, 0.008)
    estimate = list(ctrl.estimator.e)
    change = prepare_change(cfg, ctrl, {"controller.lqr_r": 10.0}, 1)
    redesigned = controller_for(change.config).K  # the design of the new settings from scratch
    assert redesigned != ctrl.K
    change.controller(1.0)
    assert redesigned == ctrl.K and ctrl.estimator.e == estimate


def test_a_pi_gain_change_keeps_the_integral() -> None:
    cfg = paper(type="pi")
    ctrl = controller_for(cfg)
    ctrl.reset(Sample(0, 0.0, 0.0, 0.0, 0))
    _settled(ctrl, 0.0, 0.01)  # 10 mm short: the integral grows
    integral = ctrl.pi.integral
    assert integral > 0
    change = prepare_change(cfg, ctrl, {"controller.pi_ki": 60.0, "controller.pi_umax": 4.0}, 1)
    change.controller(1.0)
    assert ctrl.pi.integral == integral
    assert (ctrl.pi.ki, ctrl.pi.umax, ctrl.pi.i_max) == (60.0, 4.0, 4.0 / 60.0)
