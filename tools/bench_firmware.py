"""The interface box's firmware, measured in one run: POLL -> SAMPLE round trips of the three
boxes the conformance suite checks (Python emulator, C core on the host, ARM binary under QEMU)
as ratios to the Python emulator's, and each box's clock against the wall clock.

    python tools/bench_firmware.py [--seconds 5] [--polls 2000] [--no-write]

The table goes into docs/benchmarks.md (section "firmware"; ``--no-write``: not). Needs ``make -C
firmware host qemu`` and qemu-system-arm.
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import serial
from benchdoc import publish  # tools/ is on the path of a script in it

from ecp210.drivers import protocol as wire

ROOT = Path(__file__).resolve().parent.parent

BOXES = {
    "python": [sys.executable, "-m", "ecp210", "emulate", "serial"],
    "c": [sys.executable, "-m", "ecp210", "emulate", "serial", "--firmware", "c"],
    "qemu": ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none",
             "-serial", "pty", "-kernel", str(ROOT / "firmware/build/qemu/box.elf")],
}


class Box:
    """One box in a subprocess, its pseudo-terminal opened."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        line = self.proc.stdout.readline()  # type: ignore[union-attr]
        port = re.search(r"/dev/pts/\d+", line)
        if port is None:
            raise SystemExit(f"bench_firmware: {argv[0]} named no pseudo-terminal: {line!r}")
        self.ser = serial.Serial(port.group(0), 1_000_000, timeout=0)
        self.deframer = wire.Deframer()
        hello = wire.Hello(wire.PROTOCOL_VERSION, 1_000_000)
        while not any(isinstance(f, wire.Info) for f in self.exchange(hello, 0.3)):
            pass  # QEMU drops output until it notices the reader (~1 s)

    def exchange(self, frame: object, wait: float) -> list[object]:
        self.ser.write(wire.DELIMITER + wire.encode(frame))  # type: ignore[arg-type]
        end = time.monotonic() + wait
        out: list[object] = []
        while time.monotonic() < end:
            for chunk in self.deframer.feed(self.ser.read(512)):
                out.append(wire.decode(chunk))
        return out

    def poll(self, seq: int) -> tuple[float, float, int]:
        """(sent, answered, rig t_us) of one POLL."""
        sent = time.monotonic()
        self.ser.write(wire.DELIMITER + wire.encode(wire.Poll(seq)))
        while True:
            for chunk in self.deframer.feed(self.ser.read(512)):
                f = wire.decode(chunk)
                if isinstance(f, wire.SampleFrame) and f.seq == seq:
                    return sent, time.monotonic(), f.t_us

    def close(self) -> None:
        self.ser.close()
        self.proc.terminate()
        self.proc.communicate(timeout=10)


def measure(box: Box, polls: int, seconds: float) -> dict[str, float]:
    rtt = []
    for seq in range(polls):
        sent, got, _ = box.poll(seq & 0xFFFF)
        rtt.append(got - sent)
    a = box.poll(1)
    time.sleep(seconds)
    b = box.poll(2)
    wall = (b[0] + b[1]) / 2 - (a[0] + a[1]) / 2
    return {"median": statistics.median(rtt) * 1e6,
            "p99": statistics.quantiles(rtt, n=100)[98] * 1e6,
            "clock": ((b[2] - a[2]) & 0xFFFFFFFF) / 1e6 / wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="clock comparison span (s)")
    ap.add_argument("--polls", type=int, default=2000, help="round trips per box")
    ap.add_argument("--no-write", action="store_true", help="do not edit docs/benchmarks.md")
    args = ap.parse_args()
    results = {}
    for name, argv in BOXES.items():
        box = Box(argv)
        try:
            results[name] = measure(box, args.polls, args.seconds)
        finally:
            box.close()
    base = results["python"]["median"]
    rows = [f"| {name} | {r['median']:.0f} | {r['p99']:.0f} | {r['median'] / base:.2f} | "
            f"{r['clock']:.5f} |" for name, r in results.items()]
    text = "\n".join([
        "## firmware", "",
        f"POLL -> SAMPLE round trips over a pseudo-terminal ({args.polls} per box, one run, "
        f"`python tools/bench_firmware.py`), and the box clock over {args.seconds:g} s of wall "
        "time (POLL midpoints). QEMU's box clock is TIM2 (its SysTick lost 13-19 % of its "
        "ticks).", "",
        "| box | median µs | p99 µs | median / Python | box clock / wall |",
        "|---|---|---|---|---|", *rows])
    publish(text, write=not args.no_write)


if __name__ == "__main__":
    main()
