"""Run a command while every CPU now and then stalls, as a busy shared VM does.

On each CPU a process at SCHED_FIFO 99 (above the loop's 80) spins for ``--ms`` milliseconds
at jittered intervals of about ``--every`` seconds, so even a real-time thread loses its CPU
for that long. The real-time tests must pass under it: a test that is not about overruns or
stale samples must not be ended by one, and one that is must still tell a right clock from a
wrong one::

    python tools/stall.py --ms 50 --every 0.8 -- python -m pytest -q

Needs the right to SCHED_FIFO (root or CAP_SYS_NICE); exits with the command's exit code.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import random
import subprocess
import sys
import time


def _stall(cpu: int, ms: float, every: float) -> None:
    """Spin ``ms`` on ``cpu`` at about every ``every`` s, at SCHED_FIFO 99, until killed."""
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))
    rng = random.Random(cpu)
    while True:
        time.sleep(every * rng.uniform(0.5, 1.5))
        end = time.monotonic_ns() + round(ms * 1e6)
        while time.monotonic_ns() < end:
            pass


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ms", type=float, default=50.0, help="length of a stall (ms)")
    ap.add_argument("--every", type=float, default=0.8, help="mean interval per CPU (s)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND ARGS...")
    args = ap.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        ap.error("give the command to run after --")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except PermissionError:
        ap.error("SCHED_FIFO is not permitted here (root or CAP_SYS_NICE needed)")
    stallers = [mp.Process(target=_stall, args=(cpu, args.ms, args.every), daemon=True)
                for cpu in sorted(os.sched_getaffinity(0))]
    for p in stallers:
        p.start()
    try:
        return subprocess.call(command)
    finally:
        for p in stallers:
            p.kill()


if __name__ == "__main__":
    sys.exit(main())
