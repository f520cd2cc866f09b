"""Benchmark of the sweep on Dask (``ecp210 experiment sweep --cluster``): the same scenarios on a
LocalCluster of 1 and of 2 worker processes and in the local process pool of 2 jobs, one after
the other in one run; wall times, the 1 → 2 worker ratio, and whether every result is the local
one bit for bit. The cluster start-up is timed apart. Figures vary with the machine's load; only
the ratios mean something.

    python tools/bench_cluster.py [--scenarios 16] [--duration 2] [--block 2] [--no-write]
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import time

import numpy as np
from benchdoc import publish  # tools/ is on the path of a script in it

from ecp210.rig.lab.cluster import connect
from ecp210.rig.lab.experiment import EXPERIMENTS, VARIANTS, experiment_config
from ecp210.rig.lab.sweep import Grid, ProcessBlocks, sweep

SECTION = "## cluster"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=16, help="scenarios (k axis), default 16")
    ap.add_argument("--duration", type=float, default=2.0, help="scenario length (s)")
    ap.add_argument("--block", type=int, default=2, help="scenarios per block (default 2)")
    ap.add_argument("--backend", default="runs", choices=("runs", "kernel"))
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/benchmarks.md")
    args = ap.parse_args()
    cfg = experiment_config(EXPERIMENTS[0], VARIANTS["robust"], args.duration)
    grid = Grid.make((args.scenarios, 1, 1, 1))
    load = os.getloadavg()[0]

    def one(executor: object) -> tuple[float, np.ndarray]:
        res = sweep(cfg, grid, backend=args.backend, block=args.block, stream=io.StringIO(),
                    executor=executor)  # type: ignore[arg-type]
        return res.wall, res.values

    rows = []
    ref_wall, ref = one(ProcessBlocks(2))
    rows.append(("local process pool, 2 jobs", 0.0, ref_wall, True))
    for n in (1, 2):
        w0 = time.perf_counter()
        with connect(f"local:{n}") as ex:
            up = time.perf_counter() - w0
            wall, values = one(ex)
        rows.append((f"dask LocalCluster, {n} worker{'s' if n > 1 else ''}", up, wall,
                     bool(np.array_equal(values, ref, equal_nan=True))))
    ratio = rows[1][2] / rows[2][2]
    lines = [
        SECTION, "",
        f"`python tools/bench_cluster.py --scenarios {args.scenarios} --duration "
        f"{args.duration:g} --block {args.block} --backend {args.backend}` "
        f"({platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d %H:%M')}, load average {load:.1f} before the run; the "
        f"{args.scenarios} × {args.duration:g} s scenarios of the robust controller in blocks "
        f"of {args.block}):", "",
        "| executor | start-up (s) | sweep wall (s) | equals the local run bit for bit |",
        "|---|---:|---:|---|",
        *(f"| {name} | {up:.1f} | {wall:.1f} | {'yes' if same else 'NO'} |"
          for name, up, wall, same in rows),
        "",
        f"1 → 2 Dask workers: {ratio:.2f}× faster (wall of 1 worker / wall of 2). A block is "
        "the unit of work (one task), so the speed-up is capped by the cores and by the "
        "number of blocks; a remote cluster adds the shipping of each block's configuration "
        "(a few kB) and its metrics back.",
    ]
    text = "\n".join(lines)
    publish(text, write=not args.no_write)
    return 0 if all(r[3] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
