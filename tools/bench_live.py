"""Benchmark of live changes (docs/live.md): what the control socket costs the loop.

    python tools/bench_live.py [--duration 10] [--repeat 3] [--no-write]

1. The paper experiment (10 s) in lockstep, ``--repeat`` times each, alternately without a
   control socket (the reference), with an idle one (the tick's queue test only) and with a
   client asking ``get`` as fast as it is answered (the server thread busy beside the loop):
   × real time of the tick loop and compute p50 per tick.
2. ``ecp210 run --realtime`` (``sim://``, patient limits) for ``--duration`` s, twice: without a
   socket (the reference) and with a client changing ``controller.beta`` every 50 ms: missed
   ticks of each (gaps in the log's tick numbers), and for the changes the ticks from the
   request to the tick it applied at (the loop's latest tick, asked just before, against the
   reply's) and the reply's wall time in periods (1 ms).

The clients run in processes of their own, as ``ecp210 set`` does.
3. Building one change (``prepare_change``: validation as the config, the controller's part)
   against ``Config.with_overrides`` alone, the validation it contains (µs each, median of 200).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from benchdoc import printed_section  # tools/ is on the path of a script in it

import ecp210
from ecp210.rig.config import dump_config
from ecp210.rig.remote.change import prepare_change
from ecp210.rig.session import controller_for

CONNECT = """
import json, sys, time
import ecp210
from ecp210.errors import ControlError
while True:
    try:
        rig = ecp210.connect(sys.argv[1], timeout=60.0)
        break
    except ControlError:
        time.sleep(0.005)
"""
"""The client scripts' start: connect to the run's socket once it answers."""

POLL = CONNECT + """
try:
    while True:
        rig.request({"op": "get"})
except ControlError:
    pass  # the run ended
"""

CHANGE = CONNECT + """
out = []
try:
    while rig.request({"op": "get"})["tick"] < 500:
        time.sleep(0.01)
    beta = 0.35
    while True:
        beta = 0.4 if beta == 0.35 else 0.35
        before = rig.request({"op": "get"})["tick"]
        a = time.perf_counter()
        reply = rig.set({"controller.beta": beta})
        if reply.get("applied"):
            out.append((reply["tick"] - before, time.perf_counter() - a))
        time.sleep(0.05)
except ControlError:
    pass  # the run ended
print(json.dumps(out))
"""
"""The clients, each in a process of its own (as ``ecp210 set`` is): one in the run's process
would share its GIL with the tick."""


def client(script: str, address: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", script, address], stdout=subprocess.PIPE,
                            text=True)


def lockstep(mode: str, address: str) -> tuple[float, float]:
    """× real time and compute p50 (µs) of one 10 s paper run in lockstep."""
    proc = client(POLL, address) if mode == "busy" else None
    result = ecp210.run("paper", out="", duration=10.0,
                        control=None if mode == "none" else address)
    if proc is not None:
        proc.communicate(timeout=60)
    return result.speed, result.timing()["compute_us"]["p50"]


def realtime(tmp: Path, duration: float, address: str | None
             ) -> tuple[int, int, list[tuple[int, float]]]:
    """One real-time ``ecp210 run``; with ``address``, a client changing beta every 50 ms.
    Returns ticks logged, ticks missed and (ticks from request to application, reply wall
    time in s) per change."""
    cfg, log = tmp / "patient.toml", tmp / "rt.mcap"
    cfg.write_text(dump_config(ecp210.load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 100000},
        safety={"stale_ticks": 100000})))
    cmd = [sys.executable, "-m", "ecp210", "run", "--realtime", "--config", str(cfg),
           "--duration", str(duration), "--out", str(log), "--force"]
    run = subprocess.Popen(cmd + (["--control", address] if address else []),
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    changes = []
    if address is not None:
        stdout, _ = client(CHANGE, address).communicate(timeout=duration + 120)
        changes = [tuple(c) for c in json.loads(stdout)]
    run.wait(timeout=duration + 120)
    seq = ecp210.read_log(log).ticks["seq"].astype(np.int64)
    return len(seq), int(np.sum(np.diff(seq) - 1)), changes  # type: ignore[return-value]


def prepare_cost() -> tuple[float, float]:
    cfg = ecp210.load_config("paper")
    ctrl = controller_for(cfg)
    change = {"controller.beta": 0.5, "reference.x2d": 0.01}
    over = {"controller": {"beta": 0.5, "x2d": 0.01}}

    def median(f: Any) -> float:
        times = []
        for _ in range(200):
            a = time.perf_counter()
            f()
            times.append(time.perf_counter() - a)
        return float(np.median(times)) * 1e6

    return (median(lambda: prepare_change(cfg, ctrl, change, 1)),
            median(lambda: cfg.with_overrides(**over)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="real-time run length (s)")
    ap.add_argument("--repeat", type=int, default=3, help="lockstep runs per mode")
    ap.add_argument("--no-write", action="store_true", help="do not update docs/benchmarks.md")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp, printed_section("live", not args.no_write):
        address = str(Path(tmp) / "bench.sock")
        print(f"machine: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
        print(f"\nlockstep paper experiment, 10 s of ticks, {args.repeat} runs each:")
        res: dict[str, list[tuple[float, float]]] = {"none": [], "idle": [], "busy": []}
        for _ in range(args.repeat):
            for mode in res:
                res[mode].append(lockstep(mode, address))
        for mode, label in (("none", "no socket     "), ("idle", "socket, idle  "),
                            ("busy", "socket, polled")):
            speeds = ", ".join(f"{s:.1f}" for s, _ in res[mode])
            comp = np.median([c for _, c in res[mode]])
            print(f"  {label}: {speeds} × real time; compute p50 {comp:.1f} µs")
        for mode in ("idle", "busy"):
            ratio = ", ".join(f"{s / r:.2f}" for (s, _), (r, _) in
                              zip(res[mode], res["none"], strict=True))
            print(f"  {mode} / no socket, tick loop: {ratio}")

        print(f"\nreal time, sim://, {args.duration:g} s each:")
        n_ref, missed_ref, _ = realtime(Path(tmp), args.duration, None)
        n_live, missed_live, changes = realtime(Path(tmp), args.duration, address)
        print(f"  no socket               : {n_ref} ticks logged, missed {missed_ref}")
        print(f"  beta changed every 50 ms: {n_live} ticks logged, missed {missed_live}; "
              f"{len(changes)} changes applied")
        if changes:
            ticks = np.array([k for k, _ in changes])
            wall = np.array([w for _, w in changes]) / 1e-3
            print(f"  ticks from request to application: median {np.median(ticks):.0f}, "
                  f"max {ticks.max()}; reply after {np.median(wall):.1f} periods (median), "
                  f"{wall.max():.1f} (max)")

        prep, valid = prepare_cost()
        print(f"\nbuilding a change (beta + x2d): prepare_change {prep:.0f} µs, of which "
              f"Config.with_overrides {valid:.0f} µs ({prep / valid:.2f}×)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
