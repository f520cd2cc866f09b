"""Benchmark of the simulated plant: simulated seconds per wall second and accuracy.

    python tools/bench_sim.py [--quick] [--no-write]

Scalar plant with the Moreau–Jean substep reference (10 µs) and the exact event-driven path,
on three 1 kHz inputs: the force sequences of closed loops with the paper's controller (nominal,
and with the perturbation (48) of configs/w1.toml; chattering sliding mode, replayed open loop
so every integrator sees the same input), and a piecewise constant stick-slip/contact sequence.
Accuracy of the exact path = max |Δx| against the 10 µs reference over the same input.
Real-time cost: the worst emulated millisecond (ten 0.1 ms plant steps, as the ``sim://``
real-time firmware steps) over 3 s of the closed loop, and the first step that moves the carts.
Timings are the best of a few
repeats (shared 2-core machine). Writes the ``## sim`` section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from benchdoc import write_section  # tools/ is on the path of a script in it

from ecp210.rig.config import load_config
from ecp210.rig.session import controller_for
from ecp210.sample import Sample
from ecp210.sim.plant import Plant
from ecp210.sim.settings import PlantSettings

DT = 1e-3


def closed_loop_forces(seconds: float, name: str = "paper") -> list[float]:
    """Forces of the paper's controller (§6 gains) closed around the exact plant of config
    ``name``."""
    cfg = load_config(name)
    ctl = controller_for(cfg)
    plant = Plant(cfg.plant)
    s = plant.state
    ctl.reset(Sample(0, 0.0, s.x1, s.x2, 0))
    us = []
    for i in range(round(seconds / DT)):
        u = ctl.step(i * DT, Sample(i, i * DT, s.x1, s.x2, 0)).u
        plant.step(u, DT)
        us.append(u)
    return us


def stick_slip_forces(seconds: float) -> list[float]:
    """Piecewise constant (200 ms) levels below and above Fc1, through the gap into the spring."""
    levels = [0.0, 0.6, 0.08, -0.9, 0.0, 1.5, -0.05, 0.3, -1.2, 0.09]
    return [levels[(i // 200) % len(levels)] for i in range(round(seconds / DT))]


def replay(p: PlantSettings, us: list[float]) -> tuple[np.ndarray, float]:
    """Positions after every period and the wall time of the plant steps alone."""
    plant = Plant(p)
    s = plant.state
    out = np.empty((len(us), 2))
    t0 = time.perf_counter()
    for i, u in enumerate(us):
        plant.step(u, DT)
        out[i] = s.x1, s.x2
    return out, time.perf_counter() - t0


def best_ratio(p: PlantSettings, us: list[float], repeats: int) -> float:
    """Simulated seconds per wall second, best of ``repeats``."""
    return len(us) * DT / min(replay(p, us)[1] for _ in range(repeats))


def realtime_cost(p: PlantSettings, us: list[float], repeats: int) -> tuple[float, float, float]:
    """(worst, mean) wall ms of one emulated millisecond in 0.1 ms plant steps (best of
    ``repeats`` for the worst), and the ms of the first step that moves the carts."""
    worst, mean, first = [], [], []
    for _ in range(repeats):
        plant = Plant(p)
        plant.step(0.0, 1e-4)  # the driver's step at open, at rest
        ts = np.empty(len(us))
        for i, u in enumerate(us):
            t0 = time.perf_counter()
            for _ in range(10):
                plant.step(u, 1e-4)
            ts[i] = time.perf_counter() - t0
        worst.append(ts.max())
        mean.append(ts.mean())
        plant = Plant(p)
        plant.step(0.0, 1e-4)
        t0 = time.perf_counter()
        plant.step(0.5, 1e-4)
        first.append(time.perf_counter() - t0)
    return 1e3 * min(worst), 1e3 * min(mean), 1e3 * min(first)


def load() -> str:
    """The load averages (1, 5, 15 min) as ``uptime`` prints them."""
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (smoke test)")
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/benchmarks.md")
    a = ap.parse_args()
    secs = 1.0 if a.quick else 10.0
    reps = 1 if a.quick else 3
    load0 = load()
    rows, speed = [], []
    paper = closed_loop_forces(secs)
    for name, cfg, us in (("closed loop (paper controller)", "paper", paper),
                          ("closed loop, w1 = 0.03 sin t (w1.toml)", "w1",
                           closed_loop_forces(secs, "w1")),
                          ("stick-slip steps", "paper", stick_slip_forces(secs))):
        exact = load_config(cfg).plant
        ref = exact.replace(integrator="substep", substep=1e-5)
        xe, _ = replay(exact, us)
        xr, _ = replay(ref, us)
        err = float(np.abs(xe - xr).max())
        r_sub = best_ratio(ref, us[: round(2.0 / DT)], reps)
        r_ex = best_ratio(exact, us, reps)
        speed.append(r_ex)
        rows.append(f"| {name} | {r_sub:.1f}x | {r_ex:.0f}x | {err:.1e} m |")
        print(rows[-1], flush=True)
    rt = [realtime_cost(PlantSettings(integrator=i), paper[: round(3.0 / DT)], reps)
          for i in ("exact", "substep")]
    print("real time (worst, mean, first ms):", rt, flush=True)
    load1 = load()
    text = f"""
Command: `python tools/bench_sim.py` (one run, {platform.python_implementation()}
{platform.python_version()}, shared 2-core VM; best of {reps} repeats; {secs:g} s inputs at 1 kHz;
load average {load0} at the start, {load1} at the end — other sessions' tests were running;
runs minutes apart under such load spread by up to 2x, so read the ratios, not the digits).

Scalar plant, simulated seconds per wall second (plant steps only) and accuracy of the exact
path against the 10 µs Moreau–Jean reference on the same input (max |Δx1|, |Δx2|):

| input | substep 10 µs | exact | exact vs 10 µs reference |
|---|---|---|---|
{chr(10).join(rows)}

Target: scalar >= 100x real time within 1e-6 m of the reference. In the chattering closed loop
cart 1 reverses inside most periods; those periods are inside the backlash gap (cart 2 stuck
or coasting), where `sim/gap.py` takes them in closed form (1-DOF exact solution, analytic
stop time, the sine perturbation exactly). Periods with the spring engaged and an event
(cart 1 reversing against the spring) still go through the general Taylor/root path, which is
what the w1 row pays for: its perturbation holds cart 1 against the spring more often.

Real-time cost, one emulated millisecond as ten 0.1 ms plant steps (the `sim://` real-time
firmware), paper closed loop, 3 s: exact path worst {rt[0][0]:.2f} ms (mean {rt[0][1]:.3f} ms),
substep 10 µs worst {rt[1][0]:.2f} ms (mean {rt[1][1]:.3f} ms); the first step that moves the
carts {rt[0][2]:.3f} ms (exact; every mode's flow is computed by the first step, at rest, and
no matrix exponential runs after that — SciPy's threaded `expm` stalled 4-12 ms per call under
load, which was the 12-32 ms worst case seen before).

The plant step is one compiled kernel (`sim/exact.py` `advance`), the same the sweep's
compiled loop runs for every scenario (`tools/bench_sweep.py`, `## sweep`).
"""
    print(text)
    if not a.no_write:
        write_section("## sim\n\n" + text.strip())


if __name__ == "__main__":
    main()
