"""``ecp210 replay RUN.mcap [--save out.rrd | --connect ADDR]``: a log into Rerun.

The log is read with :func:`~ecp210.rig.telemetry.reader.read_log` (truncated logs too) and sent
through the same :class:`~ecp210.rig.telemetry.rerun_writer.RerunWriter` as a live run (which runs
it in a writer process), so the entities and the blueprint are the same; by default a viewer is
spawned.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

_BLOCK = 1 << 16
"""Tick rows per ``send_columns``."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="send an MCAP log to Rerun (spawned viewer by default)",
                       description="Send an ecp210 MCAP log to Rerun with the live layout.")
    p.add_argument("log", metavar="RUN.mcap", help="an ecp210 MCAP log (truncated is fine)")
    to = p.add_mutually_exclusive_group()
    to.add_argument("--save", metavar="OUT.rrd", help="write a Rerun .rrd file instead")
    to.add_argument("--connect", metavar="ADDR", nargs="?", const="",
                    help="send to a running viewer/server (rerun+http://host:port/proxy; "
                         "default the local viewer)")
    p.set_defaults(func=_replay)


def _replay(args: argparse.Namespace) -> int:
    from ecp210.rig.telemetry.marks import segment_edges
    from ecp210.rig.telemetry.reader import read_log
    from ecp210.rig.telemetry.rerun_writer import RerunWriter, limits_of

    started = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = read_log(args.log)
    for w in caught:
        print(f"ecp210: warning: {w.message}", file=sys.stderr)
    if args.save:
        mode, addr, where = "save", args.save, args.save
    elif args.connect is not None:
        mode, addr, where = "connect", args.connect, args.connect or "the local viewer"
    else:
        mode, addr, where = "spawn", "", "a new viewer"
    sink = RerunWriter(mode, addr, batch=_BLOCK, name=log.path.name,
                       limits=limits_of(log.config), edges=segment_edges(log.meta.get("reference")),
                       live=False)
    sink.open(log.fields)
    if not sink.enabled:
        print(f"ecp210: error: nothing replayed (Rerun {mode} failed, see above); "
              "--save OUT.rrd works anywhere", file=sys.stderr)
        return 1
    if len(log):
        rows = log.columns.T
        for a in range(0, len(rows), _BLOCK):
            sink.write_ticks(rows[a:a + _BLOCK])
    for ev in log.events:
        sink.write_event(ev.t, ev.kind, ev.text, ev.wall_ns)
    sink.close()
    print(f"replayed {len(log)} ticks ({log.duration:.3f} s) and {len(log.events)} events of "
          f"{log.path} to {where} in {time.perf_counter() - started:.1f} s")
    return 0
