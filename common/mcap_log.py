"""MCAP logs: one writer and one reader shared by the recorder, the edge's event log and the
demonstration files.

Channel layout (one channel per topic; a topic keeps the kind it was first written with):

| kind      | message encoding     | schema                                   | value on read |
|-----------|----------------------|------------------------------------------|---------------|
| `image`   | `protobuf`           | `foxglove.CompressedImage` (format jpeg) | JPEG `bytes`  |
| `json`    | `json`               | `jsonschema` `{"type": "object"}`        | `dict`        |
| `ndarray` | `cloudedge.ndarray`  | none                                     | `np.ndarray`  |
| `raw`     | anything else        | as written                               | `bytes`       |

Times are integer nanoseconds: `log_time_ns` = when this process received/logged the message,
`publish_time_ns` = the sender's stamp, `sequence` = the sender's sequence number (uint32).

Chunks are zstd-compressed; a background thread flushes the open chunk once per
`flush_interval_s` (the wait restarts after each flush, so under load a gap is the interval plus
the flush and the thread's wake-up), so a process killed with SIGKILL loses about that much.
A killed file has no summary/footer: `iter_messages` yields every complete record and then raises
`McapLogError`; `recover()` (CLI: `cloudedge logs recover`) rewrites it as a valid file.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np
from google.protobuf import descriptor_pb2
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from common.arrays import decode_ndarray, encode_ndarray
from common.errors import McapLogError, WireError

logger = logging.getLogger(__name__)

KINDS: tuple[str, ...] = ("image", "json", "ndarray", "raw")
IMAGE_SCHEMA_NAME = "foxglove.CompressedImage"
JSON_SCHEMA_NAME = "cloudedge.JsonObject"
NDARRAY_ENCODING = "cloudedge.ndarray"
_UINT32_MAX = 2**32 - 1
_UINT64_MAX = 2**64 - 1


@dataclass(frozen=True)
class LoggedMessage:
    """One message read back from an MCAP log."""

    topic: str  # channel topic (for recorded Zenoh samples: the key expression)
    log_time_ns: int  # receive / logging time, ns
    publish_time_ns: int  # sender's stamp, ns
    sequence: int  # sender's sequence number (uint32)
    kind: str  # one of KINDS
    value: Any  # bytes (image: JPEG), dict (json), np.ndarray (ndarray), bytes (raw)
    message_encoding: str = ""  # the channel's MCAP message encoding
    schema_name: str = ""  # the channel's schema name ("" when it has none)


def _compressed_image_descriptor_set() -> bytes:
    """FileDescriptorSet of foxglove.CompressedImage and its imports (what Foxglove expects)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    files = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor: Any) -> None:
        if file_descriptor.name in seen:
            return
        seen.add(file_descriptor.name)
        for dependency in file_descriptor.dependencies:
            add(dependency)
        proto = files.file.add()
        file_descriptor.CopyToProto(proto)

    add(CompressedImage.DESCRIPTOR.file)
    return files.SerializeToString()


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _check_stamps(log_time_ns: int, publish_time_ns: int, sequence: int) -> None:
    for name, value, top in (
        ("log_time_ns", log_time_ns, _UINT64_MAX),
        ("publish_time_ns", publish_time_ns, _UINT64_MAX),
        ("sequence", sequence, _UINT32_MAX),
    ):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not 0 <= value <= top:
            raise McapLogError(f"{name} must be an int in [0, {top}], got {value!r}")


class McapLogWriter:
    """Thread-safe MCAP writer (one lock) with zstd chunks and a periodic flush.

    Use as a context manager or call `close()`; closing writes the summary and footer.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: dict[str, dict[str, str]] | None = None,
        flush_interval_s: float = 1.0,
    ) -> None:
        if not flush_interval_s > 0:
            raise McapLogError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        self.path = os.fspath(path)
        self.flush_interval_s = float(flush_interval_s)
        self._lock = threading.Lock()
        self._stream: BinaryIO = open(self.path, "wb")
        try:
            self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
            self._writer.start(profile="", library="cloudedge")
        except Exception:
            self._stream.close()
            raise
        self._channels: dict[str, tuple[str, int]] = {}  # topic -> (kind, channel id)
        self._schemas: dict[str, int] = {}
        self._dirty = False
        self._closed = False
        self.message_count = 0
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
        self._flusher.start()

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> McapLogWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- writing ---------------------------------------------------------------------------
    def write_image(
        self,
        topic: str,
        jpeg: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int,
        frame_id: str = "",
    ) -> None:
        """Log a JPEG as `foxglove.CompressedImage` (bytes unchanged, stamp = publish time)."""
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        _check_stamps(log_time_ns, publish_time_ns, sequence)
        stamp = Timestamp(seconds=int(publish_time_ns) // 1_000_000_000, nanos=int(publish_time_ns) % 1_000_000_000)
        data = CompressedImage(timestamp=stamp, frame_id=frame_id, data=bytes(jpeg), format="jpeg").SerializeToString()
        self._add("image", topic, data, log_time_ns, publish_time_ns, sequence)

    def write_json(
        self, topic: str, obj: dict, *, log_time_ns: int, publish_time_ns: int, sequence: int
    ) -> None:
        """Log a JSON object (numpy scalars/arrays are converted; NaN/inf are rejected)."""
        _check_stamps(log_time_ns, publish_time_ns, sequence)
        if not isinstance(obj, dict):
            raise McapLogError(f"write_json needs a dict, got {type(obj).__name__}")
        try:
            data = json.dumps(obj, allow_nan=False, separators=(",", ":"), default=_json_default).encode()
        except (TypeError, ValueError) as exc:
            raise McapLogError(f"cannot log {topic!r} as JSON: {exc}") from exc
        self._add("json", topic, data, log_time_ns, publish_time_ns, sequence)

    def write_ndarray(
        self, topic: str, array: np.ndarray, *, log_time_ns: int, publish_time_ns: int, sequence: int
    ) -> None:
        """Log an array exactly (dtype, shape, bytes; stored little-endian)."""
        _check_stamps(log_time_ns, publish_time_ns, sequence)
        try:
            data = encode_ndarray(array)
        except WireError as exc:
            raise McapLogError(f"cannot log {topic!r} as ndarray: {exc}") from exc
        self._add("ndarray", topic, data, log_time_ns, publish_time_ns, sequence)

    def write_raw(
        self,
        topic: str,
        data: bytes,
        *,
        message_encoding: str,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int,
    ) -> None:
        """Log opaque bytes on a schemaless channel with the given message encoding."""
        _check_stamps(log_time_ns, publish_time_ns, sequence)
        if not message_encoding or message_encoding in ("protobuf", "json", NDARRAY_ENCODING):
            raise McapLogError(f"write_raw needs a custom message encoding, got {message_encoding!r}")
        self._add("raw", topic, bytes(data), log_time_ns, publish_time_ns, sequence, message_encoding)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a named metadata record (string keys and values)."""
        if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise McapLogError(f"metadata {name!r} must map str to str")
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, dict(data))
            self._dirty = True

    def flush(self) -> None:
        """Close the open chunk and push everything written so far to the OS."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def close(self) -> None:
        """Finish the file (summary, footer) and close it. Safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        if self._flusher.is_alive() and threading.current_thread() is not self._flusher:
            self._flusher.join()
        with self._lock:
            try:
                self._writer.finish()
            finally:
                self._stream.close()

    # -- internals -------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise McapLogError(f"MCAP log {self.path} is closed")

    def _flush_locked(self) -> None:
        if self._dirty:
            self._writer.flush()
            self._dirty = False

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_interval_s):
            try:
                self.flush()
            except Exception:  # a failing disk must not kill the thread silently
                logger.exception("periodic flush of %s failed", self.path)

    def _schema_id(self, kind: str) -> int:
        if kind in self._schemas:
            return self._schemas[kind]
        if kind == "image":
            schema_id = self._writer.register_schema(IMAGE_SCHEMA_NAME, "protobuf", _compressed_image_descriptor_set())
        elif kind == "json":
            schema_id = self._writer.register_schema(JSON_SCHEMA_NAME, "jsonschema", b'{"type":"object"}')
        else:
            schema_id = 0
        self._schemas[kind] = schema_id
        return schema_id

    def _add(
        self,
        kind: str,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int,
        raw_encoding: str = "",
    ) -> None:
        if not isinstance(topic, str) or not topic:
            raise McapLogError(f"topic must be a non-empty string, got {topic!r}")
        with self._lock:
            self._check_open()
            known = self._channels.get(topic)
            if known is None:
                encoding = {"image": "protobuf", "json": "json", "ndarray": NDARRAY_ENCODING}.get(kind, raw_encoding)
                channel_id = self._writer.register_channel(topic, encoding, self._schema_id(kind))
                self._channels[topic] = (kind, channel_id)
            else:
                known_kind, channel_id = known
                if known_kind != kind:
                    raise McapLogError(f"topic {topic!r} was first written as {known_kind}, not {kind}")
            self._writer.add_message(
                channel_id, log_time=int(log_time_ns), data=data, publish_time=int(publish_time_ns), sequence=int(sequence)
            )
            self._dirty = True
            self.message_count += 1


# ------------------------------------------------------------------------------------------
# reading


def channel_kind(channel: Channel, schema: Schema | None) -> str:
    if channel.message_encoding == "protobuf" and schema is not None and schema.name == IMAGE_SCHEMA_NAME:
        return "image"
    if channel.message_encoding == "json":
        return "json"
    if channel.message_encoding == NDARRAY_ENCODING:
        return "ndarray"
    return "raw"


def _decode_value(kind: str, data: bytes, topic: str) -> Any:
    try:
        if kind == "image":
            from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

            image = CompressedImage()
            image.ParseFromString(data)
            return image.data
        if kind == "json":
            value = json.loads(data)
            if not isinstance(value, dict):
                raise ValueError("JSON message is not an object")
            return value
        if kind == "ndarray":
            return decode_ndarray(data)
    except Exception as exc:  # protobuf DecodeError, JSON errors, WireError
        raise McapLogError(f"cannot decode {kind} message on {topic!r}: {exc}") from exc
    return data


def iter_records(path: str | os.PathLike[str]) -> Iterator[Any]:
    """Every record of the file in order; a damaged/truncated tail raises McapLogError."""
    with open(path, "rb") as stream:
        reader = StreamReader(stream, validate_crcs=True)
        try:
            yield from reader.records
        except Exception as exc:  # any parse failure (EndOfFile, CRC, zstd, struct) = damage
            raise McapLogError(
                f"{os.fspath(path)} is truncated or damaged near byte {stream.tell()}: {exc!r}; "
                "run `cloudedge logs recover`"
            ) from exc


def iter_messages(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
    *,
    accept: Callable[[str], bool] | None = None,
    message_encodings: Iterable[str] | None = None,
) -> Iterator[LoggedMessage]:
    """Yield the file's messages in file order (≈ log time order), optionally only `topics`,
    topics for which `accept(topic)` is true, and channels with one of `message_encodings`
    (skipped messages are not decoded).

    Works on files that were never finished (no footer): it yields every complete record and
    then raises `McapLogError` if the tail is damaged.
    """
    wanted = None if topics is None else set(topics)
    encodings = None if message_encodings is None else set(message_encodings)
    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[Channel, str, bool]] = {}  # id -> (channel, kind, selected)
    for record in iter_records(path):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            selected = (
                (wanted is None or record.topic in wanted)
                and (encodings is None or record.message_encoding in encodings)
                and (accept is None or accept(record.topic))
            )
            channels[record.id] = (record, channel_kind(record, schemas.get(record.schema_id)), selected)
        elif isinstance(record, Message):
            entry = channels.get(record.channel_id)
            if entry is None:
                raise McapLogError(f"message on unknown channel {record.channel_id} in {os.fspath(path)}")
            channel, kind, selected = entry
            if not selected:
                continue
            schema = schemas.get(channel.schema_id)
            yield LoggedMessage(
                topic=channel.topic,
                log_time_ns=record.log_time,
                publish_time_ns=record.publish_time,
                sequence=record.sequence,
                kind=kind,
                value=_decode_value(kind, record.data, channel.topic),
                message_encoding=channel.message_encoding,
                schema_name=schema.name if schema is not None else "",
            )


def read_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """All metadata records by name (a later record with the same name wins)."""
    result: dict[str, dict[str, str]] = {}
    for record in iter_records(path):
        if isinstance(record, Metadata):
            result[record.name] = dict(record.metadata)
    return result


@dataclass(frozen=True)
class RecoveryReport:
    """What `recover` salvaged."""

    messages: int  # messages written to the output
    channels: int  # channels written to the output
    metadata: int  # metadata records written to the output
    damaged: bool  # True when the input ended in a truncated or damaged record
    error: str  # why reading stopped early ("" when the input was intact)


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> RecoveryReport:
    """Copy every complete record of a (possibly killed) MCAP file into a new, finished file."""
    if os.path.abspath(src) == os.path.abspath(dst):
        raise McapLogError("recover needs distinct input and output paths")
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    messages = metadata = 0
    damaged, error = False, ""
    with open(dst, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="cloudedge-recover")
        try:
            for record in iter_records(src):
                if isinstance(record, Schema):
                    schema_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    channel_map[record.id] = writer.register_channel(
                        record.topic, record.message_encoding, schema_map.get(record.schema_id, 0), dict(record.metadata)
                    )
                elif isinstance(record, Message) and record.channel_id in channel_map:
                    writer.add_message(
                        channel_map[record.channel_id], log_time=record.log_time, data=record.data,
                        publish_time=record.publish_time, sequence=record.sequence,
                    )
                    messages += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                    metadata += 1
        except McapLogError as exc:
            damaged, error = True, str(exc.__cause__ or exc)
        writer.finish()
    logger.info("recovered %d messages on %d channels from %s", messages, len(channel_map), os.fspath(src))
    return RecoveryReport(messages=messages, channels=len(channel_map), metadata=metadata, damaged=damaged, error=error)
