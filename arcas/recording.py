"""ARCAS recordings: the bus as MCAP, written by ``arcas record`` and read by ``arcas replay``.

One file carries two kinds of channel:

- **The bus, byte for byte**: one channel per Zenoh key (and encoding), topic = the key (no leading
  slash), ``message_encoding`` ``msgpack`` for ARCAS messages (the JSON schema of the message type beside
  it), the Zenoh encoding in the channel's metadata (``zenoh_encoding``), ``source: zenoh``. Each
  message's ``log_time`` is when the recorder received it, its ``publish_time`` the Zenoh timestamp the
  router put on it (nanoseconds since the UNIX epoch; the receive time where there is none).
- **Foxglove's**: ``/arcas/scene``, ``/tf`` and ``/arcas/<sensor>/cloud`` as the foxglove service makes
  them (``services/foxglove/core.py``), so the same file opens in the Foxglove app.

The writer is the ``mcap`` package's (chunked, zstd or lz4): foxglove-sdk's own writer cannot set a
message's ``publish_time``, and the Zenoh timestamp must be kept. Every ``flush_interval_s`` the open
chunk is closed and the file flushed, so a recorder killed (or a box that loses power) leaves a file
readable up to its last complete chunk; ``read`` reads such a file to there and says it was cut.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import IO, Any, Literal

from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from services.foxglove.core import BusView, SceneSettings, json_schema
from shared.errors import ArcasError, SchemaError
from shared.schemas import REGISTRY, Message, decode

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "arcas"
ZENOH = "zenoh"  # the ``source`` of a channel that is the bus itself
Compression = Literal["zstd", "lz4", "none"]
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class RecordingError(ArcasError):
    """A file that is not an ARCAS-readable MCAP recording."""


def message_encoding(zenoh_encoding: str) -> str:
    """The MCAP message encoding of a Zenoh encoding: ``application/msgpack;…`` is msgpack, JSON is json;
    anything else keeps the Zenoh string."""
    base = zenoh_encoding.split(";", 1)[0]
    return {"application/msgpack": "msgpack", "application/json": "json", "text/json": "json"}.get(
        base, zenoh_encoding
    )


def _message_class(zenoh_encoding: str) -> Any:
    """The ARCAS message class named in the encoding's suffix (``…;perception.TrackList/v2``), or None."""
    _, _, suffix = zenoh_encoding.partition(";")
    name, _, version = suffix.rpartition("/v")
    try:
        return REGISTRY.get((name, int(version)))
    except ValueError:
        return None


@dataclass
class WriterStats:
    messages: int = 0
    bytes: int = 0
    foxglove_messages: int = 0
    undecodable: int = 0  # recorded as they are, but no Foxglove channel could be made of them


@dataclass
class RecordingWriter:
    """Writes bus samples (and the Foxglove channels made from them) into one MCAP stream. Not
    thread-safe: one writer thread calls ``add`` and ``close``."""

    stream: IO[bytes]
    compression: Compression = "zstd"
    chunk_size: int = 1 << 20
    flush_interval_s: float = 1.0
    foxglove: bool = True
    scene: SceneSettings = field(default_factory=SceneSettings)
    stats: WriterStats = field(default_factory=WriterStats)

    def __post_init__(self) -> None:
        self._writer = Writer(
            self.stream, chunk_size=self.chunk_size, compression=_COMPRESSION[self.compression]
        )
        self._writer.start(profile=PROFILE, library="arcas record (mcap-python)")
        self._channels: dict[tuple[str, str], int] = {}
        self._schemas: dict[tuple[str, str], int] = {}
        self._sequence: dict[int, int] = {}
        self._view = BusView(self.scene)
        self._closed = False
        self.flush()  # the header on disk at once: the file is an MCAP from its first second

    def _schema(self, name: str, encoding: str, data: Callable[[], bytes]) -> int:
        key = (name, encoding)
        schema_id = self._schemas.get(key)
        if schema_id is None:
            schema_id = self._schemas[key] = self._writer.register_schema(name, encoding, data())
        return schema_id

    def _channel(self, topic: str, encoding: str, schema_id: int, metadata: dict[str, str]) -> int:
        key = (topic, json.dumps(metadata, sort_keys=True))
        channel_id = self._channels.get(key)
        if channel_id is None:
            channel_id = self._channels[key] = self._writer.register_channel(
                topic, encoding, schema_id, metadata
            )
        return channel_id

    def _write(self, channel_id: int, log_ns: int, publish_ns: int, data: bytes) -> None:
        sequence = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = sequence + 1
        self._writer.add_message(channel_id, log_ns, data, publish_ns, sequence)

    def add(
        self, key: str, payload: bytes, zenoh_encoding: str, received_ns: int, zenoh_ns: int | None
    ) -> None:
        """One sample as it was on the bus, then what the Foxglove channels make of it."""
        cls = _message_class(zenoh_encoding)
        schema_id = 0
        if cls is not None:
            schema_id = self._schema(
                f"arcas.{cls.msg_type}", "jsonschema", lambda: json.dumps(json_schema(cls)).encode()
            )
        metadata = {"source": ZENOH, "zenoh_encoding": zenoh_encoding}
        channel_id = self._channel(key, message_encoding(zenoh_encoding), schema_id, metadata)
        self._write(channel_id, received_ns, zenoh_ns if zenoh_ns is not None else received_ns, payload)
        self.stats.messages += 1
        self.stats.bytes += len(payload)
        if self.foxglove and cls is not None:
            self._foxglove(key, payload, received_ns)
        self.tick()

    def tick(self) -> None:
        """Flush when ``flush_interval_s`` has passed since the last flush (call it when idle too: a chunk
        left open on a quiet bus is what a crash would lose)."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def _foxglove(self, key: str, payload: bytes, received_ns: int) -> None:
        try:
            message: Message = decode(payload)
        except SchemaError:
            self.stats.undecodable += 1
            return
        for topic, out in self._view.outputs(key, message, received_ns / 1e9):
            if isinstance(out, dict):
                continue  # JSON views of the same messages: the bus channels already hold them
            schema = type(out).get_schema()
            schema_id = self._schema(schema.name, schema.encoding, partial(bytes, schema.data))
            channel_id = self._channel(topic, "protobuf", schema_id, {})
            self._write(channel_id, received_ns, received_ns, out.encode())
            self.stats.foxglove_messages += 1

    def flush(self) -> None:
        """Close the open chunk and flush the file: everything so far survives a crash."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Finish the file: the summary and its index (a reader then seeks instead of scanning)."""
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self.stream.flush()


@dataclass(frozen=True)
class Recorded:
    """One message of the bus from a recording."""

    key: str
    payload: bytes
    zenoh_encoding: str
    log_time_ns: int
    publish_time_ns: int


@dataclass
class ReadResult:
    """What ``read`` found besides the messages: whether the file ended early, and what else it holds."""

    truncated: bool = False
    reason: str = ""
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    other_messages: int = 0  # Foxglove channels' and others'


def check_mcap(path: Path) -> None:
    with path.open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise RecordingError(f"{path} is not an MCAP file (it starts {head[:8]!r}, not the MCAP magic)")


def read(path: Path, result: ReadResult | None = None, bus_only: bool = True) -> Iterator[Recorded]:
    """The bus messages of a recording in the order they were recorded. A file cut short (a killed
    recorder) is read up to its last complete chunk; ``result.truncated`` then says so."""
    check_mcap(path)
    result = result if result is not None else ReadResult()
    with path.open("rb") as f:
        reader = StreamReader(f)
        records = iter(reader.records)
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # the cut: a record or chunk left half-written (an MCAP, struct, zstd
                # or lz4 error, whichever layer found the end): what came before it stands
                result.truncated = True
                result.reason = f"{type(exc).__name__}: {exc}"
                return
            if isinstance(record, Schema):
                result.schemas[record.id] = record
            elif isinstance(record, Channel):
                result.channels[record.id] = record
            elif isinstance(record, McapMessage):
                channel = result.channels.get(record.channel_id)
                if channel is None:
                    raise RecordingError(f"{path}: a message on channel {record.channel_id}, never declared")
                if channel.metadata.get("source") != ZENOH:
                    result.other_messages += 1
                    if bus_only:
                        continue
                yield Recorded(
                    channel.topic,
                    bytes(record.data),
                    channel.metadata.get("zenoh_encoding", channel.message_encoding),
                    record.log_time,
                    record.publish_time,
                )


def pace(
    messages: Iterator[Recorded], speed: float, sleep: Callable[[float], Any] = time.sleep
) -> Iterator[Recorded]:
    """Each message when it is due: recorded gaps divided by ``speed`` (0: as fast as possible). The
    schedule is kept against the first message, so a slow put does not add up into drift."""
    started: float | None = None
    first_ns = 0
    for message in messages:
        if speed > 0:
            if started is None:
                started, first_ns = time.monotonic(), message.log_time_ns
            due = started + (message.log_time_ns - first_ns) / 1e9 / speed
            wait = due - time.monotonic()
            if wait > 0:
                sleep(wait)
        yield message
