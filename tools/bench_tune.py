"""Benchmark of ``ecp210 tune``: the whole search, as a process, against one refsim 10 s run
(``tools/refsim.py``) measured in the same run.

Runs ``ecp210 tune --budget B`` over the grid (default the sweep's 1000 plants × 10 s, start
``robust``, racing on) in a child process, with refsim timed before and after it (the median of
those runs is the reference); then ``--no-race`` on the same grid for ``--plain`` evaluations
(the cost of a candidate without racing, extrapolated to the budget). Prints the wall times,
the ratio to refsim, the scenario runs racing did and whether the best passes every scenario
(settled, inside the band, no fault: it was run on all of them), and writes the section to
docs/benchmarks.md. Figures vary with the machine's load; the ratio is what means something.

    python tools/bench_tune.py [--budget 1500] [--n 10 5 4 5] [--duration 10] [--plain 12]
                               [--race-first 16] [--no-write]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchdoc import child_env, publish  # tools/ is on the path of a script in it
from refsim import wall_times

from ecp210.rig.lab.tune import load_state

SECTION = "## tune"
ROOT = Path(__file__).resolve().parent.parent


def tune(argv: list[str], out: Path) -> float:
    """Wall time (s) of ``ecp210 tune ARGV --out OUT`` as a child process."""
    env = child_env(ROOT)
    cmd = [sys.executable, "-m", "ecp210", "tune", *argv, "--out", str(out)]
    w0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - w0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=1500, help="tune --budget (default 1500)")
    ap.add_argument(
        "--n",
        type=int,
        nargs=4,
        default=[10, 5, 4, 5],
        help="grid points (k, fc, w1, m2; default 10 5 4 5 = 1000 plants)",
    )
    ap.add_argument("--duration", type=float, default=10.0, help="scenario length (s)")
    ap.add_argument(
        "--plain",
        type=int,
        default=12,
        help="evaluations of the --no-race run (0: skip it; default 12)",
    )
    ap.add_argument(
        "--race-first", type=int, default=16, help="tune --race-first (default 16, tune's)"
    )
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/benchmarks.md")
    args = ap.parse_args()
    grid = ["--n", *map(str, args.n), "--duration", f"{args.duration:g}"]
    search = [*grid, "--budget", str(args.budget), "--race-first", str(args.race_first)]
    load = os.getloadavg()[0]
    ref = wall_times()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "raced.toml"
        wall = tune(search, out)
        state = load_state(str(out) + ".ckpt")
        plain = (
            tune([*grid, "--budget", str(args.plain), "--no-race"], Path(tmp) / "plain.toml")
            if args.plain
            else 0.0
        )
    ref += wall_times()
    r = statistics.median(ref)
    size = state.setup.grid.size
    best = state.best.score
    passes = best["failed"] == 0 and best["scenarios"] == size
    cmd = f"python tools/bench_tune.py --budget {args.budget} --n {' '.join(map(str, args.n))} "
    cmd += f"--duration {args.duration:g} --plain {args.plain} --race-first {args.race_first}"
    goal = 700.0
    lines = [
        SECTION,
        "",
        f"`{cmd}` ({platform.node()}, Python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d %H:%M')}, load average {load:.1f} before the run, "
        f"{os.cpu_count()} CPUs, warm kernel cache). One refsim 10 s run (`tools/refsim.py`, "
        f"median of {len(ref)} before and after): {r:.3f} s.",
        "",
        "| what | wall (s) | × refsim 10 s |",
        "|---|---:|---:|",
        f"| `ecp210 tune --budget {args.budget}` over {size} plants × {args.duration:g} s, "
        f"racing ({state.evals} evaluations, {state.generation} generations, best f = "
        f"{best['f']:.4g}) | {wall:.1f} | {wall / r:.0f}× |",
    ]
    if args.plain:
        per = plain / args.plain
        lines.append(
            f"| `--no-race`, {args.plain} evaluations (every candidate on every "
            f"scenario) | {plain:.1f} | {plain / r:.0f}× |"
        )
        lines.append(
            f"| `--no-race` extrapolated to {args.budget} evaluations | "
            f"{per * args.budget:.0f} | {per * args.budget / r:.0f}× |"
        )
    lines += [
        "",
        f"Racing ran {state.runs} scenario runs, {state.runs / (state.evals * size):.3f} of "
        f"every candidate on every scenario. The best (f = {best['f']:.4g}, worst settle "
        f"{best['worst_settle']:.4g} s, start f = {state.start_score['f']:.4g}) was run on all "
        f"{best['scenarios']} scenarios: {best['failed']} failed "
        f"({'passes every scenario' if passes else 'does NOT pass every scenario'}). "
        f"Goal: ≤ {goal:g}× refsim and passing every scenario: "
        f"{'met' if wall / r <= goal and passes else 'not met'}.",
    ]
    text = "\n".join(lines)
    publish(text, write=not args.no_write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
