"""Benchmark of the loop executive (issue 4): real-time lateness against the OS floor, compute
share of the period, lockstep speed.

    python tools/bench_loop.py [--duration 30] [--lockstep-duration 10]

1. OS floor, measured first in the same run: ``cyclictest`` (rt-tests) if installed, else a bare
   ``clock_nanosleep(TIMER_ABSTIME)`` loop at the same period, SCHED_FIFO priority and timer
   slack as the loop (from Python, through ctypes: the floor as a Python thread sees it).
2. ``sim://`` at 1 kHz in real time for ``--duration`` s, MCAP log on, the paper's controller.
   The SIL watchdog and the overrun limit are relaxed (``[driver] watchdog = 0.5``,
   ``[loop] max_missed = 100000``) so that a slow plant step is counted, not a fault.
3. The paper experiment (10 s) in lockstep with the MCAP log: × real time, tick loop alone and
   end to end (telemetry start, drain and close included).

Prints the ratios next to their goals: p99 lateness loop / floor <= 1.5, compute p99 <= 5 % of
the period, lockstep >= 50× real time.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ecp210.control.controllers import make_controller
from ecp210.drivers import open_driver
from ecp210.rig.clock import LockstepClock, RealTimeClock
from ecp210.rig.cmd_run import _telemetry
from ecp210.rig.config import Config, load_config
from ecp210.rig.loop import RunResult, run
from ecp210.rig.rt import apply_rt


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def floor_python(cfg: Config, seconds: float) -> tuple[str, np.ndarray]:
    """Lateness (µs) of a bare absolute clock_nanosleep loop with the loop's real-time knobs."""
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    nanosleep = libc.clock_nanosleep
    clock_monotonic, timer_abstime = 1, 1
    period = round(cfg.loop.period * 1e9)
    n = int(seconds / cfg.loop.period)
    late = np.empty(n)
    ts = _Timespec()
    rt = apply_rt(cfg.loop)
    try:
        now = time.monotonic_ns
        t0 = now() + period
        for k in range(n):
            d = t0 + k * period
            ts.tv_sec, ts.tv_nsec = divmod(d, 1_000_000_000)
            nanosleep(clock_monotonic, timer_abstime, ctypes.byref(ts), None)
            late[k] = (now() - d) * 1e-3
    finally:
        rt.restore()
    return "bare clock_nanosleep loop (Python, ctypes)", late


def floor_cyclictest(cfg: Config, seconds: float) -> tuple[str, np.ndarray] | None:
    """Lateness histogram of cyclictest expanded to samples (µs), if rt-tests is installed."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    period_us = round(cfg.loop.period * 1e6)
    loops = int(seconds / cfg.loop.period)
    out = subprocess.run([exe, "-q", "-m", "-p", str(cfg.loop.priority), "-i", str(period_us),
                          "-l", str(loops), "-h", "20000", "--clock=0"],
                         capture_output=True, text=True, check=False).stdout
    samples = []
    for line in out.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)", line)
        if m:
            samples += [float(m.group(1))] * int(m.group(2))
    return (f"cyclictest -p {cfg.loop.priority} -i {period_us}", np.array(samples)) \
        if samples else None


def sil_run(cfg: Config, lockstep: bool, log: Path) -> tuple[RunResult, float]:
    """One sim:// run with the MCAP log; returns the result and the end-to-end wall time."""
    cfg = cfg.with_overrides(log={"out": str(log)})
    lp = cfg.loop
    w0 = time.perf_counter()
    ctrl = make_controller(cfg.controller, cfg.model, cfg.observer, cfg.hinf, lp.period)
    drv = open_driver("sim://", settings=cfg.driver, plant=cfg.plant, period=lp.period,
                      lockstep=lockstep)
    info = drv.open()
    tel = _telemetry(cfg, ctrl, {"driver_url": "sim://", "rig_info": info.to_dict(),
                                 "controller": ctrl.name, "clock": "bench"})
    clock = LockstepClock(lp.period) if lockstep else RealTimeClock(
        lp.period, spin=lp.spin, hold=lp.hold, overrun=lp.overrun)
    res = run(cfg, drv, ctrl, tel, clock, handle_signals=False)
    return res, time.perf_counter() - w0


def p99(x: np.ndarray) -> float:
    return float(np.percentile(x, 99)) if len(x) else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="real-time run length (s)")
    ap.add_argument("--lockstep-duration", type=float, default=10.0,
                    help="lockstep run length (s of tick time)")
    args = ap.parse_args()
    cfg = load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"duration": args.duration, "max_missed": 100000})
    period_us = cfg.loop.period * 1e6
    print(f"machine: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, "
          f"python {sys.version.split()[0]}")

    floor = floor_cyclictest(cfg, args.duration) or floor_python(cfg, args.duration)
    name, late_floor = floor
    with tempfile.TemporaryDirectory() as tmp:
        rt_res, _ = sil_run(cfg, False, Path(tmp) / "rt.mcap")
        ls_cfg = cfg.with_overrides(loop={"duration": args.lockstep_duration})
        ls_res, ls_wall = sil_run(ls_cfg, True, Path(tmp) / "ls.mcap")

    tm = rt_res.timing()
    late_loop = rt_res.ticks["late_us"]
    ratio = p99(late_loop) / max(p99(late_floor), 1e-3)
    compute = tm["compute_us"]["p99"] / period_us
    print(f"\nOS floor ({name}), {args.duration:g} s at {1e6 / period_us:g} Hz: lateness p50 "
          f"{np.median(late_floor):.1f} µs, p99 {p99(late_floor):.1f} µs, p99.9 "
          f"{np.percentile(late_floor, 99.9):.1f} µs, max {late_floor.max():.1f} µs")
    print(f"loop, sim:// real time with MCAP, {len(rt_res.data)} ticks: {rt_res.message}")
    print("  " + "; ".join(rt_res.rt))
    for line in rt_res.summary()[2:]:
        print("  " + line)
    print(f"p99 lateness loop / floor: {p99(late_loop):.1f} / {p99(late_floor):.1f} µs = "
          f"{ratio:.2f} (goal <= 1.5)")
    print(f"compute p99 / period: {tm['compute_us']['p99']:.1f} / {period_us:g} µs = "
          f"{100 * compute:.1f} % (goal <= 5 %)")
    busy = np.sum([rt_res.ticks[f] for f in ("read_us", "compute_us", "write_us")], axis=0)
    print(f"read+compute+write p99 / period: {p99(busy):.1f} µs = {100 * p99(busy) / period_us:.1f}"
          f" %; overruns {rt_res.overruns}, missed ticks {rt_res.missed}")
    print(f"\nlockstep paper experiment, {args.lockstep_duration:g} s with MCAP: tick loop "
          f"{ls_res.speed:.1f}× real time, end to end {ls_res.duration / ls_wall:.1f}× "
          f"(goal >= 50×); per tick p50: read {ls_res.timing()['read_us']['p50']:.1f}, compute "
          f"{ls_res.timing()['compute_us']['p50']:.1f}, write (plant) "
          f"{ls_res.timing()['write_us']['p50']:.1f}, push "
          f"{ls_res.timing()['push_us']['p50']:.1f} µs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
