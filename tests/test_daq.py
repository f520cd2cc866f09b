"""``quanser://`` and ``nidaqmx://`` against the fake SDKs of ``tests/fakes`` (the SIL plant
behind a fake board): URL scales, the board's watchdog, 0 N on every way out, the closed
loop, and the one-line exit 2 when the SDK is missing.

Behaviour only, never absolute timing; watchdogs are 0.5-1 s except where they are the subject
(0.1 s against a 0.6 s stall).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from ecp210.drivers import open_driver
from ecp210.drivers.base import DriverBase, Status
from ecp210.drivers.daq import VOLTS_PER_CODE
from ecp210.errors import (
    DriverConfigError,
    DriverError,
    DriverInitializationError,
    MissingSdkError,
)
from ecp210.rig.config import dump_config, load_config
from ecp210.rig.session import controller_for
from ecp210.sim.settings import EncoderSettings, PlantSettings

pytestmark = pytest.mark.realtime

FAKES = Path(__file__).resolve().parent / "fakes"
SDK_MODULES = ("quanser", "nidaqmx", "daq_bench")
OPTS = "watchdog=1"
"""Tests that are not about the watchdog: 1 s, so no VM stall trips it."""

BOARDS = {
    "quanser": ("quanser://0", "q8_usb:0", None),
    "nidaqmx": ("nidaqmx://Dev1", "Dev1", "port0/line0"),
}
"""scheme -> (URL, the bench's name in the fake, the amplifier-enable line it is wired to)."""


def _forget_fakes() -> None:
    for name in list(sys.modules):
        if name.split(".")[0] in SDK_MODULES:
            del sys.modules[name]


@pytest.fixture
def fake_sdk(monkeypatch: pytest.MonkeyPatch) -> Iterator[ModuleType]:
    """The fake SDKs first on ``sys.path``; yields ``daq_bench`` (fresh benches each test)."""
    monkeypatch.syspath_prepend(str(FAKES))
    _forget_fakes()
    import daq_bench

    yield daq_bench
    _forget_fakes()


def fake_env() -> dict[str, str]:
    """The environment of a subprocess that imports the fake SDKs."""
    path = [str(FAKES), *filter(None, [os.environ.get("PYTHONPATH")])]
    return {**os.environ, "PYTHONPATH": os.pathsep.join(path)}


def url_of(scheme: str, opts: str = OPTS) -> str:
    return f"{BOARDS[scheme][0]}?{opts}"


def bench_of(fake_sdk: ModuleType, scheme: str, **kwargs: object) -> object:
    """A fresh bench behind the scheme's board (ECP scales unless ``plant`` says otherwise)."""
    _, name, line = BOARDS[scheme]
    return fake_sdk.install(name, fake_sdk.Bench(enable_line=line, **kwargs))


def paper_law(d: DriverBase) -> Callable[[float, object], float]:
    # the paper's law exactly (geometry "plan"): these tests are about the wire; with the
    # state's geometry a stall that changes the transient can send cart 1 round the gap,
    # which the paper's gains overshoot (docs/report.md, "Regulation from anywhere")
    cfg = load_config("paper").with_overrides(controller={"geometry": "plan"})
    ctl = controller_for(cfg)
    ctl.reset(d.read())
    lim = cfg.safety.force_limit
    return lambda t, s: max(-lim, min(lim, ctl.step(t, s).u))


# -- without the SDK -------------------------------------------------------------------------


@pytest.mark.parametrize(("url", "module", "hint"), [
    ("quanser://0", "quanser", "Quanser SDK"),
    ("nidaqmx://Dev1", "nidaqmx", "pip install 'ecp210[nidaqmx]'"),
])
def test_without_the_sdk_the_scheme_says_what_to_install(
        monkeypatch: pytest.MonkeyPatch, url: str, module: str, hint: str) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # import raises ImportError
    with pytest.raises(MissingSdkError) as exc:
        open_driver(url)
    msg = str(exc.value)
    assert url in msg and module in msg and hint in msg and "\n" not in msg


@pytest.mark.parametrize(("url", "module"), [("quanser://0", "quanser.hardware"),
                                              ("nidaqmx://Dev1/", "nidaqmx")])
def test_ecp210_run_without_the_sdk_exits_2_with_one_line(url: str, module: str) -> None:
    if importlib.util.find_spec(module.split(".")[0]) is not None:
        pytest.skip(f"{module} is installed here")
    run = subprocess.run([sys.executable, "-m", "ecp210", "run", "--driver", url,
                          "--duration", "0.1"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and repr(module) in lines[0] and "install" in lines[0], lines


# -- URLs ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("url", "fragment"), [
    ("quanser://", "board identifier"),
    ("quanser://0?v_max=12", "v_max"),
    ("quanser://0?n_per_v=-1", "n_per_v"),
    ("nidaqmx://Dev1?counts_per_m2=inf", "counts_per_m2"),
    ("quanser://0?enc1=1", "must differ"),
    ("quanser://0?enc2=-1", "enc2"),
    ("quanser://0?counts_per_m1=lots", "counts_per_m1"),
    ("quanser://0?speed=3", "'speed'"),
    ("nidaqmx://Dev1?ctr2=ctr0", "must differ"),
    ("nidaqmx://Dev1?enable=port0/line 1", "enable"),
    ("nidaqmx://", "device"),
    ("nidaqmx://Dev1?lockstep=1", "'lockstep'"),
])
def test_bad_daq_urls_are_one_line_errors(fake_sdk: ModuleType, url: str, fragment: str) -> None:
    with pytest.raises(DriverConfigError) as exc:  # a configuration error: exit 2
        open_driver(url)
    msg = str(exc.value)
    assert fragment in msg and "\n" not in msg, msg


@pytest.mark.parametrize("url", ["quanser://9", "quanser://0?board=q9_nope", "nidaqmx://Dev9",
                                 "nidaqmx://Dev1?ao=ao7"])
def test_absent_board_or_channel_fails_open_naming_it(fake_sdk: ModuleType, url: str) -> None:
    d = open_driver(url)
    with pytest.raises(DriverInitializationError) as exc:
        d.open()
    msg = str(exc.value)
    assert url in msg and "\n" not in msg, msg


def test_lockstep_is_refused(fake_sdk: ModuleType) -> None:
    for scheme in BOARDS:
        with pytest.raises(DriverInitializationError, match="lockstep"):
            open_driver(url_of(scheme), lockstep=True)


# -- scales ----------------------------------------------------------------------------------


@pytest.mark.parametrize("scheme", BOARDS)
def test_url_scales_convert_counts_and_newtons(fake_sdk: ModuleType, scheme: str) -> None:
    """A bench with 100,000 counts/m and 4 N/V read through a URL claiming 50,000 counts/m
    reads positions twice as large; 2 N with n_per_v = 8 reaches the amplifier as 0.25 V,
    i.e. 1 N on this bench."""
    plant = PlantSettings(x1_0=0.005, x2_0=0.005).replace(
        encoder=EncoderSettings(counts_per_m1=100_000.0, counts_per_m2=100_000.0))
    bench = bench_of(fake_sdk, scheme, plant=plant, n_per_v=4.0)
    url = url_of(scheme, f"{OPTS}&counts_per_m1=50000&counts_per_m2=100000&n_per_v=8&v_max=5")
    with open_driver(url) as d:
        assert d.info.force_limit == pytest.approx(40.0)  # 8 N/V x 5 V
        # counters are zeroed at open: positions are relative to where the carts were
        s0 = d.read()
        assert (s0.x1, s0.x2) == (0.0, 0.0)
        bench.plant.state.x1 += 0.002
        bench.plant.state.x2 += 0.003
        s = d.read()
        assert s.x1 == pytest.approx(0.004, abs=1 / 50_000)
        assert s.x2 == pytest.approx(0.003, abs=1 / 100_000)
        d.write(2.0)
        assert bench.volts == pytest.approx(0.25, abs=VOLTS_PER_CODE)
        assert bench.force() == pytest.approx(1.0, abs=4.0 * VOLTS_PER_CODE)
        d.write(1e6)  # clipped at v_max
        assert bench.volts == pytest.approx(5.0, abs=VOLTS_PER_CODE)
        assert d.stats.clipped == 1 and d.read().status & Status.SATURATED


# -- the board's watchdog and 0 N on every way out -------------------------------------------


@pytest.mark.parametrize("scheme", BOARDS)
def test_host_stall_trips_the_boards_watchdog_to_zero_newtons_until_rearmed(
        fake_sdk: ModuleType, scheme: str, host_loop: Callable[..., list]) -> None:
    bench = bench_of(fake_sdk, scheme)
    # a patient watchdog: no VM stall of this host loop may trip it before the planned stall
    with open_driver(url_of(scheme, "watchdog=0.5")) as d:
        host_loop(d, 0.05, lambda t, s: 1.0)
        assert bench.force() == pytest.approx(1.0, abs=0.01)
        time.sleep(1.6)  # the host stalls: no write for 3 watchdog periods
        assert bench.force() == 0.0  # the board itself, before the host notices
        s = d.read()  # the first read after a watchdog period without a write asks the board
        assert s.status & Status.WATCHDOG and not s.status & Status.ENABLED
        d.write(1.0)
        assert bench.force() == 0.0 and d.read().status & Status.WATCHDOG  # latched
        d.rearm()
        d.write(1.0)
        assert d.read().status & Status.ENABLED
        assert bench.force() == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("scheme", BOARDS)
def test_every_way_out_leaves_zero_newtons(fake_sdk: ModuleType, scheme: str) -> None:
    bench = bench_of(fake_sdk, scheme)
    with pytest.raises(RuntimeError, match="controller blew up"), \
            open_driver(url_of(scheme)) as d:
        d.write(1.5)
        assert bench.force() > 1.0
        raise RuntimeError("controller blew up")
    assert bench.force() == 0.0 and bench.volts == 0.0
    d.close()  # twice is fine
    with open_driver(url_of(scheme)) as d:
        d.write(1.5)
        with pytest.raises(Exception, match="not finite"):
            d.write(float("nan"))
        assert bench.force() == 0.0


@pytest.mark.parametrize("scheme", BOARDS)
def test_unplugged_board_is_a_driver_error_naming_the_url(fake_sdk: ModuleType,
                                                         scheme: str) -> None:
    bench = bench_of(fake_sdk, scheme)
    url = url_of(scheme)
    d = open_driver(url)
    d.open()
    d.write(0.5)
    bench.unplugged = True
    with pytest.raises(DriverError) as exc:
        d.read()
    assert url in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(DriverError, match="could not command 0 N"):
        d.close()
    d.close()  # released anyway


# -- closed loop -----------------------------------------------------------------------------


def _settle(samples: list, x2d: float) -> tuple[float, float]:
    """Final |x2 - x2d| and max |x2 - x2d| over the last 0.5 s of samples (by board time)."""
    t = np.array([s.t for s in samples])
    err = np.abs(np.array([s.x2 for s in samples]) - x2d)
    return float(err[-1]), float(np.max(err[t >= t[-1] - 0.5]))


@pytest.mark.slow  # 6 s a board on the wall clock; the board path is also in the stall test below
@pytest.mark.parametrize("scheme", BOARDS)
def test_paper_controller_settles_through_the_board_like_sim(
        fake_sdk: ModuleType, scheme: str, host_loop: Callable[..., list]) -> None:
    """The same real-time host loop and law as the serial and CAN tests, through the board and
    through ``sim://?lockstep=0`` (the reference), with the same bound: the last 0.5 s within
    5 mm of x2d = 2 cm. Measured on a quiet VM: all three hold 0.27-0.31 mm (the paper's
    stiction band); a VM stall skips ticks, which changes the transient and so where cart 2
    sticks (DESIGN.md #6/#7), hence the patient bound (a 2 mm one failed once in ~30 runs
    while other test suites loaded the VM)."""
    x2d = load_config("paper").controller.x2d
    for url in (url_of(scheme), "sim://?lockstep=0&watchdog=1"):
        if url.startswith(scheme):
            bench_of(fake_sdk, scheme)
        with open_driver(url) as d:
            samples = host_loop(d, 3.0, paper_law(d))
            assert all(s.status & Status.ENABLED for s in samples[10:]), url
            assert not any(s.status & Status.WATCHDOG for s in samples), url
        final, tail = _settle(samples, x2d)
        assert final < 0.25 * x2d and tail < 0.25 * x2d, (url, final, tail)


@pytest.mark.slow
@pytest.mark.parametrize("scheme", BOARDS)
def test_ecp210_run_through_the_fake_board_reaches_the_setpoint(
        tmp_path: Path, scheme: str) -> None:
    """The whole CLI in a subprocess with the fake SDK on PYTHONPATH (the default bench):
    exit 0, the log reaches x2d within 5 mm and names the board."""
    from ecp210.rig.telemetry.reader import read_log

    cfg = tmp_path / "patient.toml"
    cfg.write_text(dump_config(load_config("paper").with_overrides(
        loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    out = tmp_path / "run.mcap"
    env = fake_env()
    run = subprocess.run([sys.executable, "-m", "ecp210", "run", "--driver",
                          url_of(scheme), "--config", str(cfg), "--duration", "4",
                          "--out", str(out)], capture_output=True, text=True, timeout=90,
                         env=env)
    assert run.returncode == 0, run.stderr
    log = read_log(out)
    x2 = log.ticks["x2"]
    assert abs(x2[-1] - 0.02) < 5e-3
    assert log.meta["rig_info"]["name"].startswith(scheme)


@pytest.mark.slow
@pytest.mark.parametrize("scheme", BOARDS)
def test_rig_check_passes_through_the_fake_board(scheme: str) -> None:
    """``ecp210 rig check`` (directions, scales against the model, the watchdog tripping when
    commands stop, the latch, the re-arm) passes on a board with the SIL plant behind it."""
    env = fake_env()
    run = subprocess.run([sys.executable, "-m", "ecp210", "rig", "check", "--driver",
                          url_of(scheme, "watchdog=0.5")], capture_output=True, text=True,
                         timeout=120, env=env)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "watchdog trips when commands stop  PASS" in run.stdout


# -- the fakes' hardware-timed tasks (what a hardware clock will rely on) ---------------------


def test_fake_hardware_timed_reads_follow_the_board_clock(fake_sdk: ModuleType) -> None:
    """Quanser ``task_read_encoder`` and NI hardware-timed single-point ``read`` block until
    the next clock tick: n reads take at least (n - 1) periods, whatever the host's speed."""
    import nidaqmx
    from nidaqmx.constants import AcquisitionType, AngleUnits
    from quanser.hardware import HIL, Clock

    period, n = 2e-3, 50
    card = HIL("q8_usb", "0")
    task = card.task_create_encoder_reader(100, np.array([0, 1], dtype=np.uint32), 2)
    buf = np.zeros(2, dtype=np.int32)
    card.task_start(task, Clock.HARDWARE_CLOCK_0, 1 / period, HIL.INFINITE)
    t0 = time.monotonic()
    assert all(card.task_read_encoder(task, 1, buf) == 1 for _ in range(n))
    assert time.monotonic() - t0 >= (n - 1) * period
    card.close()

    with nidaqmx.Task() as ni:
        ni.ci_channels.add_ci_ang_encoder_chan("Dev1/ctr0", units=AngleUnits.TICKS)
        ni.timing.cfg_samp_clk_timing(1 / period,
                                      sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
        ni.start()
        t0 = time.monotonic()
        done = 0
        for _ in range(n):
            try:
                ni.read()
                done += 1
            except nidaqmx.DaqError as exc:  # a VM stall made this read late: reported
                assert exc.error_code == -209800
        assert time.monotonic() - t0 >= (done - 1) * period
