"""``ecp210 report`` follows the setpoint (issue 21): the error figure and the metrics take each
tick's own x2d, a run whose setpoint changed (a profile, a live ``set``) is measured per
segment, its segment edges and live changes are drawn on every time axis, panels show only
the signals the law has and a limited force is marked."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_client import wait_for

import ecp210
from ecp210.rig.cli.main import main as cli
from ecp210.rig.config import load_config
from ecp210.rig.lab.experiment import run_sil
from ecp210.rig.lab.figures import (
    FLOOR,
    control_figure,
    error_figure,
    positions_figure,
    terms_figure,
)
from ecp210.rig.lab.report import PER_SEGMENT, load_run, segment_rows

PROFILE = "0.02@1,0.01@1,0.025@1.5"
"""Three steps: 20 mm from 0 s, 10 mm from 1 s, 25 mm from 2 s (then held)."""
STEPS = ((0.0, 0.02), (1.0, 0.01), (2.0, 0.025))
LIVE_X2D = 0.015
LIVE_AFTER = 2600
"""The live change is asked for once the loop has passed this tick (inside the third step)."""


def by_hand(t: np.ndarray, steps: tuple[tuple[float, float], ...]) -> np.ndarray:
    """The setpoint of each tick from the step list (start time, value)."""
    x2d = np.empty(len(t))
    for t0, x in steps:
        x2d[t >= t0 - 1e-9] = x
    return x2d


def patient(duration: float, clock: str = "lockstep") -> Any:
    """configs/robust.toml on the three steps, with the shared VM's patient limits."""
    return load_config("robust").with_overrides(
        driver={"watchdog": 0.5}, safety={"stale_ticks": 1000}, reference={"profile": PROFILE},
        loop={"max_missed": 1000, "duration": duration, "clock": clock})


@pytest.fixture(scope="module")
def profile_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lockstep SIL run of the three steps (robust gains)."""
    out = tmp_path_factory.mktemp("profile") / "profile.mcap"
    run_sil(patient(3.5), out)
    return out


@pytest.fixture(scope="module")
def live_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """A real-time SIL run of the three steps with one live ``reference.x2d`` change."""
    d = tmp_path_factory.mktemp("live")
    sock, out = str(d / "c.sock"), d / "live.mcap"
    reply: dict[str, Any] = {}

    def client() -> None:
        with wait_for(sock, LIVE_AFTER, timeout=120.0) as rig:
            reply.update(rig.set({"reference.x2d": LIVE_X2D}))

    th = threading.Thread(target=client)
    th.start()
    cfg = patient(4.5, "realtime")
    result = ecp210.run(cfg, control=sock, out=out)
    th.join(30)
    assert result.exit_code == 0, result.message
    assert reply["applied"] and reply["tick"] >= LIVE_AFTER
    return out, reply


def time_axes(run: Any) -> list[Any]:
    """Every axis with time on x in the four figures of one run."""
    pos, ctl, trm = positions_figure([run]), control_figure([run]), terms_figure(run)
    return [*pos.axes, *(a for a in ctl.axes if a.get_xlabel() == "t (s)"),
            *error_figure([run]).axes, *trm.axes[0::2]]


def vlines(a: Any, gid: str) -> list[float]:
    return sorted(float(ln.get_xdata()[0]) for ln in a.get_lines() if ln.get_gid() == gid)


def check_error_figure(run: Any, want: np.ndarray) -> None:
    """The error figure's curve is |x2 − x2d(t)| of every tick (mm, floored), x2d(t) ``want``,
    and not the error to the last setpoint."""
    (line,) = [ln for ln in error_figure([run]).axes[0].get_lines() if ln.get_label() == run.label]
    x2 = run.ticks["x2"]
    e = np.maximum(np.abs(x2 - want) * 1e3, FLOOR)
    assert np.array_equal(line.get_xdata(), run.ticks["t"])
    assert np.allclose(line.get_ydata(), e, rtol=0.0, atol=1e-9)
    last = np.maximum(np.abs(x2 - want[-1]) * 1e3, FLOOR)
    assert np.abs(line.get_ydata() - last).max() > 5.0  # the old figure's curve is not this


def test_the_error_figure_and_the_metrics_follow_a_profile(profile_log: Path) -> None:
    run = load_run(profile_log)
    t = run.ticks["t"]
    want = by_hand(t, STEPS)
    assert np.array_equal(run.setpoint(), want)  # the log carries the profile's setpoint
    check_error_figure(run, want)
    last = t >= t[-1] - 1.0 + 0.5e-3
    assert run.metrics.steady_error == pytest.approx(
        float(np.mean(np.abs(run.ticks["x2"] - want)[last])), abs=1e-12)
    for a in time_axes(run):
        assert vlines(a, "segment-edge") == pytest.approx([1.0, 2.0]), a.get_ylabel()
        assert vlines(a, "live-set") == []
    row = run.row()
    assert row["settle"] == PER_SEGMENT and row["overshoot"] == PER_SEGMENT
    segs = segment_rows([run])
    assert [(s["segment"], s["t0"], s["target"]) for s in segs] == [
        ("1 step", 0.0, 20.0), ("2 step", 1.0, 10.0), ("3 step", 2.0, 25.0)]


@pytest.mark.slow
def test_the_report_follows_a_profile_and_a_live_change(live_log: tuple[Path, dict[str, Any]],
                                                        tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    path, reply = live_log
    run = load_run(path)
    t_set = reply["tick"] / 1000.0
    want = by_hand(run.ticks["t"], (*STEPS, (t_set, LIVE_X2D)))
    assert np.array_equal(run.setpoint(), want)
    check_error_figure(run, want)
    for a in time_axes(run):
        assert vlines(a, "segment-edge") == pytest.approx([1.0, 2.0]), a.get_ylabel()
        assert vlines(a, "live-set") == pytest.approx([t_set]), a.get_ylabel()
    assert cli(["report", str(path), "--out", str(tmp_path), "--no-terms"]) == 0
    printed = capsys.readouterr().out
    head = next(ln for ln in printed.splitlines() if ln.startswith("| smc-hinf"))
    assert head.count(PER_SEGMENT) == 2
    segs = [s for s in printed.splitlines() if " step |" in s or " set |" in s]
    assert [s.split("|")[2:5] for s in segs] == [
        [" 1 step ", " 0.000 ", " 20.000 "], [" 2 step ", " 1.000 ", " 10.000 "],
        [" 3 step ", " 2.000 ", " 25.000 "], [" 4 set ", f" {t_set:.3f} ", " 15.000 "]]


def test_panels_show_only_the_signals_the_law_has(tmp_path: Path) -> None:
    base = load_config("paper").with_overrides(loop={"duration": 0.5})
    logs = {}
    for kind in ("smc-hinf", "pi"):
        logs[kind] = tmp_path / f"{kind}.mcap"
        run_sil(base.with_overrides(controller={"type": kind}), logs[kind])
    smc, pi = load_run(logs["smc-hinf"]), load_run(logs["pi"])
    ylabels = {a.get_ylabel() for a in control_figure([smc]).axes}
    assert "s (14)" in ylabels and len(ylabels) == 4
    ylabels = {a.get_ylabel() for a in control_figure([pi]).axes}
    assert "s (14)" not in ylabels and ylabels == {"u (N)", "q̂2 (mm/s)", "q̂4 (mm/s)"}
    (s,) = [a for a in control_figure([smc, pi]).axes if a.get_ylabel() == "s (14)"]
    assert [ln.get_label() for ln in s.get_lines()] == ["smc-hinf"]  # not the PI


def test_a_limited_force_is_marked_and_figures_are_150_dpi(tmp_path: Path) -> None:
    cfg = load_config("paper").with_overrides(loop={"duration": 0.6},
                                              controller={"type": "lqr"})
    log = tmp_path / "lqr.mcap"
    run_sil(cfg, log)
    run = load_run(log)
    u = run.ticks["u"]
    limited = np.abs(u) >= cfg.controller.sf_umax - 1e-9  # lqr's own output limit
    assert limited.sum() > 10
    (dots,) = [ln for ln in control_figure([run]).axes[0].get_lines()
               if ln.get_gid() == "saturated"]
    assert np.array_equal(dots.get_xdata(), run.ticks["t"][limited])
    assert dots.get_label() == "saturated"
    assert cli(["report", "-q", str(log), "--out", str(tmp_path / "rep"), "--no-terms"]) == 0
    head = (tmp_path / "rep" / "error.png").read_bytes()[:24]  # 10 x 4 inches at 150 dpi
    assert (int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")) == \
        (1500, 600)
