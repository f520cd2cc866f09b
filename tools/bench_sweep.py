"""Benchmark of the robustness sweep (``ecp210 experiment sweep``): the compiled loop against
the per-run path, side by side in one run.

The same scenarios (the default grid's, or a sample of it) run two ways, one after the other:
``kernel`` (the compiled loop of ``rig/lab/kernel.py``, parallel over scenarios on ``--jobs``
threads, warm cache) and ``runs`` (one lockstep ``run_sil`` per scenario in ``--jobs``
processes, the reference). Prints scenarios/s and ticks/s of both, the ratio, and whether the
metrics agree; then the full grid on the kernel alone (``--full``): in this process, and as
the whole ``ecp210 experiment sweep --config C`` process (start-up, the kernels' cache load,
the sweep, its heat maps and files; the median of ``--repeat``) against refsim
(``tools/refsim.py``, one 10 s run, timed before and after in the same run: issue 26's goal is
the whole process ≤ 2.5× refsim). Figures vary with the machine's load; the ratio is what
means something.

    python tools/bench_sweep.py [--scenarios 40] [--duration 10] [--full] [--repeat 3]
                                [--no-write]
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from benchdoc import child_env, publish  # tools/ is on the path of a script in it
from refsim import wall_times

from ecp210.rig.lab.experiment import EXPERIMENTS, VARIANTS, experiment_config
from ecp210.rig.lab.kernel import evaluate
from ecp210.rig.lab.sweep import DEFAULT_N, Grid, sweep

SECTION = "## sweep"
ROOT = Path(__file__).resolve().parent.parent
GOAL = 2.5
"""Issue 26: the whole 1000-scenario sweep process within this many refsim 10 s runs."""


def whole_process(controller: str, duration: float, jobs: int, repeat: int) -> list[float]:
    """Wall times (s) of ``ecp210 experiment sweep --config CONTROLLER --duration D --jobs J``
    as child processes (the default grid, heat maps and files written to a temporary
    folder)."""
    env = child_env(ROOT)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeat):
            cmd = [sys.executable, "-m", "ecp210", "experiment", "sweep", "--config",
                   controller, "--duration", f"{duration:g}", "--jobs", str(jobs), "--out",
                   str(Path(tmp) / str(i)), "-q"]
            w0 = time.perf_counter()
            subprocess.run(cmd, check=True, env=env, cwd=ROOT, stdout=subprocess.DEVNULL)
            out.append(time.perf_counter() - w0)
    return out


def cpu() -> float:
    """CPU seconds of this process (all its threads) and of its finished children."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=40,
                    help="scenarios of the side-by-side run (k axis), default 40")
    ap.add_argument("--duration", type=float, default=10.0, help="scenario length (s)")
    ap.add_argument("--jobs", type=int, default=2, help="threads / processes (default 2)")
    ap.add_argument("--controller", default="robust",
                    choices=sorted(v for v in VARIANTS if v != "pi"))
    ap.add_argument("--full", action="store_true",
                    help="also the default 1000-scenario grid on the kernel")
    ap.add_argument("--repeat", type=int, default=3,
                    help="whole-process sweeps of --full (the median is reported; default 3)")
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/benchmarks.md")
    args = ap.parse_args()
    cfg = experiment_config(EXPERIMENTS[0], VARIANTS[args.controller], args.duration)
    grid = Grid.make((args.scenarios, 1, 1, 1))
    ticks = round(args.duration / cfg.loop.period)
    evaluate(cfg, [cfg.plant])  # the compile (or the cache load) is not what is measured
    load = os.getloadavg()[0]
    rows, results = [], {}
    for backend in ("kernel", "runs"):
        w0, c0 = time.perf_counter(), cpu()
        res = sweep(cfg, grid, backend=backend, jobs=args.jobs,
                    block=-(-args.scenarios // args.jobs), stream=io.StringIO())
        wall = time.perf_counter() - w0
        results[backend] = res.values
        rows.append((backend, wall, cpu() - c0))
    agree = np.allclose(results["kernel"], results["runs"], rtol=1e-12, atol=1e-12,
                        equal_nan=True)
    ref = rows[1][1]
    ref_cpu = rows[1][2]
    lines = [
        SECTION, "",
        f"`python tools/bench_sweep.py --scenarios {args.scenarios} --duration "
        f"{args.duration:g} --jobs {args.jobs} --controller {args.controller}"
        f"{' --full' if args.full else ''}` ({platform.node()}, Python "
        f"{platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M')}, load average "
        f"{load:.1f} before the run, {os.cpu_count()} CPUs, warm kernel cache). "
        f"{args.scenarios} plants (k from 105 to 375 N/m) × {args.duration:g} s of lockstep SIL "
        f"at 1 kHz, both paths in this run; metrics equal (1e-12): {'yes' if agree else 'NO'}.",
        "",
        "| path | wall (s) | CPU (s) | scenarios/s | ticks/s | speed-up vs runs (wall, CPU) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    names = {"kernel": f"kernel: compiled loop, {args.jobs} threads",
             "runs": f"runs: one run_sil per scenario, {args.jobs} processes (reference)"}
    for backend, wall, used in rows:
        lines.append(f"| {names[backend]} | {wall:.2f} | {used:.2f} | "
                     f"{args.scenarios / wall:.1f} | {args.scenarios * ticks / wall:,.0f} | "
                     f"{ref / wall:.1f}×, {ref_cpu / used:.1f}× |")
    if args.full:
        full = Grid.make(DEFAULT_N)
        w0, c0 = time.perf_counter(), cpu()
        sweep(cfg, full, backend="kernel", jobs=args.jobs, stream=io.StringIO())
        wall, used = time.perf_counter() - w0, cpu() - c0
        per_tick = used / (full.size * ticks) * 1e6
        lines += ["", f"Default grid, {full.size} scenarios × {args.duration:g} s on the kernel "
                      f"({args.jobs} threads): {wall:.1f} s wall ({used:.1f} s CPU, "
                      f"{per_tick:.2f} CPU-µs a scenario-tick; load average "
                      f"{os.getloadavg()[0]:.1f} after), {full.size / wall:.0f} "
                      f"scenarios/s, {full.size * ticks / wall:,.0f} ticks/s."]
        ref = wall_times()
        whole = whole_process(args.controller, args.duration, args.jobs, args.repeat)
        ref += wall_times()
        r, w = statistics.median(ref), statistics.median(whole)
        lines += ["", f"The whole process, `ecp210 experiment sweep --config {args.controller} "
                      f"--duration {args.duration:g} --jobs {args.jobs}` (the same grid, its "
                      f"heat maps and files), median of {args.repeat}: "
                      f"{w:.2f} s ({', '.join(f'{x:.2f}' for x in whole)}) = {w / r:.1f}× "
                      f"refsim ({r:.3f} s, the median of {len(ref)} before and after); the "
                      f"sweep itself {wall / r:.1f}×, the rest (start-up, imports, figures) "
                      f"{(w - wall) / r:.1f}×. Goal ≤ {GOAL:g}×: "
                      f"{'met' if w / r <= GOAL else 'not met'}."]
    text = "\n".join(lines)
    publish(text, write=not args.no_write)
    return 0 if agree else 1


if __name__ == "__main__":
    raise SystemExit(main())
