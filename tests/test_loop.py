"""The executive: a lockstep run is the plain fixed-step loop of plant + controller, records are
complete, and every way out (end, exception, SIGINT, SIGTERM) writes 0 N and closes."""

from __future__ import annotations

import signal

import numpy as np
import pytest
from test_loop_fakes import FakeController, FakeDriver, FakeTelemetry, config

from ecp210.drivers import open_driver
from ecp210.rig.clock import LockstepClock
from ecp210.rig.config import load_config
from ecp210.rig.loop import TIMING_FIELDS
from ecp210.rig.session import build, controller_for
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS
from ecp210.sample import Sample
from ecp210.sim.plant import Plant
from ecp210.sim.sensors import Actuator, Encoder


def plain_loop(cfg, n: int, newtons_per_count: float) -> dict[str, np.ndarray]:
    """Plant + sensors + controller stepped by hand: sample, control, DAC, hold for a period."""
    p, period = cfg.plant, cfg.loop.period
    plant, enc, act = Plant(p), Encoder(p.encoder), Actuator(p.actuator)
    ctrl = controller_for(cfg)
    out = {k: np.zeros(n) for k in ("x1", "x2", "u")}
    for k in range(n):
        c1, c2 = enc.counts(plant.state.x1, plant.state.x2)
        s = Sample(k, k * period, c1 / enc.counts_per_m1, c2 / enc.counts_per_m2, 0)
        if k == 0:
            ctrl.reset(s)
        u = ctrl.step(k * period, s).u
        u = max(-cfg.safety.force_limit, min(cfg.safety.force_limit, u))
        plant.step(act.force(round(u / newtons_per_count) * newtons_per_count), period)
        out["x1"][k], out["x2"][k], out["u"][k] = s.x1, s.x2, u
    return out


@pytest.mark.parametrize("name", ["paper", "w1"])
def test_lockstep_run_is_the_plain_fixed_step_loop(name: str) -> None:
    cfg = load_config(name).with_overrides(loop={"duration": 1.5})
    period = cfg.loop.period
    drv = open_driver("sim://", settings=cfg.driver, plant=cfg.plant, period=period)
    info = drv.open()
    ctrl = controller_for(cfg)
    res = build(cfg, driver=drv, controller=ctrl, telemetry=None).run(apply_knobs=False)
    assert res.exit_code == 0 and len(res.data) == 1500
    ref = plain_loop(cfg, 1500, info.newtons_per_count)
    tk = res.ticks
    assert np.array_equal(tk["seq"], np.arange(1500)) and np.allclose(tk["t"], np.arange(1500) *
                                                                       period)
    assert np.max(np.abs(tk["x2"])) > 5e-3  # the carts moved
    for key in ("x1", "x2", "u"):
        np.testing.assert_allclose(tk[key], ref[key], rtol=0, atol=1e-9, err_msg=key)


def test_records_carry_base_fields_then_controller_signals() -> None:
    tel = FakeTelemetry()
    ctrl = FakeController()
    cfg = config(0.05)
    res = build(cfg, driver=FakeDriver(), controller=ctrl, telemetry=tel).run()
    assert res.fields == TICK_BASE_FIELDS + ctrl.fields
    assert len(tel.records) == len(res.data) == 50 and ctrl.resets == 1
    rec = tel.records[10]
    assert all(isinstance(v, float) for v in rec[1:]) and isinstance(rec[0], int)
    assert rec[:2] == (10, 10 * cfg.loop.period)
    np.testing.assert_array_equal(np.array(tel.records, dtype=float), res.data)
    assert tel.kinds()[0] == "start" and tel.kinds()[-1] == "stop" and tel.closed
    # push_us of tick k travels with tick k+1; tick 0 has none yet
    assert np.isnan(res.ticks["push_us"][0]) and np.all(res.ticks["push_us"][1:] >= 0)
    assert set(res.timing()) == set(TIMING_FIELDS)
    assert all(np.isfinite(v["p99"]) for v in res.timing().values())


def test_lockstep_driver_gets_no_command_before_the_first_tick() -> None:
    drv = FakeDriver()
    cfg = config(0.01)
    build(cfg, driver=drv, controller=FakeController(), telemetry=None).run()
    assert drv.writes[0] == (1, 1.0)  # a lockstep write would advance the virtual plant


def test_real_driver_gets_zero_before_the_first_tick() -> None:
    from ecp210.rig.clock import RealTimeClock

    drv = FakeDriver(lockstep=False)
    cfg = config(0.01, loop={"max_missed": 1000})  # a VM stall must not end it as an overrun
    res = build(cfg, driver=drv, controller=FakeController(), telemetry=None,
                clock=RealTimeClock(cfg.loop.period)).run(apply_knobs=False)
    first_tick_read = drv.reads - len(res.data)  # reads before the ticks check the link
    assert drv.writes[0] == (first_tick_read, 0.0)
    assert drv.writes[1][1] == 1.0 and drv.writes[-2:] == [(drv.reads, 0.0), (drv.reads, "close")]


def test_exception_in_the_controller_writes_zero_closes_and_propagates() -> None:
    drv, tel = FakeDriver(), FakeTelemetry()
    cfg = config(0.1)
    with pytest.raises(ZeroDivisionError):
        build(cfg, driver=drv, controller=FakeController(raise_at=20), telemetry=tel).run()
    assert drv.writes[-2:] == [(21, 0.0), (21, "close")] and drv.closed and tel.closed
    assert "error" in tel.kinds()


@pytest.mark.parametrize(("signum", "code", "status"), [
    (signal.SIGINT, 130, "sigint"), (signal.SIGTERM, 143, "sigterm"),
    (signal.SIGHUP, 129, "sighup"), (signal.SIGQUIT, 131, "sigquit")])
def test_signal_stops_the_run_with_zero_written(signum: int, code: int, status: str) -> None:
    before = signal.getsignal(signum)
    drv, tel = FakeDriver(signal_at=30, signum=signum), FakeTelemetry()
    cfg = config(1.0)
    res = build(cfg, driver=drv, controller=FakeController(), telemetry=tel).run()
    assert res.exit_code == code and res.status == status
    assert len(res.data) == 31  # the tick that was running finishes, no other starts
    assert drv.writes[-2:] == [(31, 0.0), (31, "close")] and tel.closed
    assert signal.getsignal(signum) is before  # handlers restored


def test_a_run_without_telemetry_or_signals_works_off_the_main_thread() -> None:
    import threading

    out = {}
    cfg = config(0.05)

    def target() -> None:
        out["res"] = build(cfg, driver=FakeDriver(), controller=FakeController(),
                           telemetry=None).run()

    th = threading.Thread(target=target)
    th.start()
    th.join()
    assert out["res"].exit_code == 0 and len(out["res"].data) == 50


def test_clock_period_must_match_the_config() -> None:
    drv, tel = FakeDriver(), FakeTelemetry()
    with pytest.raises(ValueError, match="period"):
        build(config(0.05), driver=drv, controller=FakeController(), telemetry=tel,
              clock=LockstepClock(2e-3)).run()
    assert drv.closed and tel.closed


def test_rt_knobs_are_reported_and_restored() -> None:
    import gc
    import os
    import sys

    from ecp210.rig.rt import apply_rt

    before = (os.sched_getscheduler(0), gc.isenabled(), sys.getswitchinterval())
    lp = config().loop.replace(priority=10, mlock=False, switch_interval=1e-3, gc="disable")
    st = apply_rt(lp)
    names = {k.name for k in st.knobs}
    assert {"SCHED_FIFO", "timer slack", "switch interval", "gc"} <= names
    assert not gc.isenabled() and sys.getswitchinterval() == pytest.approx(1e-3)
    if next(k for k in st.knobs if k.name == "SCHED_FIFO").applied:
        assert os.sched_getscheduler(0) == os.SCHED_FIFO
    st.restore()
    st.restore()  # safe twice
    assert (os.sched_getscheduler(0), gc.isenabled(), sys.getswitchinterval()) == before


def test_require_rt_fails_when_a_knob_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    from ecp210.rig.rt import RealTimeError, apply_rt

    def refuse(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    lp = config().loop.replace(mlock=False, gc="keep")
    st = apply_rt(lp)  # not required: reported, not fatal
    # the same refusal reaches any thread an earlier test left in this process (a library's
    # worker pool): those are reported as "helper threads", nothing else is missing
    missing = [k.name for k in st.missing]
    assert missing[0] == "SCHED_FIFO" and set(missing) <= {"SCHED_FIFO", "helper threads"}
    assert "NOT applied" in st.summary()
    st.restore()
    with pytest.raises(RealTimeError, match="SCHED_FIFO"):
        apply_rt(lp.replace(require_rt=True))
    # through the loop: a fault, 0 N, exit 1
    cfg = config(0.05, loop={"require_rt": True, "mlock": False})
    from ecp210.rig.clock import RealTimeClock

    drv = FakeDriver(lockstep=False)
    res = build(cfg, driver=drv, controller=FakeController(), telemetry=None,
                clock=RealTimeClock(cfg.loop.period)).run()
    assert res.exit_code == 1 and "real time required" in res.message
    assert len(res.data) == 0 and drv.writes[-2:] == [(0, 0.0), (0, "close")]


def test_live_status_draws_progress_from_counters() -> None:
    import io

    from ecp210.rig.lab.progress import LiveStatus

    buf = io.StringIO()
    cfg = config(0.3)

    class SlowDriver(FakeDriver):
        def write(self, force: float) -> None:
            import time

            time.sleep(2e-4)
            super().write(force)

    res = build(cfg, driver=SlowDriver(), controller=FakeController(),
                telemetry=None).run(live=LiveStatus(buf, interval=0.01, tty=True))
    text = buf.getvalue()
    assert res.exit_code == 0 and "\rstart: fake://" in text
    assert "100%" in text and "x2 err" in text and "real time" in text and text.endswith("\n")


def test_a_run_longer_than_the_kept_window_keeps_its_end_in_bounded_memory() -> None:
    """Issue 12, case 2: the executive keeps the last ``[loop] keep`` s, not the whole run."""
    cfg = config(3.0, loop={"keep": 1.0})
    res = build(cfg, driver=FakeDriver(), controller=FakeController(), telemetry=None).run()
    assert res.exit_code == 0 and res.n_ticks == 3000 and len(res.data) == 1000
    assert np.array_equal(res.ticks["seq"], np.arange(2000, 3000)) and res.window
    summary = res.summary()
    assert res.duration == pytest.approx(3.0) and any("3000 ticks in" in ln for ln in summary)
    assert "last 1000 ticks kept in memory" in summary[1]


@pytest.mark.parametrize("duration", [2.5, 2.001, 1.999])
def test_a_wrapped_window_is_returned_in_tick_order(duration: float) -> None:
    """The ring is rotated in place at the end (no second copy of the window, issue 23)."""
    cfg = config(duration, loop={"keep": 1.0})
    res = build(cfg, driver=FakeDriver(), controller=FakeController(), telemetry=None).run()
    n = round(duration * 1000)
    assert res.exit_code == 0 and res.n_ticks == n and len(res.data) == 1000
    assert np.array_equal(res.ticks["seq"], np.arange(n - 1000, n))
    assert np.array_equal(res.ticks["t"], np.arange(n - 1000, n) * 1e-3)


def test_a_day_long_run_starts_and_stops_cleanly(tmp_path) -> None:
    """``--duration 1e5`` (28 h) allocated the whole run's records up front (ENOMEM)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "ecp210", "run", "--config", "paper",
                             "--duration", "1e5", "--out", str(tmp_path / "long.mcap")],
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    assert proc.stderr.readline().startswith("start: ")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "stopped by SIGINT" in err.strip().splitlines()[-1]
