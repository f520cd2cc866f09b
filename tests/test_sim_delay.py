"""``[plant] delay``: the actuation (transport) delay of the SIL plant, in whole plant steps."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ecp210.drivers import open_driver
from ecp210.drivers.box.firmware import Firmware
from ecp210.errors import ConfigError
from ecp210.rig.lab.experiment import EXPERIMENTS, VARIANTS, experiment_config, run_sil
from ecp210.sim.settings import PlantSettings


def push(delay: float, ticks: int = 60, force: float = 2.0) -> np.ndarray:
    """``(x1, v1, x2, v2)`` of the plant after each of ``ticks`` lockstep periods with
    ``force`` N written from tick 0 on (sim://, 1 ms)."""
    out = []
    with open_driver("sim://", plant=PlantSettings(delay=delay)) as d:
        for _ in range(ticks):
            d.read()
            d.write(force)
            st = d.firmware.plant.state
            out.append((st.x1, st.v1, st.x2, st.v2))
    return np.array(out)


def test_a_force_step_reaches_the_plant_exactly_d_ticks_later() -> None:
    """With 7 ms the carts rest (no kinetic energy, x = 0) through the 7 periods after the
    step, then move exactly as without a delay, 7 periods late."""
    now, late = push(0.0), push(0.007)
    assert np.abs(now[0]).max() > 0.0  # the undelayed force moves cart 1 in its first period
    assert not late[:7].any()
    assert late[7, 0] > 0.0
    np.testing.assert_array_equal(late[7:], now[:-7])
    assert np.array_equal(push(0.0074), late) and np.array_equal(push(0.0066), late)


def test_the_real_time_quantum_delays_by_its_own_steps() -> None:
    """Real time (sim://?lockstep=0) steps the plant by 0.1 ms: 0.5 ms is 5 of its steps."""
    fw = Firmware(PlantSettings(delay=5e-4), quantum=1e-4)
    fw.hello(0.0, 1.0)
    fw.command(0.0, 0, round(2.0 / fw.newtons_per_count), True)
    fw.advance(4.5e-4)
    assert fw.plant.state.x1 == 0.0 and fw.plant.state.v1 == 0.0
    fw.advance(6.5e-4)
    assert fw.plant.state.v1 > 0.0
    assert fw.delay.steps == 5


def test_a_delay_degrades_the_robust_loop() -> None:
    """10 ms of actuation delay against none, robust on the nominal step: the sliding law
    acts on stale forces and chatters (RMS force several times larger), cart 2 rests farther
    from x2d."""
    cfg = experiment_config(EXPERIMENTS[0], VARIANTS["robust"], 5.0)
    ok = run_sil(cfg).metrics()
    bad = run_sil(cfg.with_overrides(plant={"delay": 0.01})).metrics()
    assert ok.faults == bad.faults == 0
    assert bad.u_rms > 2.0 * ok.u_rms
    assert bad.chattering > 1.2 * ok.chattering
    assert bad.steady_error > ok.steady_error


def test_a_delay_out_of_range_is_refused_in_one_line(tmp_path: Path) -> None:
    for bad in (-0.001, 0.2):
        with pytest.raises(ConfigError, match=r"delay = .*\[0, 0\.05\] \(s\)") as err:
            PlantSettings(delay=bad)
        assert "\n" not in str(err.value)
    f = tmp_path / "slow.toml"
    f.write_text("[plant]\ndelay = 0.2\n")
    run = subprocess.run([sys.executable, "-m", "ecp210", "config", "show", str(f)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert "[plant] delay = 0.2" in run.stderr and len(run.stderr.strip().splitlines()) == 1
    f.write_text("[plant]\ndelay = 0.004\n")
    shown = subprocess.run([sys.executable, "-m", "ecp210", "config", "show", str(f)],
                           capture_output=True, text=True, timeout=120, check=True).stdout
    assert "delay = 0.004" in shown.split("[plant.w1]")[0]


@pytest.mark.realtime
@pytest.mark.slow
def test_a_real_time_run_feels_the_delay_too() -> None:
    """sim://?lockstep=0 with 10 ms: the delay counts the firmware's 0.1 ms plant steps; the
    robust loop pays for it as in lockstep (RMS force several times the undelayed one)."""
    import ecp210

    cfg = ecp210.load_config("robust").with_overrides(
        driver={"url": "sim://?lockstep=0", "watchdog": 0.5},
        loop={"clock": "realtime", "max_missed": 1000, "duration": 3.0},
        safety={"stale_ticks": 1000})
    ok = run_sil(cfg).metrics()  # lockstep, no delay
    late = ecp210.run(cfg.with_overrides(plant={"delay": 0.01}), out="", handle_signals=False)
    assert late.exit_code == 0, late.message
    assert late.metrics().faults == 0
    assert late.metrics().u_rms > 2.0 * ok.u_rms
