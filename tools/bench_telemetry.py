"""Benchmark of the telemetry (issue 5): push cost on the tick, MCAP writer throughput, log
reading and replay speed -- each against a reference measured in the same run.

    python tools/bench_telemetry.py [--ticks 600000] [--paced 5] [--no-write]

1. push: ``Telemetry.push`` vs a bare ``deque.append``, each call timed with
   ``perf_counter_ns`` (timer cost included in both): (a) back to back, telemetry thread idle;
   (b) paced at 1 kHz for ``--paced`` s while the telemetry thread drains into an MCAP file
   (switch interval of ``[loop] switch_interval``, as a real-time run sets it; plain sleeps,
   none of the loop's other knobs). Goal: push p99 <= 2 µs.
2. MCAP writer: ``McapSink.write_ticks`` with the paper controller's fields, ticks/s of the
   writer thread, vs mcap's ``Writer.add_message`` alone on pre-encoded bytes (the floor of a
   message-at-a-time writer; the sink's ``BulkWriter`` adds a batch at once) and vs encoding
   with the protobuf runtime. Goal: >= 50 000 ticks/s.
3. ``read_log`` of a ``--ticks`` log vs mcap's ``NonSeekingReader`` just iterating the messages.
4. ``ecp210 replay --save`` of that log (read + Rerun + .rrd written). Goal: 600 000 ticks <= 10 s.

Writes the ``## telemetry`` section of docs/benchmarks.md (unless ``--no-write``).
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

import numpy as np
from benchdoc import publish  # tools/ is on the path of a script in it
from mcap.reader import NonSeekingReader
from mcap.writer import Writer

from ecp210.control.controllers import SLIDING_FIELDS
from ecp210.rig.cli.main import main as cli
from ecp210.rig.config import Config
from ecp210.rig.settings import LoopSettings
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS, Telemetry
from ecp210.rig.telemetry.mcap_sink import McapSink
from ecp210.rig.telemetry.proto import TICK_TYPE, TickCodec, message_class, tick_schema
from ecp210.rig.telemetry.reader import read_log

FIELDS = TICK_BASE_FIELDS + SLIDING_FIELDS


def rows_of(n: int) -> np.ndarray:
    rows = np.random.default_rng(0).normal(size=(n, len(FIELDS)))
    rows[:, 0] = np.arange(n)
    rows[:, 1] = np.arange(n) * 1e-3
    return rows


def pct(ns: np.ndarray) -> tuple[float, float, float]:
    """p50, p99, max in µs."""
    return (float(np.percentile(ns, 50)) / 1e3, float(np.percentile(ns, 99)) / 1e3,
            float(ns.max()) / 1e3)


def timed_calls(fn, records: list[tuple], pace: float = 0.0) -> np.ndarray:
    """Duration (ns) of each ``fn(record)``; with ``pace`` > 0, one call per ``pace`` s."""
    clock = time.perf_counter_ns
    out = np.empty(len(records), dtype=np.int64)
    start = time.perf_counter()
    for i, rec in enumerate(records):
        if pace:
            delay = start + i * pace - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        t0 = clock()
        fn(rec)
        out[i] = clock() - t0
    return out


def bench_push(n: int, paced_s: float, tmp: Path) -> list[str]:
    records = [tuple(r) for r in rows_of(n).tolist()]
    ref = timed_calls(deque().append, records)
    tel = Telemetry(FIELDS, [], capacity=n + 1)
    push = timed_calls(tel.push, records)
    lines = [f"| push, back to back, thread idle ({n} calls) | {pct(push)[0]:.2f} | "
             f"{pct(push)[1]:.2f} | {pct(push)[2]:.1f} | deque.append p99 {pct(ref)[1]:.2f} µs "
             f"| {pct(push)[1] / pct(ref)[1]:.1f}× |"]
    k = int(paced_s * 1000)
    before = sys.getswitchinterval()
    sys.setswitchinterval(LoopSettings().switch_interval or before)
    try:
        ref = timed_calls(deque().append, records[:k], pace=1e-3)
        sink = McapSink(tmp / "paced.mcap", {}, {}, overwrite=True)
        with Telemetry(FIELDS, [sink]) as tel:
            push = timed_calls(tel.push, records[:k], pace=1e-3)
        assert tel.close().written == k
    finally:
        sys.setswitchinterval(before)
    lines.append(f"| push at 1 kHz, thread draining to MCAP ({k} calls) | {pct(push)[0]:.2f} | "
                 f"{pct(push)[1]:.2f} | {pct(push)[2]:.1f} | deque.append p99 "
                 f"{pct(ref)[1]:.2f} µs | {pct(push)[1] / pct(ref)[1]:.1f}× |")
    return lines


def best(fn, repeat: int = 3) -> float:
    """Shortest of ``repeat`` timings of ``fn()`` (s): the least disturbed by other load."""
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def bench_writer(n: int, tmp: Path) -> tuple[list[str], float]:
    rows = rows_of(n)

    def sink_direct() -> None:
        sink = McapSink(tmp / "w.mcap", Config().to_dict(), {}, overwrite=True)
        sink.open(FIELDS)
        for a in range(0, n, 2048):
            sink.write_ticks(rows[a:a + 2048])
        sink.close()

    data = TickCodec(FIELDS).encode(rows[:1])[0]  # one message's bytes, for the floor

    def floor_writer() -> None:
        w = Writer(io.BytesIO())
        w.start()
        ch = w.register_channel("/t", "protobuf", w.register_schema("x", "protobuf", b""))
        for i in range(n):
            w.add_message(ch, i, data, i, i)
        w.finish()

    records = [(int(r[0]), *r[1:]) for r in rows.tolist()]

    def drain() -> float:
        tel = Telemetry(FIELDS, [McapSink(tmp / "t.mcap", {}, {}, overwrite=True)], capacity=n)
        for rec in records:
            tel.push(rec)
        t0 = time.perf_counter()
        tel.start()
        assert tel.close().written == n
        return time.perf_counter() - t0

    ours, floor = n / best(sink_direct), n / best(floor_writer)
    thread = n / min(drain() for _ in range(3))
    cls = message_class(tick_schema(FIELDS), TICK_TYPE)
    some = rows[:50_000].tolist()

    def upb_encode() -> None:
        for r in some:
            cls(seq=int(r[0]), **dict(zip(FIELDS[1:], r[1:], strict=True))).SerializeToString()

    codec = TickCodec(FIELDS)

    def numpy_encode() -> None:
        for a in range(0, n, 2048):
            codec.encode(rows[a:a + 2048])

    upb = 1e6 * best(upb_encode) / len(some)
    numpy_us = 1e6 * best(numpy_encode) / n
    lines = [f"| McapSink.write_ticks ({len(FIELDS)} fields, zstd, file) | {ours:,.0f} ticks/s | "
             f"mcap Writer.add_message alone (constant data, memory) {floor:,.0f} msg/s | "
             f"{ours / floor:.2f}× |",
             f"| telemetry thread: drain {n} queued records into McapSink | {thread:,.0f} "
             f"ticks/s | same floor | {thread / floor:.2f}× |",
             f"| tick encoding: numpy TickCodec | {numpy_us:.2f} µs/tick | protobuf runtime "
             f"(upb) build + serialize {upb:.2f} µs/tick | {upb / numpy_us:.0f}× less |"]
    return lines, min(ours, thread)


def bench_read_replay(n: int, tmp: Path) -> tuple[list[str], float, float]:
    path = tmp / "big.mcap"
    rows = rows_of(n)
    sink = McapSink(path, Config().to_dict(), {"driver_url": "sim://"})
    sink.open(FIELDS)
    for a in range(0, n, 4096):
        sink.write_ticks(rows[a:a + 4096])
    sink.close()
    def iterate() -> None:
        with open(path, "rb") as f:
            count = sum(1 for _ in NonSeekingReader(f).iter_messages(log_time_order=False))
        assert count == n + 1

    ref = best(iterate, 2)
    ours = best(lambda: read_log(path))
    assert len(read_log(path)) == n
    def replay() -> None:
        assert cli(["replay", str(path), "--save", str(tmp / "big.rrd")]) == 0

    replay_s = best(replay, 2)
    size = (tmp / "big.rrd").stat().st_size / 1e6
    lines = [f"| read_log, {n} ticks ({path.stat().st_size / 1e6:.0f} MB) | {ours:.2f} s | "
             f"NonSeekingReader iteration only {ref:.2f} s | {ref / ours:.1f}× faster |",
             f"| replay --save, {n} ticks (.rrd {size:.0f} MB) | {replay_s:.2f} s | "
             f"read_log {ours:.2f} s | {replay_s / ours:.1f}× |"]
    return lines, ours, replay_s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=600_000)
    ap.add_argument("--paced", type=float, default=5.0, help="s of 1 kHz pushes")
    ap.add_argument("--no-write", action="store_true", help="do not edit docs/benchmarks.md")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        push = bench_push(200_000, args.paced, tmp)
        writer, rate = bench_writer(200_000, tmp)
        read, _, replay = bench_read_replay(args.ticks, tmp)
    cmd = " ".join(["python tools/bench_telemetry.py", *sys.argv[1:]])
    text = "\n".join([
        "## telemetry", "",
        f"`{cmd}` ({platform.node()}, {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d %H:%M')}, load average {load:.1f} before the run, "
        f"{os.cpu_count()} CPUs; a shared VM: figures vary with the load, throughputs are the "
        "best of 3)", "",
        "| push (µs per call, timer included) | p50 | p99 | max | reference | p99 ratio |",
        "|---|---|---|---|---|---|", *push, "",
        "| writer | figure | reference | ratio |", "|---|---|---|---|", *writer, "",
        "| reading | figure | reference | ratio |", "|---|---|---|---|", *read, "",
        f"Goals: push p99 <= 2 µs; writer >= 50 000 ticks/s (measured {rate:,.0f}, the lower "
        "of the two writer rows); "
        f"replay of 600 000 ticks <= 10 s (measured {replay:.1f} s for {args.ticks}).", ""])
    publish(text, write=not args.no_write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
