"""Round trip of one tick (``read()`` + ``write()``) on each driver, against the emulator.

Reference measured in the same run: a bare pty ping-pong (20 bytes out, 20 bytes back, to an
echo process at the same scheduling), so results are ratios on this machine. Each backend is
paced at 1 kHz for ``--ticks`` ticks; the emulator runs in its own process (serial, slcan) or
thread (python-can virtual, which is in-process only).

Then polled and streamed side by side (protocol v1 POLL/SAMPLE against v2 box-timed
TICKs, ``docs/protocol.md`` section 7) for each box -- the Python emulator and the C firmware's
host build (``ecp210 emulate serial|can --firmware c``, built here with ``make -C firmware
host``), on the serial wire and on the CAN wire (slcan on a pty):
one emulator process per box, the paper's loop run by the executive for ``--ticks`` ticks on
each path in turn (real-time clock vs hardware clock).

Then the pyserial URL handlers behind ``serial://`` (a device, ``spy://``, ``socket://``,
``rfc2217://`` through pyserial's ``PortManager`` in its own process, ``tools/rfc2217_pty.py``),
each paced at 1 kHz against the Python emulator, beside the same pty reference.

    python tools/bench_drivers.py [--ticks 3000] [--rounds 3] [--no-write] [--stream-only]
                                  [--urls-only]

Writes the ``## drivers`` section of docs/benchmarks.md (unless ``--no-write``).
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np
from benchdoc import printed_section  # tools/ is on the path of a script in it

from ecp210.drivers import open_driver
from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.rig.config import load_config
from ecp210.rig.session import build
from ecp210.sim.settings import PlantSettings

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
BOXES = {"serial, Python box": ("serial",), "serial, C firmware": ("serial", "--firmware", "c"),
         "can (slcan), Python box": ("can",), "can (slcan), C firmware": ("can", "--firmware", "c")}
"""The boxes the polled and the streamed path are compared on: ``ecp210 emulate`` arguments."""
ECHO = ("import os, sys, tty\nfd = os.open(sys.argv[1], os.O_RDWR)\ntty.setraw(fd)\n"
        "print('ok', flush=True)\nwhile True:\n    d = os.read(fd, 64)\n    if not d: break\n"
        "    os.write(fd, d)\n")


def pctl(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def pty_reference(n: int) -> list[float]:
    """Bare ping-pong over a pty pair with an echo process."""
    master, slave = os.openpty()
    tty.setraw(slave)
    port = os.ttyname(slave)
    proc = subprocess.Popen([sys.executable, "-c", ECHO, port], stdout=subprocess.PIPE, text=True)
    proc.stdout.readline()
    msg = b"x" * 20
    out = []
    try:
        for _ in range(n):
            t = time.perf_counter()
            os.write(master, msg)
            got = b""
            while len(got) < len(msg):
                got += os.read(master, 64)
            out.append(time.perf_counter() - t)
            time.sleep(0.0005)
    finally:
        proc.kill()
        os.close(master)
        os.close(slave)
    return out


def paced(url: str, n: int) -> tuple[list[float], dict]:
    """read()+write() times of ``n`` ticks paced at 1 kHz; the driver's counters."""
    out = []
    with open_driver(url) as d:
        t0 = time.monotonic()
        for k in range(n):
            t = time.perf_counter()
            d.read()
            d.write(0.0)
            out.append(time.perf_counter() - t)
            time.sleep(max(0.0, t0 + (k + 1) * 1e-3 - time.monotonic()))
        return out, d.stats.to_dict()


def subprocess_emulator(wire: str, *options: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "ecp210.rig.cli.main", "emulate", wire,
                             *options], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)
    url = proc.stdout.readline().strip()
    if not url.startswith(wire):
        proc.kill()
        raise SystemExit(f"bench_drivers: `ecp210 emulate {wire} {' '.join(options)}` gave no "
                         "URL")
    return proc, url


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--no-write", action="store_true", help="do not edit docs/benchmarks.md")
    ap.add_argument("--stream-only", action="store_true",
                    help="only the polled / streamed comparison (implies --no-write)")
    ap.add_argument("--urls-only", action="store_true",
                    help="only the pyserial URL handlers (implies --no-write)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="rounds of the polled / streamed comparison (a shared machine's stalls "
                         "vary from run to run)")
    args = ap.parse_args()
    if args.stream_only:
        polled_vs_streamed(args.ticks, args.rounds)
        return 0
    if args.urls_only:
        url_handlers(args.ticks)
        return 0
    with printed_section("drivers", not args.no_write):
        measure(args.ticks)
        polled_vs_streamed(args.ticks, args.rounds)
        url_handlers(args.ticks)
    return 0


def polled_vs_streamed(n: int, rounds: int) -> None:
    """The paper's loop for ``n`` ticks through each of :data:`BOXES` polled and streamed, one
    emulator process per box and round; prints the table."""
    cfg = load_config("paper").with_overrides(
        loop={"max_missed": 1000, "duration": n * 1e-3}, safety={"stale_ticks": 1000})
    opts = "watchdog=1&timeout=0.02&max_errors=50"
    subprocess.run(["make", "-s", "-C", str(FIRMWARE), "host"], check=True)
    load = os.getloadavg()[0]
    rows = []
    for (r, (box, options)) in itertools.product(range(1, rounds + 1), BOXES.items()):
        proc, url = subprocess_emulator(*options)
        url += "&" if "?" in url else "?"
        try:
            for name, query in (("polled (v1, real-time clock)", ""),
                                ("streamed (v2, hardware clock)", "&stream=1")):
                session = build(cfg.with_overrides(driver={"url": f"{url}{opts}{query}"}),
                                telemetry=None)
                stats = session.driver.stats  # type: ignore[attr-defined]
                res = session.run(handle_signals=False)
                seq = res.ticks["seq"]
                held = int(np.sum(np.diff(res.ticks["rig_t"]) == 0))
                timing = res.timing()
                rows.append((f"{r}: {box}, {name}", res.n_ticks, int(np.sum(np.diff(seq) - 1)),
                             held, timing["late_us"], timing["read_us"], stats.seq_gaps,
                             stats.lost))
        finally:
            proc.terminate()
            proc.communicate(timeout=10)
    print(f"\n| round: box, path ({n} ticks of the paper loop at 1 kHz) | ticks run | "
          "missed | "
          "held (same sample) | late p50 / p99 µs | read p50 / p99 µs | CMD late or lost | "
          "samples lost |\n|---|---|---|---|---|---|---|---|")
    for name, ticks, missed, held, late, read, gaps, lost in rows:
        print(f"| {name} | {ticks} | {missed} | {held} | {late['p50']:.0f} / "
              f"{late['p99']:.0f} | {read['p50']:.0f} / {read['p99']:.0f} | {gaps} | {lost} |")
    print("\nLateness: polled, the tick's start against the host's deadline; streamed, the "
          "TICK's arrival against the box's time stamp (least offset = 0). read: polled, one "
          "POLL/SAMPLE round trip; streamed, taking the TICK the clock waited for. CMD late or "
          "lost: samples whose cmd_seq was not the host's last command (+ late answers). "
          "Samples lost: TICKs the driver never returned (gaps in the box's count, and older "
          "queued ones skipped for the newest, those before the first tick included). The C "
          "firmware's emulator is Python driving the C core through ctypes: its own loop is "
          f"slower than the Python box's. Load average {load:.1f} before these runs "
          f"({os.cpu_count()} CPUs, shared).")


def url_handlers(n: int) -> None:
    """``serial://`` through each pyserial URL handler, paced at 1 kHz against the Python
    emulator (one process per handler), and the pty reference; prints the table."""
    opts = "watchdog=1&timeout=0.02&max_errors=1000"
    ref = statistics.median(pty_reference(n))
    rows = []
    for name in ("device (the pty)", "spy:// (?file=/dev/null)", "socket://", "rfc2217://"):
        options = ("serial", "--listen", "tcp://127.0.0.1:0") if name == "socket://" else \
            ("serial",)
        proc, url = subprocess_emulator(*options)
        server = None
        try:
            pty = url.removeprefix("serial://")
            if name.startswith("spy"):
                url = f"serial://spy://{pty}?file=/dev/null&{opts}"
            elif name == "rfc2217://":
                server = subprocess.Popen([sys.executable, str(Path(__file__).with_name(
                    "rfc2217_pty.py")), pty], stdout=subprocess.PIPE, text=True)
                url = f"serial://{server.stdout.readline().strip()}?{opts}"
            else:
                url = f"{url}?{opts}"
            xs, stats = paced(url, n)
        finally:
            for p in (server, proc):
                if p is not None:
                    p.terminate()
                    p.communicate(timeout=10)
        fresh = n - stats["timeouts"]
        rows.append((name, fresh, statistics.median(xs) * 1e6, pctl(xs, 0.99) * 1e6,
                     statistics.median(xs) / ref))
    print(f"\n| serial:// + pyserial handler ({n} ticks paced at 1 kHz, polled) | fresh samples "
          "| read+write p50 µs | p99 µs | p50 / pty reference |\n|---|---|---|---|---|")
    for name, fresh, p50, p99, r in rows:
        print(f"| {name} | {fresh} | {p50:.0f} | {p99:.0f} | {r:.2f} |")
    print(f"\nA fresh sample is a read that got its SAMPLE within the 20 ms timeout (the rest "
          f"are timeouts). Reference: the pty ping-pong, p50 {ref * 1e6:.0f} µs. Load average "
          f"{os.getloadavg()[0]:.1f} ({os.cpu_count()} CPUs, shared).")


def measure(n: int) -> None:
    """Every path, paced at 1 kHz, and the reference; prints the table."""
    opts = "watchdog=1&timeout=0.02&max_errors=50"
    results: dict[str, tuple[list[float], dict | None]] = {}
    results["pty ping-pong (reference)"] = (pty_reference(n), None)
    results["sim:// lockstep"] = paced("sim://", n)
    for wire, name in (("serial", "serial:// pty + emulator process"),
                       ("can", "can://slcan pty + emulator process")):
        proc, url = subprocess_emulator(wire)
        try:
            results[name] = paced(url + ("&" if "?" in url else "?") + opts, n)
        finally:
            proc.terminate()
            proc.communicate(timeout=10)
    em = CanEmulator(PlantSettings(), interface="virtual", channel="bench")
    th = threading.Thread(target=em.serve, daemon=True)
    th.start()
    try:
        results["can://virtual + emulator thread"] = paced(f"{em.url}?{opts}", n)
    finally:
        em.stop()
        th.join(5)
    ref = statistics.median(results["pty ping-pong (reference)"][0])
    rows = []
    for name, (xs, stats) in results.items():
        miss = "" if stats is None else f"{stats['timeouts']}"
        rows.append((name, statistics.median(xs) * 1e6, pctl(xs, 0.99) * 1e6,
                     statistics.median(xs) / ref, miss))
    print(f"| path ({n} ticks at 1 kHz) | p50 µs | p99 µs | p50 / reference | "
          "missed samples |\n|---|---|---|---|---|")
    for name, p50, p99, r, miss in rows:
        print(f"| {name} | {p50:.0f} | {p99:.0f} | {r:.2f} | {miss} |")


if __name__ == "__main__":
    sys.exit(main())
