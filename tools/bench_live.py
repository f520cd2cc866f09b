"""Benchmark of live changes (docs/live.md): what the control socket costs the loop.

    python tools/bench_live.py [--duration 10] [--repeat 3] [--no-write]

1. The paper experiment (10 s) in lockstep, ``--repeat`` times each, alternately without a
   control socket (the reference), with an idle one (the tick's queue test only) and with a
   client asking ``get`` as fast as it is answered (the server thread busy beside the loop):
   × real time of the tick loop and compute p50 per tick.
2. ``sim://`` in real time for ``--duration`` s, twice: without a socket (the reference) and with
   a client changing ``controller.beta`` every 50 ms: missed ticks of each, and for the changes
   the ticks from the request to the tick it applied at (the loop's latest tick before the
   request against the reply's), and the reply's wall time in periods.
3. Building one change (``prepare_change``: validation as the config, the controller's part)
   against ``Config.with_overrides`` alone, the validation it contains (µs each, median of 200).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from benchdoc import printed_section  # tools/ is on the path of a script in it

import ecp210
from ecp210.errors import ControlError
from ecp210.rig.remote.change import prepare_change
from ecp210.rig.session import controller_for


def wait_client(address: str) -> Any:
    while True:
        try:
            return ecp210.connect(address, timeout=60.0)
        except ControlError:
            time.sleep(0.005)


def lockstep(mode: str, address: str) -> tuple[float, float]:
    """× real time and compute p50 (µs) of one 10 s paper run in lockstep."""
    stop = threading.Event()

    def poll() -> None:
        with wait_client(address) as rig:
            while not stop.is_set():
                rig.request({"op": "get"})

    th = threading.Thread(target=poll) if mode == "busy" else None
    if th is not None:
        th.start()
    result = ecp210.run("paper", out="", duration=10.0,
                        control=None if mode == "none" else address)
    stop.set()
    if th is not None:
        th.join()
    return result.speed, result.timing()["compute_us"]["p50"]


def realtime(duration: float, address: str | None) -> tuple[Any, list[tuple[int, float]]]:
    """One real-time run; with ``address``, a client changing beta every 50 ms: (ticks from
    request to application, reply wall time in s) per change."""
    cfg = ecp210.load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"duration": duration, "max_missed": 100000},
        safety={"stale_ticks": 100000})
    out: list[tuple[int, float]] = []
    stop = threading.Event()

    def change() -> None:
        assert address is not None
        with wait_client(address) as rig:
            while rig.request({"op": "get"})["tick"] < 500:
                time.sleep(0.01)
            beta = 0.35
            while not stop.is_set():
                beta = 0.4 if beta == 0.35 else 0.35
                before = rig.request({"op": "get"})["tick"]
                a = time.perf_counter()
                try:
                    reply = rig.set({"controller.beta": beta})
                except ControlError:
                    return  # the run ended
                if reply.get("applied"):
                    out.append((reply["tick"] - before, time.perf_counter() - a))
                time.sleep(0.05)

    th = threading.Thread(target=change) if address else None
    if th is not None:
        th.start()
    result = ecp210.run(cfg, out="", control=address)
    stop.set()
    if th is not None:
        th.join()
    return result, out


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
        ref, _ = realtime(args.duration, None)
        live, changes = realtime(args.duration, address)
        print(f"  no socket               : {ref.n_ticks} ticks, missed {ref.missed}, "
              f"overruns {ref.overruns}")
        print(f"  beta changed every 50 ms: {live.n_ticks} ticks, missed {live.missed}, "
              f"overruns {live.overruns}; {len(changes)} changes applied")
        if changes:
            ticks = np.array([k for k, _ in changes])
            wall = np.array([w for _, w in changes]) / live.period
            print(f"  ticks from request to application: median {np.median(ticks):.0f}, "
                  f"max {ticks.max()}; reply after {np.median(wall):.1f} periods (median), "
                  f"{wall.max():.1f} (max)")

        prep, valid = prepare_cost()
        print(f"\nbuilding a change (beta + x2d): prepare_change {prep:.0f} µs, of which "
              f"Config.with_overrides {valid:.0f} µs ({prep / valid:.2f}×)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
