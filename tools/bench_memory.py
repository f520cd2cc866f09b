"""Resident memory of long runs (issue 12): does ``ecp210 run`` stay in bounded memory?

    python tools/bench_memory.py [--lockstep 60 3600] [--realtime 60 600] [--no-write]

Each run is ``ecp210 run --config paper --duration D --out FILE`` (the MCAP log on; real time on
``sim://?lockstep=0`` with patient limits) in a child process whose VmRSS is sampled every
0.2 s from ``/proc``. For each clock the short run is the reference of the long one in the same
invocation: bounded memory means the long run's peak is about the short one's, not
``duration`` times it. Writes the ``## memory`` section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchdoc import publish  # tools/ is on the path of a script in it

from ecp210.rig.config import dump_config, load_config


def rss_kb(pid: int) -> int:
    """VmRSS of ``pid`` (kB), 0 once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def measure(clock: str, duration: float, tmp: Path) -> dict[str, float]:
    """One run; its RSS after the set-up, at half time and the peak (MB), its wall time."""
    cfg = tmp / "patient.toml"
    cfg.write_text(dump_config(load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 100_000},
        safety={"stale_ticks": 100_000})))
    url = "sim://" if clock == "lockstep" else "sim://?lockstep=0"
    out = tmp / f"{clock}-{duration:g}.mcap"
    w0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "ecp210", "run", "--config", str(cfg),
                             "--driver", url, f"--{clock}", "--duration", str(duration),
                             "--out", str(out), "--force"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    proc.stderr.readline()  # the start line: set-up done
    samples: list[tuple[float, int]] = []
    while proc.poll() is None:
        samples.append((time.perf_counter() - w0, rss_kb(proc.pid)))
        time.sleep(0.2)
    wall = time.perf_counter() - w0
    _, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"{clock} {duration:g} s: exit {proc.returncode}: {err.strip()}")
    values = [kb for _, kb in samples if kb]
    half = [kb for t, kb in samples if kb and t >= wall / 2]
    return {"start": values[0] / 1024, "half": (half[0] if half else values[-1]) / 1024,
            "peak": max(values) / 1024, "wall": wall, "log": out.stat().st_size / 1e6}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lockstep", type=float, nargs=2, default=(60.0, 3600.0), metavar="S")
    ap.add_argument("--realtime", type=float, nargs=2, default=(60.0, 600.0), metavar="S")
    ap.add_argument("--no-write", action="store_true", help="do not edit docs/benchmarks.md")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for clock in ("lockstep", "realtime"):
            short, long_ = getattr(args, clock)
            ref, big = measure(clock, short, Path(d)), measure(clock, long_, Path(d))
            for dur, m in ((short, ref), (long_, big)):
                rows.append(f"| {clock} | {dur:g} s | {m['wall']:.0f} s | {m['log']:.0f} MB | "
                            f"{m['start']:.0f} | {m['half']:.0f} | {m['peak']:.0f} | "
                            f"{m['peak'] / ref['peak']:.2f} |")
            print("\n".join(rows[-2:]), flush=True)
    cmd = " ".join(["python tools/bench_memory.py", *sys.argv[1:]])
    text = "\n".join([
        "## memory", "",
        f"`{cmd}`: resident size (VmRSS, MB) of `ecp210 run` with the MCAP log, sampled every "
        "0.2 s after the start line; the ratio is the peak against the short run of the same "
        "clock in this invocation. The executive keeps only the last `[loop] keep` = 300 s of "
        "records for the summary; the telemetry ring and the MCAP chunk are bounded.", "",
        "| clock | run | wall | log | RSS at start | at half time | peak | peak / short run |",
        "|---|---|---|---|---|---|---|---|", *rows])
    publish(text, write=not args.no_write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
