"""Benchmark of the robustness sweep back ends (``ecp210 experiment sweep``).

Runs the same scenarios three ways in one process, one after the other: ``runs`` (one lockstep
``run_sil`` per scenario, the reference), ``batch`` (one BatchPlant for all, scalar controllers)
and ``batch`` split over ``--jobs`` processes; reports wall time per simulated scenario-second and
the ratio to the reference, and checks that the metrics agree. Figures vary with the machine's
load; only the ratios mean something.

    python tools/bench_experiments.py [--scenarios 40] [--duration 2] [--no-write]
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import sys
import time

import numpy as np
from benchdoc import write_section  # tools/ is on the path of a script in it

from ecp210.rig.lab.experiment import EXPERIMENTS, VARIANTS, experiment_config
from ecp210.rig.lab.sweep import Grid, run_batch, run_single, sweep

SECTION = "## experiments"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=40, help="scenarios (k axis), default 40")
    ap.add_argument("--duration", type=float, default=2.0, help="scenario length (s)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--controller", default="robust", choices=sorted(VARIANTS))
    ap.add_argument("--no-write", action="store_true", help="do not edit docs/benchmarks.md")
    args = ap.parse_args()
    cfg = experiment_config(EXPERIMENTS[0], VARIANTS[args.controller], args.duration)
    grid = Grid.make((args.scenarios, 1, 1, 1))
    plants = grid.plants(cfg.plant)
    sim_s = args.scenarios * args.duration
    load = os.getloadavg()[0]
    rows, results = [], {}
    for name, fn in (("runs: one run_sil per scenario (reference)",
                      lambda: run_single(cfg, plants)),
                     ("batch: one BatchPlant, 1 process", lambda: run_batch(cfg, plants)),
                     (f"batch: {args.jobs} processes", lambda: sweep(
                         cfg, grid, jobs=args.jobs, block=-(-args.scenarios // args.jobs),
                         stream=io.StringIO()).values.reshape(args.scenarios, -1))):
        w0 = time.perf_counter()
        results[name] = fn()
        rows.append((name, time.perf_counter() - w0))
    ref_name, ref = rows[0]
    agree = all(np.array_equal(v, results[ref_name], equal_nan=True) for v in results.values())
    lines = [
        SECTION, "",
        f"`python tools/bench_experiments.py --scenarios {args.scenarios} --duration "
        f"{args.duration:g} --jobs {args.jobs} --controller {args.controller}` "
        f"({platform.node()}, Python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d %H:%M')}, load average {load:.1f} before the run, "
        f"{os.cpu_count()} CPUs). {args.scenarios} plants (k from 105 to 375 N/m) × "
        f"{args.duration:g} s of lockstep SIL at 1 kHz; metrics identical in all three: "
        f"{'yes' if agree else 'NO'}. The per-scenario Python of the loop (driver, controller, "
        f"safety filter: the code of a single run) is the floor of the batch; the 2-process "
        f"figure varies most from run to run on a shared VM (measured 1.3× to 2.6×, and below "
        f"1× under a load average of 2.4).", "",
        "| back end | wall (s) | wall per scenario-second (ms) | speed-up vs runs |",
        "|---|---:|---:|---:|",
    ]
    for name, wall in rows:
        lines.append(f"| {name} | {wall:.2f} | {1e3 * wall / sim_s:.1f} | {ref / wall:.2f}× |")
    lines.append("")
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section(text)
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
