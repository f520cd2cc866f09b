"""Read an ecp210 MCAP log into numpy arrays -- also a truncated one, up to the break.

The file is read front to back, record by record, the way
``NonSeekingReader(...).iter_messages(log_time_order=False)`` does (design.md, Telemetry): no
summary section is needed, so a log cut short by SIGKILL or a power loss yields every chunk
completed before the cut, and :func:`read_log` warns with :class:`TruncatedLogWarning` saying how
many ticks it got and where they end. mcap's own record classes parse the chunk, schema and channel
records; the message records inside a chunk are walked here with ``struct`` and the ticks decoded in
blocks by :class:`~ecp210.rig.telemetry.proto.TickCodec` (mcap's reader spends ~8 µs per message,
which is 5 s for a 10-minute run). Schemas are taken from the file itself, so logs with other
controller fields read the same way. Events are read in both layouts: ``foxglove.Log`` (logs
since the events moved to Foxglove's schema; kind = its name, t from its timestamp) and the
earlier ``ecp210.Event`` (t, kind, text); Metadata records are skipped (the config message
holds the same).
"""

from __future__ import annotations

import importlib
import io
import json
import struct
import warnings
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema, Statistics
from mcap.stream_reader import get_chunk_data_stream
from mcap.writer import MCAP0_MAGIC

from ecp210.errors import ConfigError
from ecp210.rig.telemetry.mcap_sink import CONFIG_TOPIC, EVENT_TOPIC, TICK_TOPIC
from ecp210.rig.telemetry.proto import (
    CONFIG_TYPE,
    EVENT_TYPE,
    LOG_TYPE,
    TickCodec,
    message_class,
    tick_fields_of,
)

_HEAD = struct.Struct("<BQ")
"""Record framing: opcode, content length."""
_MSG = struct.Struct("<HIQQ")
"""Message record: channel id, sequence, log_time, publish_time; the data follows."""


class TruncatedLogWarning(UserWarning):
    """The log ends without its footer (the writer was killed); what was read is returned."""


class DamagedLogWarning(UserWarning):
    """A chunk of the log failed its CRC (or could not be unpacked): its messages are left out,
    the rest of the file is read."""


class Damage(NamedTuple):
    """A chunk of the log that was left out because its content is damaged."""

    offset: int
    """Byte offset of the chunk record in the file."""
    t_start: float
    """Tick time of the chunk's first message (s since the run's epoch; from its header)."""
    t_end: float
    """Tick time of its last message (s)."""
    why: str


class Event(NamedTuple):
    """One record of ``/ecp210/event``."""

    t: float
    """Tick time (s) at which it was raised."""
    kind: str
    text: str
    wall_ns: int
    """The message's publish_time (ns): in logs with ``foxglove.Log`` events the tick time as
    Unix time (its log_time), in earlier logs the wall clock at which it was raised."""


@dataclass
class Log:
    """A run read back: the tick channel as arrays by field name, events, configuration."""

    path: Path
    fields: tuple[str, ...]
    ticks: dict[str, np.ndarray]
    """Field -> array over ticks, in logged order; ``seq`` is int64, the rest float64."""
    events: list[Event] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    """The effective configuration of the run (``Config.to_dict()`` layout)."""
    meta: dict[str, Any] = field(default_factory=dict)
    """Version, driver URL, rig info, epoch_ns and whatever the run added."""
    truncated: bool = False
    damaged: list[Damage] = field(default_factory=list)
    """Chunks left out because they failed their CRC: the ticks of those time ranges are
    missing (``ecp210 log info`` lists them)."""
    log_time: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """MCAP log_time of each tick (ns)."""
    columns: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """Every field as float64, one row per field (``ticks`` holds views of these rows, and
    an int64 copy for ``seq``); ``columns.T`` is the tick table as the sinks take it."""

    def __len__(self) -> int:
        return len(self.log_time)

    @property
    def duration(self) -> float:
        """Time covered by the ticks (s), first to last scheduled time."""
        t = self.ticks.get("t")
        return float(t[-1] - t[0]) if t is not None and len(t) else 0.0

    def to_arrow(self) -> Any:
        """The ticks as a ``pyarrow.Table``, one column per field (``pip install pyarrow``)."""
        pa = optional_module("pyarrow", "Log.to_arrow()")
        return pa.table(self.ticks)

    def to_pandas(self) -> Any:
        """The ticks as a ``pandas.DataFrame``, one column per field (``pip install pandas``)."""
        pd = optional_module("pandas", "Log.to_pandas()")
        return pd.DataFrame(self.ticks, columns=list(self.fields))

    def to_polars(self) -> Any:
        """The ticks as a ``polars.DataFrame``, one column per field (``pip install polars``)."""
        pl = optional_module("polars", "Log.to_polars()")
        return pl.DataFrame({f: self.ticks[f] for f in self.fields})


def optional_module(module: str, what: str) -> Any:
    """Import an optional frame library (``module``, e.g. ``"pyarrow.parquet"``) that ``what``
    needs, or raise ConfigError with one line saying what to install."""
    try:
        return importlib.import_module(module)
    except ImportError:
        package = module.split(".")[0]
        raise ConfigError(f"{what} needs {package}: pip install {package} "
                          f"(or pip install 'ecp210[frames]')") from None


def read_log(path: str | Path) -> Log:
    """Read ``path`` (see the module docstring); a file that is no MCAP raises ConfigError."""
    path = Path(path)
    try:
        stream = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise ConfigError(f"log {str(path)!r}: cannot open: {exc.strerror}") from None
    with stream:
        if stream.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
            raise ConfigError(f"log {str(path)!r}: not an MCAP file")
        reader = _Reader(path)
        try:
            for opcode, offset, content in _records(stream):
                reader.record(opcode, content, offset)
        except Exception as exc:  # cut short: a record, a zstd frame or a field ends early
            reader.break_at = (stream.tell(), str(exc) or type(exc).__name__)
    return reader.finish()


def _records(stream: IO[bytes]) -> Iterator[tuple[int, int, bytes]]:
    """Top-level (opcode, content) records after the magic, up to the footer."""
    while True:
        offset = stream.tell()
        head = stream.read(_HEAD.size)
        if len(head) < _HEAD.size:
            raise EndOfFile("file ends before its footer")
        opcode, length = _HEAD.unpack(head)
        content = stream.read(length)
        if len(content) < length:
            name = Opcode(opcode).name.lower() if opcode in set(Opcode) else f"0x{opcode:02x}"
            raise EndOfFile(f"{name} record cut after {len(content)} of {length} bytes")
        if opcode == Opcode.FOOTER:
            if stream.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
                raise EndOfFile("closing magic missing")
            return
        yield opcode, offset, content


def _stream(content: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(content))


class _Reader:
    """Accumulates messages by topic and builds the :class:`Log`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.break_at: tuple[int, str] | None = None
        self.damaged: list[Damage] = []
        self.codec: TickCodec | None = None
        self.tick_channel = -1
        self.blocks: list[np.ndarray] = []
        self.log_times: list[np.ndarray] = []
        self.events: list[Event] = []
        self.config: dict[str, Any] = {}
        self.meta: dict[str, Any] = {}
        self.schemas: dict[int, Schema] = {}
        self.topics: dict[int, tuple[str, int]] = {}
        self._classes: dict[int, Any] = {}
        self.counts: dict[int, int] = {}
        """Messages read per channel id (cross-checked against the summary's statistics)."""
        self.statistics: tuple[int, Statistics] | None = None
        """The summary's Statistics record and its offset (a complete log has one)."""

    def record(self, opcode: int, content: bytes, offset: int = 0) -> None:
        """One top-level record; a chunk is unpacked, checked against the CRC the writer stored
        and walked here (a damaged one is noted in :attr:`damaged` and left out)."""
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(_stream(content))
            try:
                stream, size = get_chunk_data_stream(chunk)
                data = stream.read(size)
            except Exception as exc:  # a damaged zstd frame or header
                self._damaged(offset, chunk, f"cannot unpack: {exc or type(exc).__name__}")
                return
            if len(data) != chunk.uncompressed_size:
                self._damaged(offset, chunk, f"{len(data)} bytes, header says "
                              f"{chunk.uncompressed_size}")
                return
            if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
                self._damaged(offset, chunk, "CRC mismatch")
                return
            self._walk(data)
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            self._walk(_HEAD.pack(opcode, len(content)) + content)
        elif opcode == Opcode.STATISTICS:
            self.statistics = (offset, Statistics.read(_stream(content)))

    def _walk(self, buf: bytes) -> None:
        """Schema, channel and message records of a chunk (or one top-level record)."""
        off, end = 0, len(buf)
        arr = np.frombuffer(buf, dtype=np.uint8)
        while off < end:
            opcode, length = _HEAD.unpack_from(buf, off)
            body = off + _HEAD.size
            if opcode == Opcode.MESSAGE:
                channel, _, _, pub_ns = _MSG.unpack_from(buf, body)
                if channel == self.tick_channel:
                    after = self._ticks(arr, off, 9 + length)
                    self.counts[channel] = self.counts.get(channel, 0) + (after - off) // (
                        9 + length)
                    off = after
                    continue
                self.counts[channel] = self.counts.get(channel, 0) + 1
                self._message(channel, pub_ns, buf[body + _MSG.size:body + length])
            elif opcode == Opcode.SCHEMA:
                schema = Schema.read(_stream(buf[body:body + length]))
                self.schemas[schema.id] = schema
            elif opcode == Opcode.CHANNEL:
                ch = Channel.read(_stream(buf[body:body + length]))
                self.topics[ch.id] = (ch.topic, ch.schema_id)
                if ch.topic == TICK_TOPIC and self.codec is None:
                    sc = self.schemas[ch.schema_id]
                    self.codec = TickCodec(tick_fields_of(sc.data, sc.name))
                    self.tick_channel = ch.id
            off = body + length

    def _check_statistics(self) -> None:
        """A log whose summary counts other messages per channel than were read lost some
        without a CRC saying so (a chunk whose opcode was damaged is skipped as an unknown
        record): noted as damaged, never complete."""
        if self.statistics is None or self.damaged:  # no summary, or already damaged
            return
        offset, st = self.statistics
        lost = []
        for ch, want in sorted(st.channel_message_counts.items()):
            got = self.counts.get(ch, 0)
            if got != want:
                topic = self.topics.get(ch, (f"channel {ch}", 0))[0]
                lost.append(f"{topic}: {got} of {want}")
        extra = sorted(set(self.counts) - set(st.channel_message_counts))
        lost += [f"{self.topics.get(ch, (f'channel {ch}', 0))[0]}: {self.counts[ch]} not in "
                 "the summary" for ch in extra]
        if lost:
            epoch = int(self.meta.get("epoch_ns", 0))
            self.damaged.append(Damage(offset, (st.message_start_time - epoch) * 1e-9,
                                       (st.message_end_time - epoch) * 1e-9,
                                       "messages read do not match the summary's statistics ("
                                       + "; ".join(lost) + ")"))

    def _damaged(self, offset: int, chunk: Chunk, why: str) -> None:
        epoch = int(self.meta.get("epoch_ns", 0))
        self.damaged.append(Damage(offset, (chunk.message_start_time - epoch) * 1e-9,
                                   (chunk.message_end_time - epoch) * 1e-9, why))

    def _ticks(self, arr: np.ndarray, off: int, stride: int) -> int:
        """Decode the run of tick records of equal length starting at ``off`` (records are
        checked in one vectorised step: same opcode, length and channel as the first); returns
        the offset after the run."""
        count = (len(arr) - off) // stride
        starts = off + stride * np.arange(count)
        heads = arr[starts[:, None] + np.arange(_HEAD.size + 2)]
        same = (heads == heads[0]).all(axis=1)
        n = count if same.all() else int(np.argmin(same))
        records = arr[off:off + n * stride].reshape(n, stride)
        msg = records[:, _HEAD.size:]
        self.log_times.append(np.ascontiguousarray(msg[:, 6:14]).view("<u8").reshape(n))
        data = msg[:, _MSG.size:]
        assert self.codec is not None
        rows = self.codec.decode_block(data)
        if rows is None:
            rows = self.codec.decode_generic([r.tobytes() for r in data])
        self.blocks.append(rows)
        return off + n * stride

    def _message(self, channel: int, pub_ns: int, data: bytes) -> None:
        topic, schema_id = self.topics[channel]
        schema = self.schemas[schema_id]
        if topic == EVENT_TOPIC and schema.name == LOG_TYPE:
            ev = self._decoded(schema, LOG_TYPE, data)
            t = (ev.timestamp.ToNanoseconds() - int(self.meta.get("epoch_ns", 0))) * 1e-9
            self.events.append(Event(t, ev.name, ev.message, pub_ns))
        elif topic == EVENT_TOPIC:
            ev = self._decoded(schema, EVENT_TYPE, data)
            self.events.append(Event(ev.t, ev.kind, ev.text, pub_ns))
        elif topic == CONFIG_TOPIC:
            cfg = self._decoded(schema, CONFIG_TYPE, data)
            self.config = json.loads(cfg.config_json or "{}")
            self.meta = json.loads(cfg.meta_json or "{}")

    def _decoded(self, schema: Schema, name: str, data: bytes) -> Any:
        if schema.id not in self._classes:
            self._classes[schema.id] = message_class(schema.data, name)
        return self._classes[schema.id].FromString(data)

    def finish(self) -> Log:
        self._check_statistics()
        fields = self.codec.fields if self.codec is not None else ()
        columns = np.empty((len(fields), sum(len(b) for b in self.blocks)), dtype=np.float64)
        at = 0
        for block in self.blocks:
            columns[:, at:at + len(block)] = block.T
            at += len(block)
        ticks = {f: columns[i] for i, f in enumerate(fields)}
        if "seq" in ticks:
            ticks["seq"] = ticks["seq"].astype(np.int64)
        log_time = (np.concatenate(self.log_times).astype(np.int64) if self.log_times
                    else np.zeros(0, dtype=np.int64))
        log = Log(self.path, fields, ticks, self.events, self.config, self.meta,
                  self.break_at is not None, self.damaged, log_time, columns)
        for d in self.damaged:
            warnings.warn(f"{self.path}: damaged chunk at byte {d.offset} ({d.why}): ticks of "
                          f"t = {d.t_start:.3f}..{d.t_end:.3f} s left out", DamagedLogWarning,
                          stacklevel=3)
        if self.break_at is not None:
            offset, why = self.break_at
            end = (f"up to seq {int(ticks['seq'][-1])}, t = {ticks['t'][-1]:.3f} s"
                   if len(log) and "t" in ticks else "no ticks")
            warnings.warn(f"{self.path}: truncated log ({why}; byte {offset}): read "
                          f"{len(log)} ticks, {end}", TruncatedLogWarning, stacklevel=3)
        return log
