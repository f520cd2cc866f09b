"""Benchmark of the simulated plant: simulated seconds per wall second and accuracy.

    python tools/bench_sim.py [--quick] [--no-write]

Scalar plant with the Moreau–Jean substep reference (10 µs) and the exact event-driven path,
on two 1 kHz inputs: the force sequence of a closed loop with the paper's controller
(chattering sliding mode, replayed open loop so every integrator sees the same input), and a
piecewise constant stick-slip/contact sequence. Accuracy of the exact path = max |Δx| against
the 10 µs reference over the same input. Batched plant: N = 1000 scenarios with their own
parameters, 10 s. Timings are the best of a few repeats (shared 2-core machine). Writes the
``## sim`` section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import platform
import re
import time
from pathlib import Path

import numpy as np

from ecp210.control.controllers import make_controller
from ecp210.control.sample import Sample
from ecp210.rig.config import load_config
from ecp210.sim.batch import BatchPlant
from ecp210.sim.params import PlantSettings
from ecp210.sim.plant import Plant

DT = 1e-3
DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"


def closed_loop_forces(seconds: float) -> list[float]:
    """Forces of the paper's controller (Table 1, §6 gains) closed around the exact plant."""
    cfg = load_config("paper")
    ctl = make_controller(cfg.controller, cfg.model, cfg.observer, cfg.hinf, DT)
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
    replay(p, us[:50])  # warm the mode caches
    return len(us) * DT / min(replay(p, us)[1] for _ in range(repeats))


def batch_scenarios(n: int, integrator: str) -> BatchPlant:
    """Robustness-sweep-like scenarios: k in [105, 375] N/m, masses and friction ±30 %, w1 sine."""
    rng = np.random.default_rng(0)
    return BatchPlant.from_arrays(
        PlantSettings(integrator=integrator), k=rng.uniform(105.0, 375.0, n),
        m1=rng.uniform(0.7, 1.3, n), m2=rng.uniform(0.42, 0.78, n),
        fc1=rng.uniform(0.07, 0.13, n), fc2=rng.uniform(0.07, 0.13, n),
        sigma01=rng.uniform(7.0, 13.0, n), sigma02=rng.uniform(12.0, 22.0, n),
        w1_kind=np.array(["sine"] * n), w1_amplitude=rng.uniform(0.0, 0.03, n))


def batch_ratio(n: int, integrator: str, us: list[float]) -> tuple[float, float]:
    """(simulated s per wall s, wall s) of n scenarios driven by scaled copies of ``us``."""
    bp = batch_scenarios(n, integrator)
    scale = np.random.default_rng(1).uniform(0.8, 1.2, n)
    t0 = time.perf_counter()
    for u in us:
        bp.step(u * scale, DT)
    wall = time.perf_counter() - t0
    return len(us) * DT / wall, wall


def write_section(text: str) -> None:
    """Replace (or append) the ``## sim`` section of docs/benchmarks.md."""
    doc = DOC.read_text() if DOC.exists() else "# Benchmarks\n"
    section = "## sim\n\n" + text.strip() + "\n"
    pat = re.compile(r"^## sim\n.*?(?=^## |\Z)", re.S | re.M)
    doc = pat.sub(lambda _: section + "\n", doc) if pat.search(doc) else (
        doc.rstrip() + "\n\n" + section)
    DOC.parent.mkdir(parents=True, exist_ok=True)
    DOC.write_text(doc.rstrip() + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (smoke test)")
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/benchmarks.md")
    a = ap.parse_args()
    secs = 1.0 if a.quick else 10.0
    reps = 1 if a.quick else 3
    exact = PlantSettings()
    ref = PlantSettings(integrator="substep", substep=1e-5)
    rows = []
    for name, us in (("closed loop (paper controller)", closed_loop_forces(secs)),
                     ("stick-slip steps", stick_slip_forces(secs))):
        xe, _ = replay(exact, us)
        xr, _ = replay(ref, us)
        err = float(np.abs(xe - xr).max())
        r_sub = best_ratio(ref, us[: round(2.0 / DT)], reps)
        r_ex = best_ratio(exact, us, reps)
        rows.append(f"| {name} | {r_sub:.1f}x | {r_ex:.0f}x | {err:.1e} m |")
        print(rows[-1], flush=True)
    n = 1000
    us = closed_loop_forces(secs)
    r_b, wall_b = batch_ratio(n, "exact", us)
    print(f"batch exact N={n}: {r_b:.3f} sim s per wall s, {wall_b:.1f} s wall", flush=True)
    r_bs, _ = batch_ratio(n, "substep", us[:20])
    print(f"batch substep N={n}: {r_bs:.4f} sim s per wall s", flush=True)
    verdict_b = "meets" if wall_b * 10.0 / secs <= 30.0 else "MISSES"
    text = f"""
Command: `python tools/bench_sim.py` (one run, {platform.python_implementation()}
{platform.python_version()}, shared 2-core VM; best of {reps} repeats; {secs:g} s inputs at 1 kHz).

Scalar plant, simulated seconds per wall second (plant steps only) and accuracy of the exact
path against the 10 µs Moreau–Jean reference on the same input (max |Δx1|, |Δx2|):

| input | substep 10 µs | exact | exact vs 10 µs reference |
|---|---|---|---|
{chr(10).join(rows)}

Target: scalar >= 100x real time within 1e-6 m of the reference.

Batched, N = {n} scenarios (own k, masses, friction, w1 sine), closed-loop force sequence
scaled per scenario: exact path {r_b:.2f} simulated s per wall s, i.e. {wall_b * 10.0 / secs:.1f} s
for 1000 scenarios x 10 s (target <= 30 s: {verdict_b}); substep path (10 µs) {r_bs:.4f}
simulated s per wall s, i.e. {10.0 / r_bs:.0f} s for the same sweep. Chunks with an event (a
cart stopping, sticking, reversing, hitting the spring) go to the scalar event-driven stepper,
one scenario at a time: a chattering closed loop has them in most periods, which is where the
exact path loses its speed.
"""
    print(text)
    if not a.no_write:
        write_section(text)


if __name__ == "__main__":
    main()
