"""MCAP file sink: every tick, every event and the run's configuration, as protobuf.

Channels (design.md, Telemetry): ``/ecp210/tick`` (``ecp210.Tick``, one message per tick, the
fields of the run; channel metadata ``unit.<field>`` = its SI unit, :mod:`.units`),
``/ecp210/event`` (``foxglove.Log``: timestamp = the tick time as Unix time, level from the kind
(:data:`LEVELS`), name = kind, message = text; Foxglove's Log panel shows it) and
``/ecp210/config`` (``ecp210.Config``, once, first: effective configuration, package version,
``meta["driver_url"]``, ``meta["rig_info"]`` (``RigInfo.to_dict()``), the tick field list, the
epoch and the whole ``meta`` as JSON; see :mod:`ecp210.rig.telemetry.proto`). The same
configuration and run information are MCAP Metadata records, which every MCAP tool lists
without decoding a message: ``config`` (one key per setting, ``section.key`` -> its value as
JSON) and ``run`` (``version``, ``driver_url``, ``epoch_ns``, ``tick_fields`` and the other
``meta`` entries, non-strings as JSON). The header's library string is ``ecp210 <version>``.

Times: ``log_time = epoch_ns + round(t * 1e9)`` with ``t`` the scheduled tick time (s, field
``t``) and ``epoch_ns`` the Unix time (ns) of ``t = 0`` -- ``meta["epoch_ns"]`` if the caller
knows it, otherwise the wall clock when the sink was created; it is stored in the config message
and the ``run`` metadata, so relative time is ``log_time - epoch_ns``. ``publish_time`` equals
``log_time`` on every channel (nothing better is known: the tick's own timings are fields of the
tick, and the wall clock of an event means nothing in lockstep). Per channel, log_time never
goes backwards: an event (or tick) whose time is before the previous one's is logged at the
previous one's time (its own time stays in the message: the event's timestamp, the tick's
``t``), so ``rerun mcap check`` finds no row-order conflict.

Crash safety: chunks are zstd-compressed; the sink closes the current chunk (``flush``) every
``0.8 * flush`` s, so with the telemetry thread's 10 ms poll at most ``flush`` seconds of ticks
are lost on SIGKILL. ``close`` (also ``__exit__``) writes the summary and footer.

Cost: a batch of ticks is encoded by :class:`~ecp210.rig.telemetry.proto.TickCodec` and written by
:class:`~ecp210.rig.telemetry.mcap_writer.BulkWriter` in a few numpy operations (``mcap``'s
``Writer.add_message`` costs ~9 µs a tick in Python), and zstd (which releases the GIL) runs at
:data:`ZSTD_LEVEL`: about 1.5 µs a tick in all on the telemetry thread (``docs/benchmarks.md``).
"""

from __future__ import annotations

import fcntl
import json
import os
import stat
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding

from ecp210 import __version__
from ecp210.errors import ConfigError
from ecp210.rig.telemetry.mcap_writer import BulkWriter
from ecp210.rig.telemetry.proto import (
    CONFIG_TYPE,
    LOG_LEVELS,
    LOG_TYPE,
    TICK_TYPE,
    TickCodec,
    config_schema,
    log_schema,
    message_class,
    tick_schema,
)
from ecp210.rig.telemetry.units import units_of

TICK_TOPIC = "/ecp210/tick"
EVENT_TOPIC = "/ecp210/event"
CONFIG_TOPIC = "/ecp210/config"
LIBRARY = f"ecp210 {__version__}"
"""The header's library string."""
LEVELS = {"fault": "ERROR", "error": "ERROR", "warning": "WARNING", "overrun": "WARNING",
          "dropped": "WARNING"}
"""``foxglove.Log`` level of an event kind; every other kind is ``INFO``."""
ZSTD_LEVEL = -1
"""zstd level of the chunks. Measured on the ticks of a paper run: level 3 (mcap's default)
2.4 µs a tick for a compression ratio of 2.57, level 1 1.4 µs for 2.35, level -1 0.84 µs for
2.32."""


def check_output(path: str | Path, overwrite: bool = False) -> None:
    """Refuse a log path before anything moves: a folder, FIFO or device, a missing folder, or
    an existing file unless ``overwrite``."""
    p = Path(path)
    try:
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        if not p.parent.is_dir():
            raise ConfigError(f"log file {str(path)!r}: folder {str(p.parent)!r} does not "
                              "exist") from None
        return
    except OSError as exc:
        raise ConfigError(f"log file {str(path)!r}: {exc.strerror}") from None
    if not stat.S_ISREG(mode):
        raise ConfigError(f"log file {str(path)!r}: not a regular file (a folder, FIFO or "
                          "device); give the path of a file")
    if not overwrite:
        raise ConfigError(f"log file {str(path)!r}: exists; pass --force (or [log] overwrite "
                          "= true) to replace it")


def open_output(path: str | Path, overwrite: bool = False) -> IO[bytes]:
    """The log file, created (or truncated, with ``overwrite``) and locked for this run: a
    second run writing the same path is refused instead of interleaving with it."""
    check_output(path, overwrite)
    flags = os.O_WRONLY | os.O_CREAT | os.O_NONBLOCK | os.O_CLOEXEC
    try:
        fd = os.open(path, flags if overwrite else flags | os.O_EXCL, 0o644)
    except FileExistsError:
        raise ConfigError(f"log file {str(path)!r}: exists; pass --force (or [log] overwrite "
                          "= true) to replace it") from None
    except OSError as exc:
        raise ConfigError(f"log file {str(path)!r}: cannot create: {exc.strerror}") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise ConfigError(f"log file {str(path)!r}: not a regular file")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"log file {str(path)!r}: being written by another run") from None
        os.ftruncate(fd, 0)
        os.set_blocking(fd, True)
        return os.fdopen(fd, "wb")
    except BaseException:
        os.close(fd)
        raise


def _json(value: Any) -> str:
    return json.dumps(value, default=str, sort_keys=False)


def _flat(config: dict[str, Any], prefix: str = "") -> dict[str, str]:
    """A nested configuration as ``section.key`` -> value as JSON (a Metadata record); an
    empty table (``[controller] options`` of a built-in law) is a key whose value is ``{}``."""
    out: dict[str, str] = {}
    for key, value in config.items():
        if isinstance(value, dict) and value:
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = _json(value)
    return out


class McapSink:
    """Telemetry sink writing one MCAP file (see the module docstring)."""

    essential = True
    """The run's record: when writing it fails, the run stops (0 N) and exits non-zero."""

    def __init__(self, path: str | Path, config: dict[str, Any], meta: dict[str, Any],
                 flush: float = 0.25, *, zstd: bool = True, chunk_size: int = 1 << 20,
                 overwrite: bool = False) -> None:
        if not 0 < flush <= 60:
            raise ConfigError(f"McapSink flush = {flush!r}: must be in (0, 60] s")
        self.path = Path(path)
        self.config = dict(config)
        self.meta = dict(meta)
        self.epoch_ns = int(self.meta.get("epoch_ns") or time.time_ns())
        self.meta["epoch_ns"] = self.epoch_ns
        self.meta.setdefault("version", __version__)
        self.interval = 0.8 * flush
        self._zstd = zstd
        self._chunk_size = chunk_size
        self._file: IO[bytes] | None = open_output(self.path, overwrite)
        self._writer: BulkWriter | None = None
        self._codec: TickCodec | None = None
        self._event_cls: Any = None
        self._last_tick = self._last_event = 0
        self._last_flush = time.monotonic()
        self.ticks = 0
        """Tick messages written so far."""

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self, fields: tuple[str, ...]) -> None:
        """Start the file: header, Metadata records, schemas, channels and the config message,
        flushed at once."""
        if self._file is None or self._writer is not None:
            return
        self._codec = TickCodec(fields)
        w = BulkWriter(self._file, chunk_size=self._chunk_size, zstd=self._zstd,
                       level=ZSTD_LEVEL)
        w.start(profile="", library=LIBRARY)
        w.add_metadata("config", _flat(self.config))
        w.add_metadata("run", {k: v if isinstance(v, str) else _json(v) for k, v in
                               {**self.meta, "tick_fields": list(fields)}.items()})
        units = {f"unit.{f}": u for f, u in units_of(fields).items()}
        channels = {}
        for topic, name, schema, meta in (
                (CONFIG_TOPIC, CONFIG_TYPE, config_schema(), {}),
                (TICK_TOPIC, TICK_TYPE, tick_schema(fields), units),
                (EVENT_TOPIC, LOG_TYPE, log_schema(), {})):
            sid = w.register_schema(name=name, encoding=SchemaEncoding.Protobuf, data=schema)
            channels[topic] = w.register_channel(topic=topic, schema_id=sid, metadata=meta,
                                                 message_encoding=MessageEncoding.Protobuf)
        self._tick_ch, self._event_ch = channels[TICK_TOPIC], channels[EVENT_TOPIC]
        self._event_cls = message_class(log_schema(), LOG_TYPE)
        cfg = message_class(config_schema(), CONFIG_TYPE)(
            version=str(self.meta["version"]), driver_url=str(self.meta.get("driver_url", "")),
            config_json=_json(self.config), meta_json=_json(self.meta),
            rig_json=_json(self.meta.get("rig_info", {})), epoch_ns=self.epoch_ns,
            tick_fields=list(fields))
        w.add_message(channels[CONFIG_TOPIC], self.epoch_ns, cfg.SerializeToString(),
                      self.epoch_ns)
        self._last_tick = self._last_event = self.epoch_ns
        self._writer = w
        self._flush_now()

    def write_ticks(self, rows: np.ndarray) -> None:
        """Encode and write a batch of ticks (one message each)."""
        if self._writer is None or self._codec is None or not len(rows):
            return
        t = np.nan_to_num(rows[:, 1], nan=0.0, posinf=0.0, neginf=0.0)
        log_ns = np.maximum.accumulate(np.maximum(np.rint(t * 1e9).astype(np.int64)
                                                  + self.epoch_ns, self._last_tick))
        self._last_tick = int(log_ns[-1])
        seq32 = rows[:, 0].astype(np.uint64) & np.uint64(0xFFFFFFFF)
        a = 0
        for block in self._codec.encode_blocks(rows):
            b = a + len(block)
            self._writer.add_block(self._tick_ch, log_ns[a:b], log_ns[a:b], seq32[a:b], block)
            a = b
        self.ticks += len(rows)
        self.flush()

    def write_event(self, t: float, kind: str, text: str, wall_ns: int) -> None:
        """Write one event at tick time ``t`` (s) as a ``foxglove.Log`` message (``wall_ns``,
        the wall clock when it was raised, is not logged: see the module docstring)."""
        if self._writer is None:
            return
        t = float(t) if np.isfinite(t) else 0.0
        stamp = max(self.epoch_ns + round(t * 1e9), 0)
        ns = self._last_event = max(stamp, self._last_event)
        msg = self._event_cls(level=LOG_LEVELS[LEVELS.get(kind, "INFO")], message=text,
                              name=kind)
        msg.timestamp.FromNanoseconds(stamp)
        self._writer.add_message(self._event_ch, ns, msg.SerializeToString(), ns)

    def flush(self) -> None:
        """Close the current chunk if the flush interval has passed."""
        if self._writer is not None and time.monotonic() - self._last_flush >= self.interval:
            self._flush_now()

    def _flush_now(self) -> None:
        assert self._writer is not None
        self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Finish the file (summary, index, footer) and close it; safe twice."""
        if self._file is None:
            return
        try:
            if self._writer is not None:
                self._writer.finish()
        finally:
            self._file.close()
            self._file = None
            self._writer = None
