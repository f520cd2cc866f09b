"""Benchmark of the test suite (issues 23 item 11, 26 item 4): how long a newcomer waits.

    python tools/bench_suite.py [--loaded 3] [--full] [--no-write]

Whole ``python -m pytest`` processes from this checkout, timed from fork to exit: the fast
subset (``-m "not slow"``) on the machine as it is, then ``--loaded`` times under load -- one
core kept busy by a spinning process and every CPU stalled for 50 ms about every 0.8 s at
SCHED_FIFO 99 (``tools/stall.py --ms 50 --every 0.8``; needs root or CAP_SYS_NICE) -- and with
``--full`` the whole suite (the README's test command). The reference is ``tools/refsim.py``
(a plain-Python 10 s paper run, :func:`refsim.wall_times`, as ``tools/bench_tune.py`` times
it): the median of three runs before the suites and three after, so the figures read as ratios
on any machine; the goals are in seconds here, as the issues give them: the fast subset ≤ 2 min
quiet and ≤ 3 min loaded (passing every time), the whole suite ≤ 8 min. Each row says how the
run ended (pytest's last line). Writes the ``## suite`` section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from benchdoc import publish  # tools/ is on the path of a script in it
from refsim import wall_times

ROOT = Path(__file__).resolve().parent.parent
TOOLS = ROOT / "tools"
PYTEST = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"]
STALL = [sys.executable, str(TOOLS / "stall.py"), "--ms", "50", "--every", "0.8", "--"]


def timed(argv: list[str]) -> tuple[float, int, str]:
    """Wall time (s), exit code and last output line (and pytest's FAILED lines) of one
    process run in the checkout."""
    t = time.perf_counter()
    run = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    lines = (run.stdout + run.stderr).strip().splitlines()
    failed = [ln.split(" - ")[0] for ln in lines if ln.startswith(("FAILED ", "ERROR "))]
    return time.perf_counter() - t, run.returncode, "; ".join(
        [lines[-1].strip("= ") if lines else "", *failed])


@contextlib.contextmanager
def busy_core() -> Iterator[None]:
    """One process spinning for the duration of the block (another user's work)."""
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield
    finally:
        hog.kill()
        hog.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--loaded", type=int, default=3, metavar="N",
                    help="runs of the fast subset under load (default 3)")
    ap.add_argument("--full", action="store_true", help="also time the whole suite")
    ap.add_argument("--no-write", action="store_true", help="print, do not write the doc")
    args = ap.parse_args(argv)

    before = wall_times()
    runs: list[tuple[str, float, float, str]] = []  # what, wall (s), goal (s), outcome

    def run(what: str, argv: list[str], goal: float) -> None:
        wall, code, last = timed(argv)
        runs.append((what, wall, goal, f"{'pass' if code == 0 else f'exit {code}'}: {last}"))
        print(f"{what}: {wall:.0f} s, {runs[-1][3]}", flush=True)

    run("fast subset, as the machine is", [*PYTEST, "-m", "not slow"], 120)
    for i in range(args.loaded):
        with busy_core():
            run(f"fast subset, loaded ({i + 1} of {args.loaded})",
                [*STALL, *PYTEST, "-m", "not slow"], 180)
    if args.full:
        run("whole suite", PYTEST, 480)
    ref = statistics.median(before + wall_times())
    rows = [f"| {what} | {wall:.0f} s | {wall / ref:.0f}× | {goal:.0f} s | {outcome} |"
            for what, wall, goal, outcome in runs]
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    text = "\n".join([
        "## suite", "",
        f"`python tools/bench_suite.py --loaded {args.loaded}{' --full' if args.full else ''}`"
        f": whole pytest processes of this checkout on {os.cpu_count()} CPUs (load average "
        f"{load} at the end); loaded = one core spinning and every CPU stalled 50 ms about "
        f"every 0.8 s (`tools/stall.py`). Reference: a `tools/refsim.py` 10 s run, {ref:.2f} s "
        "(the median of three before and three after the suites).", "",
        "| run | wall | / refsim | goal | outcome |", "|---|---|---|---|---|", *rows, ""])
    publish(text, write=not args.no_write)
    return 0 if all(outcome.startswith("pass:") for *_, outcome in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
