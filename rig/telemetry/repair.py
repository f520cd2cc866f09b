"""Repair a log (``ecp210 log repair``): every tick and event :func:`read_log` recovers from a
truncated or damaged file, written again as a complete, indexed MCAP.

A log cut short by SIGKILL or a power loss has no summary section and no footer, so indexed
readers (mcap's ``SeekingReader`` / ``McapIndexedReader``, Rerun's importer) find nothing in it,
although its completed chunks hold every tick up to the break; a chunk that fails its CRC is
left out (``ecp210 log info`` says where). The repaired file is written by the run's own sink
(:class:`~ecp210.rig.telemetry.mcap_sink.McapSink`), so it is what the run would have written
had it ended there: the same channels, schemas, Metadata records, configuration, epoch and
times; ticks and events interleaved in time order, then the summary, the indexes and the
footer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ecp210.errors import ConfigError
from ecp210.rig.telemetry.mcap_sink import McapSink
from ecp210.rig.telemetry.reader import Log, read_log


def repair(src: str | Path, out: str | Path, *, overwrite: bool = False) -> Log:
    """Write the recoverable part of log ``src`` to ``out`` as a complete MCAP; returns the
    log as read from ``src`` (its ``truncated`` / ``damaged`` say what was wrong). The reader's
    warnings (truncated, damaged) are raised as they are by :func:`read_log`."""
    log = read_log(src)
    if not log.fields:
        raise ConfigError(f"log {str(src)!r}: no tick channel recovered (nothing to repair "
                          "from: the file ends before its first chunk)")
    rows = np.column_stack([log.ticks[f].astype(np.float64) for f in log.fields])
    with McapSink(out, log.config, log.meta, overwrite=overwrite) as sink:
        sink.open(tuple(log.fields))
        done = 0
        for ev in sorted(log.events, key=lambda e: e.t):
            upto = done + int(np.searchsorted(rows[done:, 1], ev.t, side="right"))
            sink.write_ticks(rows[done:upto])
            done = upto
            sink.write_event(ev.t, ev.kind, ev.text, ev.wall_ns)
        sink.write_ticks(rows[done:])
    return log
