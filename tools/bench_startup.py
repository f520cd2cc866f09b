"""Benchmark of a run's start-up (issue 26 item 2): whole processes against refsim.

    python tools/bench_startup.py [--repeat 5] [--baseline DIR [--label NAME]] [--no-write]

Whole processes, as a lab starts them, each timed from fork to exit (wall, and CPU = user +
system of the child): ``tools/refsim.py`` (the reference, a plain-Python 10 s paper run at
10 µs substeps), numba's own start-up (:data:`NUMBA_FLOOR`), ``ecp210 --version``, and
``ecp210 run --config paper --duration D --out FILE --force --json`` (lockstep: the README's
first command) for D = 10 s and 100 s. The start-up part of a run is read off the two:
``t(10) − (t(100) − t(10)) / 9`` (what a 10 s run costs beyond its 10,000 ticks). The tick
loop's speed (× real time, MCAP log on) is the run's own figure (``speed`` of its ``--json``
summary, :attr:`ecp210.rig.loop.RunResult.speed`). Warm caches: one untimed run of each first
(Python's bytecode written, ``PYTHONDONTWRITEBYTECODE`` unset for the children; the kernels'
cache compiled by ``python -m ecp210.rig.lab.warm`` when it is not there). The cases run in
turn, ``--repeat`` rounds, so that the machine's load falls on all of them alike; figures are
medians, and ratios to refsim's median of the same run. Last, one 10 s run under ``python -X
importtime``: its import time by top-level package (self times summed; the profiler inflates
them).

``--baseline DIR`` measures a second checkout (e.g. ``git archive`` of an earlier commit) in the
same rounds: the before/after of a change, side by side (``--label``: its name in the tables).
Writes the ``## startup`` section of
docs/benchmarks.md. Goals: a 10 s run ≤ 1× refsim (wall); the tick loop ≥ 200× real time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from benchdoc import child_env, publish  # tools/ is on the path of a script in it

ROOT = Path(__file__).resolve().parent.parent
SECTION = "## startup"
TOP = 8
"""Packages listed in the import-time table."""
NUMBA_FLOOR = (
    "import os\nimport numba\nfrom numba.core.registry import cpu_target\n"
    "cpu_target.target_context.refresh()\nos._exit(0)"
)
"""What any process that loads numba's cached kernels does first, and no more: numba imported
and its target context built (its registries, numba's BLAS check importing ``scipy.linalg``),
no kernel, no teardown. A floor for a run whose kernels numba loads."""
_IMPORT = re.compile(r"import time:\s+(\d+) \|\s+\d+ \| +([\w.]+)")


@dataclass
class Case:
    """One whole-process command and its timings (s), and the tick loop's speeds (× real
    time) of the runs that report one."""

    name: str
    argv: list[str]
    root: Path
    wall: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    jit: str | None = None
    """``ECP210_JIT`` of the child (none: what the command chooses)."""

    def once(self, cwd: Path) -> tuple[float, float, str]:
        """Run the command once; (wall, CPU, stdout) of the child."""
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        w0 = time.perf_counter()
        out = subprocess.run(
            self.argv,
            cwd=cwd,
            env={**child_env(self.root), **({"ECP210_JIT": self.jit} if self.jit else {})},
            capture_output=True,
            text=True,
            check=False,
        )
        wall = time.perf_counter() - w0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if out.returncode:
            raise SystemExit(f"{self.name}: exit {out.returncode}\n{out.stderr}")
        return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), out.stdout

    def time(self, cwd: Path) -> None:
        wall, cpu, stdout = self.once(cwd)
        self.wall.append(wall)
        self.cpu.append(cpu)
        if "--json" in self.argv:
            self.speed.append(float(json.loads(stdout)["speed"]))

    @property
    def w(self) -> float:
        return statistics.median(self.wall)

    @property
    def c(self) -> float:
        return statistics.median(self.cpu)


def run_argv(scratch: Path, duration: int) -> list[str]:
    """``ecp210 run`` of the paper experiment for ``duration`` s, MCAP log in ``scratch``."""
    return [
        "-m",
        "ecp210",
        "run",
        "--config",
        "paper",
        "--force",
        "--json",
        "--out",
        str(scratch / f"r{duration}.mcap"),
        "--duration",
        str(duration),
    ]


def cases(root: Path, label: str, scratch: Path) -> list[Case]:
    """``ecp210 --version``, the 10 s and 100 s lockstep paper runs of checkout ``root``, and a
    2 s one as ``ecp210 run`` chooses (uncompiled: ``rig/cli/run.py`` ``SHORT_RUN``) and
    compiled."""
    py = sys.executable
    tag = f" ({label})" if label else ""
    return [
        Case(f"ecp210 --version{tag}", [py, "-m", "ecp210", "--version"], root),
        Case(f"run 10 s{tag}", [py, *run_argv(scratch, 10)], root),
        Case(f"run 100 s{tag}", [py, *run_argv(scratch, 100)], root),
        Case(f"run 2 s{tag}", [py, *run_argv(scratch, 2)], root),
        Case(f"run 2 s, ECP210_JIT=compile{tag}", [py, *run_argv(scratch, 2)], root,
             jit="compile"),
    ]


def warm(root: Path) -> None:
    """Fill the kernels' cache of checkout ``root`` (no-op when it is complete)."""
    env = {**child_env(root), "ECP210_JIT": "compile"}
    subprocess.run(
        [sys.executable, "-m", "ecp210.rig.lab.warm"], env=env, check=True, capture_output=True
    )


def startup(c10: Case, c100: Case, cpu: bool) -> float:
    """The part of the 10 s run that is not its ticks (see the module docstring)."""
    t10, t100 = (c10.c, c100.c) if cpu else (c10.w, c100.w)
    return t10 - (t100 - t10) / 9


def import_times(root: Path, scratch: Path) -> Counter[str]:
    """Self import time (s) by top-level package of one 10 s run of checkout ``root``."""
    out = subprocess.run(
        [sys.executable, "-X", "importtime", *run_argv(scratch, 10)],
        cwd=scratch,
        env=child_env(root),
        capture_output=True,
        text=True,
        check=True,
    )
    by: Counter[str] = Counter()
    for m in _IMPORT.finditer(out.stderr):
        by[m.group(2).split(".")[0]] += int(m.group(1)) * 1e-6
    return by


def import_rows(imports: dict[str, Counter[str]], ref: float) -> list[str]:
    """The import-time table: the largest packages of the first checkout, every checkout a
    column (ms, and / refsim)."""
    labels = list(imports)
    head = " | ".join(f"{label or 'this checkout'} (ms) | / refsim" for label in labels)
    rows = [f"| package | {head} |", "|---" * (1 + 2 * len(labels)) + "|"]
    first = imports[labels[0]]
    for name, _ in first.most_common(TOP):
        cells = " | ".join(
            f"{1e3 * imports[lb][name]:.0f} | {imports[lb][name] / ref:.2f}" for lb in labels
        )
        rows.append(f"| {name} | {cells} |")
    totals = " | ".join(
        f"{1e3 * sum(imports[lb].values()):.0f} | {sum(imports[lb].values()) / ref:.2f}"
        for lb in labels
    )
    rows.append(f"| all imports | {totals} |")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="rounds (medians of these)")
    ap.add_argument(
        "--baseline",
        type=Path,
        metavar="DIR",
        help="a second checkout measured in the same rounds (before/after)",
    )
    ap.add_argument(
        "--label", default="baseline", help="the baseline's name in the tables (e.g. its commit)"
    )
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/benchmarks.md")
    args = ap.parse_args()
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp)
        ref = Case("refsim 10 s", [sys.executable, str(ROOT / "tools" / "refsim.py")], ROOT)
        groups = [("", ROOT)] + ([(args.label, args.baseline.resolve())] if args.baseline else [])
        runs = {label: cases(root, label, scratch) for label, root in groups}
        floor = Case("numba's start-up alone", [sys.executable, "-c", NUMBA_FLOOR], ROOT)
        every = [ref, floor] + [c for cs in runs.values() for c in cs]
        for _, root in groups:
            warm(root)
        for c in every:  # untimed: bytecode and the kernels' cache on disk, files in the OS cache
            c.once(scratch)
        for k in range(args.repeat):
            for c in every:
                c.time(scratch)
            print(
                f"round {k + 1}/{args.repeat}: "
                + ", ".join(f"{c.name} {c.wall[-1]:.2f}" for c in every),
                flush=True,
            )
        imports = {label: import_times(root, scratch) for label, root in groups}
    load1 = os.getloadavg()
    rows = [
        "| process | wall (s) | wall / refsim | CPU (s) | CPU / refsim | tick loop (× real time) |",
        "|---|---|---|---|---|---|",
    ]
    for c in every:
        speed = f"{statistics.median(c.speed):.1f}" if c.speed else ""
        rows.append(
            f"| {c.name} | {c.w:.3f} | {c.w / ref.w:.2f} | {c.c:.3f} | "
            f"{c.c / ref.c:.2f} | {speed} |"
        )
    for label, cs in runs.items():
        tag = f" ({label})" if label else ""
        sw, sc = startup(cs[1], cs[2], False), startup(cs[1], cs[2], True)
        rows.append(
            f"| start-up of a run{tag}: 10 s run − (100 s − 10 s) / 9 | {sw:.3f} | "
            f"{sw / ref.w:.2f} | {sc:.3f} | {sc / ref.c:.2f} | |"
        )
    goal = runs[""][1]
    loop = statistics.median(goal.speed)
    verdict = "met" if goal.w <= ref.w else "not met"
    cmd = shlex.join(["python", *sys.argv])
    text = f"""{SECTION}

`{cmd}` ({time.strftime("%Y-%m-%d")}; {os.cpu_count()} CPUs, CPython
{platform.python_version()}; load {load0[0]:.2f} at the start, {load1[0]:.2f} at the end).
Whole processes, warm caches (bytecode, the kernels' cache), medians of {args.repeat} rounds;
refsim = `tools/refsim.py` (plain Python, the paper's plant at 10 µs substeps for 10 s) in the
same rounds. `run D s` = `ecp210 run --config paper --duration D --out FILE --force --json`
(lockstep, MCAP log); its tick loop's speed is the run's own (`speed` of the summary). A run
of at most 5 s runs its kernels uncompiled (`ecp210 run`'s choice, docs/usage.md); `run 2 s,
ECP210_JIT=compile` is the same run compiled.
`numba's start-up alone` = numba imported and its target context built, then `os._exit`
(no kernel): what a process pays before numba loads its first cached kernel,
{floor.w / ref.w:.2f}× refsim (wall), the floor of a run as long as numba loads its kernels.
Goals: the 10 s run ≤ 1× refsim (wall): {goal.w / ref.w:.2f}×, {verdict}; the tick loop
≥ 200× real time with MCAP: {loop:.0f}×, {"met" if loop >= 200 else "not met"}.

{chr(10).join(rows)}

Import time of one 10 s run (`python -X importtime`, self times summed by top-level package,
the {TOP} largest; ratios to refsim's wall median):

{chr(10).join(import_rows(imports, ref.w))}
"""
    publish(text, write=not args.no_write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
