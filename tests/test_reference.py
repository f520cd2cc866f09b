"""Reference profiles ([reference], ``ecp210 run --reference``): the shapes and their
derivatives, validation before anything moves, and SIL runs that settle each step and track a
sine and a minimum-jerk move, with the per-segment metrics of ``ecp210 report``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import ecp210
from ecp210.control.model import Mechanics
from ecp210.control.profile import segments_from_profile
from ecp210.control.reference import Reference
from ecp210.errors import ConfigError
from ecp210.rig.cli.main import main
from ecp210.rig.lab.metrics import BAND, SETTLE_LIMIT
from ecp210.rig.lab.report import load_run, run_segments

MODEL = Mechanics()


def _reference(profile: str, **kw: Any) -> Reference:
    return Reference(segments_from_profile(profile, **kw), MODEL, start=kw.get("start", 0.0))


def _sampled(ref: Reference, t0: float, t1: float, dt: float = 1e-4) -> tuple[np.ndarray, ...]:
    t = np.arange(t0, t1, dt)
    sp = [ref.at(x) for x in t]
    return t, np.array([s.x2d for s in sp]), np.array([s.v for s in sp]), np.array(
        [s.a for s in sp])


@pytest.mark.parametrize("profile", [
    "ramp:0.02@2", "cubic:0.02@1.5", "minjerk:0.02@1.5", "sine:0.003/0.5@4",
    "chirp:0.002/0.2/2@5", "csv:{csv}",
])
def test_velocity_and_acceleration_are_the_derivatives(tmp_path: Path, profile: str) -> None:
    """v and a of each shape agree with finite differences of x (and of v); the peaks that
    validation uses bound the sampled ones and, for the exact kinds, equal them."""
    (tmp_path / "wp.csv").write_text("t,x2d\n0,0\n0.5,0.004\n1.5,0.01\n2.5,0.006\n")
    ref = _reference(profile.format(csv=tmp_path / "wp.csv"))
    seg = ref.segments[0]
    t, x, v, a = _sampled(ref, 0.0, seg.duration)
    dt = t[1] - t[0]
    assert np.allclose(np.gradient(x, dt)[2:-2], v[2:-2], atol=1e-4 * (1 + np.max(abs(v))))
    if seg.kind != "ramp":  # (a ramp has none; PCHIP's acceleration steps at the knots)
        smooth = np.ones(len(t), bool)
        for k in seg.knots:
            smooth &= np.abs(t - k) > 3 * dt
        smooth[:2] = smooth[-2:] = False
        assert np.allclose(np.gradient(v, dt)[smooth], a[smooth], rtol=0,
                           atol=2e-3 * (1 + np.max(abs(a))))
    vmax, amax = seg.peaks()
    assert np.max(abs(v)) <= vmax * (1 + 1e-9) and np.max(abs(a)) <= amax * (1 + 1e-9)
    if seg.kind in ("cubic", "minjerk", "sine", "csv"):
        assert np.max(abs(v)) == pytest.approx(vmax, rel=1e-3)
        assert np.max(abs(a)) == pytest.approx(amax, rel=1e-2)


def test_moves_end_at_rest_at_their_target_and_segments_join() -> None:
    ref = _reference("0.01@1, cubic:0.03@1, minjerk:0.005@2, ramp:0.015@1, sine:0.002/1@2.5",
                     repeat=2)
    assert ref.duration == pytest.approx(2 * 7.5)
    for t, want in ((0.5, 0.01), (2.0, 0.03), (4.0, 0.005), (5.0, 0.015), (7.5 + 0.5, 0.01),
                    (100.0, ref.segments[-1].end)):
        assert ref.at(t).x2d == pytest.approx(want, abs=1e-12)
    for t in (2.0, 4.0):  # the cubic and minimum-jerk moves stop at rest
        sp = ref.at(t - 1e-9)
        assert abs(sp.v) < 1e-6
    assert abs(ref.at(4.0 - 1e-9).a) < 1e-6  # minimum jerk: no acceleration at its end
    _, x, _, _ = _sampled(ref, 1.0, 7.5, 1e-3)  # no jump once the step is over
    assert np.max(np.abs(np.diff(x))) < 1e-4
    sine = ref.at(6.25)  # a quarter period of the 1 Hz sine: its crest around 15 mm
    assert sine.x2d == pytest.approx(0.017, abs=1e-9) and sine.v == pytest.approx(0, abs=1e-9)


def test_x1d_is_the_setpoint_map_at_rest_and_the_pushing_side_in_motion() -> None:
    """At rest cart 1 waits on the side it pushed cart 2 from ((9)/(10) for the first step
    from 0); while the setpoint moves, on the side of the force cart 2 needs."""
    ref = _reference("0.02@1, ramp:0.03@1, ramp:0.02@1, -0.01@1")
    c = MODEL.c
    assert ref.at(0.5).x1d == pytest.approx(0.02 + c / 2)  # (9)/(10)
    assert ref.at(3.5).x1d == pytest.approx(-0.01 - c / 2)
    up, down = ref.at(1.5), ref.at(2.5)
    assert up.x1d > up.x2d + c / 2 and down.x1d < down.x2d - c / 2  # pushes, then pulls
    back = _reference("0.02@1, 0.01@1, hold@1, minjerk:0.015@1, hold@1")
    assert back.at(1.5).x1d == pytest.approx(0.01 - c / 2)  # it came down: the other side
    assert back.at(2.5).x1d == pytest.approx(0.01 - c / 2)
    assert back.at(4.5).x1d == pytest.approx(0.015 + c / 2)  # moved up again


def test_hold_replaces_the_rest_by_a_constant_step() -> None:
    ref = _reference("0.01@2, minjerk:0.03@2, sine:0.003/1@4")
    before = [ref.at(t) for t in (0.5, 2.5, 2.9)]
    ref.hold(3.0, 0.015)
    assert [ref.at(t) for t in (0.5, 2.5, 2.9)] == before
    for t in (3.0, 5.0, 50.0):
        sp = ref.at(t)
        assert (sp.x2d, sp.v, sp.a) == (0.015, 0.0, 0.0)
    assert ref.table()[-1]["kind"] == "step" and ref.table()[1]["t1"] == 3.0
    cfg = ecp210.load_config("paper")
    cfg.check_setpoint(0.015)
    with pytest.raises(ConfigError, match=r"x2d = 0\.059: puts cart 1 at x1d = 0\.064"):
        cfg.check_setpoint(0.059, "reference.x2d")


def _toml(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(body)
    return p


@pytest.mark.parametrize("reference, csv, says", [
    ('profile = "0.01@2, 0.07@2"', "", "outside the [safety] travel window of cart 2"),
    ('profile = "ramp:0.05@0.2"', "", "beyond [reference] v_max"),
    ('profile = "cubic:0.005@0.1"', "", "beyond [reference] a_max"),
    ('profile = "sine:0.002/6@2"', "", "beyond [reference] a_max"),
    ('profile = "minjerk:0.03@1"\na_max = 0.1', "", "a_max = 0.1"),
    ('profile = "wiggle:0.01@2"', "", "unknown kind 'wiggle'"),
    ('profile = "ramp:0.01"', "", "no duration"),
    ('profile = "0.01@2,,0.02@2"', "", "empty segment"),
    ('profile = "csv:{csv}"', "t,x\n0,0.01\n1,abc\n", "row 3"),
    ('profile = "csv:{csv}"', "0,0.01\n2,0.02\n1,0.01\n", "does not increase"),
    ('profile = "csv:{csv}"', "0,0.01,3\n", "two columns"),
    ('profile = "csv:{csv}"', "0,0.01\n", "at least two"),
    ('profile = "csv:{csv}missing"', "", "cannot read"),
    ('profile = "0.01@2"\nrepeat = 0', "", "repeat = 0"),
])
def test_bad_profiles_exit_2_before_the_drive_is_enabled(
        tmp_path: Path, capsys: pytest.CaptureFixture, reference: str, csv: str,
        says: str) -> None:
    """Refused in one line (exit 2) at the configuration: no log is written, and a driver
    handed to the session is never opened nor sent a force."""
    wp = tmp_path / "wp.csv"
    wp.write_text(csv)
    cfg = _toml(tmp_path, "[reference]\n" + reference.format(csv=wp) + "\n")
    out = tmp_path / "run.mcap"
    assert main(["run", "--config", str(cfg), "--duration", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ecp210: config error:") and says in err[0], err
    assert not out.exists()

    calls: list[str] = []

    class Untouchable:
        def __getattr__(self, name: str) -> Any:
            calls.append(name)
            raise AssertionError(f"driver.{name} used")

    with pytest.raises(ConfigError):
        ecp210.build(cfg, driver=Untouchable(), out="")  # type: ignore[arg-type]
    assert calls == []


def test_cli_reference_flag_is_validated_like_the_file(capsys: pytest.CaptureFixture) -> None:
    assert main(["run", "--reference", "0.01@2,ramp:-0.06@5", "--out", ""]) == 2
    err = capsys.readouterr().err.strip()
    assert "[reference] profile" in err and "segment 2 (ramp" in err


def test_a_single_step_profile_is_the_constant_setpoint_exactly() -> None:
    """Without [reference] the setpoint is [controller] x2d; a profile holding that same
    value gives the same run, tick for tick."""
    plain = ecp210.run("robust", duration=1.5, out="")
    step = ecp210.run(ecp210.load_config("robust").with_overrides(
        reference={"profile": "0.02@1"}), duration=1.5, out="")
    assert np.array_equal(plain.ticks["u"], step.ticks["u"])
    assert np.all(plain.ticks["x2d"] == 0.02)


def _robust_run(tmp_path: Path, profile: str, duration: float) -> Any:
    out = tmp_path / "run.mcap"
    assert main(["run", "--config", "robust", "--reference", profile, "--duration",
                 str(duration), "--out", str(out)]) == 0
    return load_run(out)


@pytest.mark.parametrize("targets, sides", [
    ((0.01, 0.02, 0.03), (1, 1, 1)),
    ((0.03, 0.01, -0.01), (1, -1, -1)),  # down, and across 0: cart 1 goes round to pull
])
def test_three_steps_each_settle_within_2s_in_the_band(
        tmp_path: Path, capsys: pytest.CaptureFixture, targets: tuple[float, ...],
        sides: tuple[int, ...]) -> None:
    """Issue 16: three targets, 4 s dwell, configs/robust.toml in SIL lockstep: x2 is inside
    ±0.5 mm of each target from 2 s after its step until the next; the log has x2d and x1d
    (cart 1 waiting on the side it pushed from)."""
    run = _robust_run(tmp_path, ", ".join(f"{x}@4" for x in targets), 12.0)
    printed = [line for line in capsys.readouterr().out.splitlines()
               if line.startswith("segment ")]
    t, x2 = run.ticks["t"], run.ticks["x2"]
    for k, (target, side) in enumerate(zip(targets, sides, strict=True)):
        inside = (t >= 4 * k) & (t < 4 * k + 4)
        assert np.all(run.ticks["x2d"][inside] == target)
        assert np.allclose(run.ticks["x1d"][inside], target + side * MODEL.c / 2)
        late = (t >= 4 * k + SETTLE_LIMIT) & (t < 4 * k + 4)
        assert np.max(np.abs(x2[late] - target)) < BAND, k
        assert abs(x2[np.searchsorted(t, 4 * k)] - target) > 5 * BAND  # a real step each time
    segs = run_segments(run)
    assert [s.kind for s in segs] == ["step"] * 3
    assert all(s.settled for s in segs), segs
    assert printed == [s.describe() for s in segs]  # the run's summary, from the same ticks
    assert printed[2].startswith(f"segment 3 step from 8 s to {targets[2] * 1e3:.2f} mm: "
                                 "settle (±0.5 mm) ")


def test_sine_and_minimum_jerk_move_are_tracked_and_reported(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A 15 mm minimum-jerk move in 1.5 s and a 3 mm, 0.2 Hz sine with the robust controller.
    Bounds from the motion itself: a cart 2 that did not follow would be off by the whole
    move (15 mm) and by the sine's RMS A/√2 = 2.1 mm; tracking keeps the move's error under
    10 % of it, the sine's RMS under a quarter of A/√2 and its peak under A/2, and x2 swings
    through the sine's amplitude. The settling after the move holds as for a step. The
    report prints per-segment numbers equal to those computed here from the ticks."""
    A, D = 0.003, 0.015
    run = _robust_run(tmp_path, f"0.01@3, minjerk:{0.01 + D}@1.5, hold@2.5, sine:{A}/0.2@10",
                      17.0)
    capsys.readouterr()
    t, x2, x2d = run.ticks["t"], run.ticks["x2"], run.ticks["x2d"]
    move = (t >= 3.0) & (t < 4.5)
    sine = (t >= 7.0) & (t < 17.0)
    e_move = np.abs(x2[move] - x2d[move])
    e_sine = x2[sine] - x2d[sine]
    assert np.max(e_move) < 0.1 * D
    assert np.sqrt(np.mean(e_sine ** 2)) < 0.25 * A / math.sqrt(2)
    assert np.max(np.abs(e_sine)) < A / 2
    last = (t >= 12.0) & (t < 17.0)  # the second period
    assert (np.max(x2[last]) - np.min(x2[last])) / 2 == pytest.approx(A, rel=0.3)

    segs = {s.kind: s for s in run_segments(run)}
    assert set(segs) == {"step", "minjerk", "hold", "sine"}
    assert segs["hold"].settled and segs["step"].settled
    assert main(["report", str(run.log.path), "--out", str(tmp_path / "rep"), "--no-terms"]) == 0
    printed = capsys.readouterr().out
    rows = {line.split("|")[2].strip(): line.split("|") for line in printed.splitlines()
            if line.count("|") == 10 and ("sine" in line or "minjerk" in line)}
    for kind, sel in (("2 minjerk", move), ("4 sine", sine)):
        e = x2[sel] - x2d[sel]
        rms, peak = float(rows[kind][8]), float(rows[kind][9])
        assert rms == pytest.approx(1e3 * np.sqrt(np.mean(e * e)), abs=1.5e-3)
        assert peak == pytest.approx(1e3 * np.max(np.abs(e)), abs=1.5e-3)
    assert "Per setpoint segment" in (tmp_path / "rep" / "metrics.md").read_text()


def test_user_controller_gets_the_setpoint_and_the_log_carries_it(tmp_path: Path) -> None:
    class Follow:
        fields = ("seen",)

        def step(self, t: float, sample: Any, setpoint: Any) -> tuple[float, tuple[float]]:
            return 300.0 * (setpoint.x1d - sample.x1), (setpoint.x2d,)

    cfg = ecp210.load_config("paper").with_overrides(reference={"profile": "0.01@1, 0.02@1"})
    out = tmp_path / "user.mcap"
    res = ecp210.run(cfg, controller=Follow(), duration=2.0, out=out)
    assert res.exit_code == 0
    log = ecp210.read_log(out)
    assert {"x1d", "x2d", "seen"} <= set(log.ticks)
    assert np.array_equal(log.ticks["seen"], log.ticks["x2d"])
    t = log.ticks["t"]
    assert np.all(log.ticks["x2d"][t < 1.0] == 0.01) and np.all(log.ticks["x2d"][t >= 1.0]
                                                                  == 0.02)


def test_hold_between_ticks_changes_the_setpoint_and_the_cart_follows() -> None:
    """``Session.reference.hold`` (what a live ``x2d`` change calls): from that time on the
    logged x2d is the new constant and cart 2 settles there as after a step."""
    session = ecp210.build(ecp210.load_config("robust").with_overrides(
        reference={"profile": "0.02@3"}), duration=4.0, out="")
    assert session.reference is not None
    session.reference.hold(1.5, 0.01)
    res = session.run()
    t, x2, x2d = res.ticks["t"], res.ticks["x2"], res.ticks["x2d"]
    assert np.all(x2d[t < 1.5] == 0.02) and np.all(x2d[t >= 1.5] == 0.01)
    assert abs(x2[np.searchsorted(t, 1.5)] - 0.02) < BAND  # it was at the first target
    assert np.max(np.abs(x2[t >= 1.5 + SETTLE_LIMIT] - 0.01)) < BAND
