"""The recorder: every Zenoh sample under a key expression, into an MCAP log.

Per sample it writes (see docs/wire.md):

- `<key>` — the exact wire bytes, message encoding `cloudedge.wire.v1` (what replay
  re-publishes); log_time = receive ns (this session's HLC), publish_time = the sender's
  `stamp_ns`, sequence = the sender's `seq` mod 2^32. Undecodable samples are kept too
  (publish_time = receive time) and counted.
- views for people and Foxglove (unless `views=False`): `<key>/json` (the message fields,
  JSON-schema channel; for features the array is summarised, plus `age_ms`),
  `<key>/agent_view` and `<key>/wrist_view` (frames, `foxglove.CompressedImage`),
  `<key>/array` (features, exact ndarray channel).

The Zenoh callback only stamps and enqueues (it never blocks); one writer thread drains the
queue. A full queue drops the sample and counts it; sequence gaps per key are counted too.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import secrets
import socket
import threading
from dataclasses import asdict, dataclass, field
from typing import Any

from common.clock import HlcClock, monotonic_ns
from common.codec import decode
from common.errors import RecorderError, WireError
from common.mcap_log import McapLogWriter
from common.messages import Feature, Frame, to_log_dict
from common.session import SessionConfig, open_session

logger = logging.getLogger(__name__)

WIRE_ENCODING = "cloudedge.wire.v1"


@dataclass(frozen=True)
class RecorderConfig:
    """What to record and where."""

    out_path: str  # MCAP file to write
    key_expr: str = "cloudedge/**"  # Zenoh key expression to subscribe to
    session: SessionConfig = field(default_factory=SessionConfig)  # how to join the network
    queue_size: int = 65_536  # samples buffered between the Zenoh callback and the writer
    flush_interval_s: float = 1.0  # MCAP flush period (bounds the loss on SIGKILL)
    views: bool = True  # also write decoded JSON / image / ndarray channels
    metadata: dict[str, str] = field(default_factory=dict)  # extra run configuration to store

    def __post_init__(self) -> None:
        if not self.out_path:
            raise RecorderError("out_path must be a file path")
        if not isinstance(self.key_expr, str) or not self.key_expr:
            raise RecorderError("key_expr must be a non-empty key expression")
        if not isinstance(self.queue_size, int) or self.queue_size < 1:
            raise RecorderError(f"queue_size must be a positive int, got {self.queue_size!r}")
        if not self.flush_interval_s > 0:
            raise RecorderError(f"flush_interval_s must be > 0, got {self.flush_interval_s!r}")


@dataclass(frozen=True)
class RecorderStats:
    """Counters of one recording (all counts are samples)."""

    received: int  # samples the Zenoh callback saw
    written: int  # samples written to the wire channel
    dropped_queue_full: int  # samples dropped because the writer fell behind
    undecodable: int  # samples whose payload failed wire decoding (still written raw)
    seq_gaps: int  # sequence numbers skipped per key (lost upstream of the recorder)
    seq_out_of_order: int  # samples whose seq was not above the key's previous one
    bytes_written: int  # wire bytes written
    max_queue_depth: int  # high-water mark of the writer queue (vs queue_size: how close to dropping)
    elapsed_s: float  # recording time
    per_key: dict[str, int]  # samples written per key


class Recorder:
    """Records samples until `close()`; use as a context manager.

    Pass `session` to record on an existing session (it is then not closed here).
    """

    def __init__(self, config: RecorderConfig, session: Any | None = None) -> None:
        self.config = config
        self._own_session = session is None
        self._session = open_session(config.session) if session is None else session
        self._clock = HlcClock(self._session)
        self._queue: queue.Queue[tuple[str, bytes, int] | None] = queue.Queue(maxsize=config.queue_size)
        self._lock = threading.Lock()
        self._received = self._dropped = self._written = self._undecodable = 0
        self._gaps = self._out_of_order = self._bytes = self._max_depth = 0
        self._last_seq: dict[str, int] = {}
        self._per_key: dict[str, int] = {}
        self._started_ns = monotonic_ns()
        self._closed = False
        metadata = {
            "recorder": {
                "key_expr": config.key_expr,
                "session": json.dumps(asdict(config.session)),
                "host": socket.gethostname(),
                "wire_encoding": WIRE_ENCODING,
                "views": str(config.views).lower(),
                "started_ns": str(self._clock.now_ns()),
            }
        }
        if config.metadata:
            metadata["run"] = dict(config.metadata)
        try:
            self._writer = McapLogWriter(config.out_path, metadata=metadata, flush_interval_s=config.flush_interval_s)
        except Exception:
            if self._own_session:
                self._session.close()
            raise
        self._thread = threading.Thread(target=self._drain, name="recorder-writer", daemon=True)
        self._thread.start()
        self._subscriber = self._session.declare_subscriber(config.key_expr, self._on_sample)
        logger.info("recording %s to %s", config.key_expr, config.out_path)

    # The Zenoh callback: stamp, copy, enqueue; never block.
    def _on_sample(self, sample: Any) -> None:
        received_ns = self._clock.now_ns()
        item = (str(sample.key_expr), sample.payload.to_bytes(), received_ns)
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._lock:
                self._received += 1
                self._dropped += 1
            return
        depth = self._queue.qsize()
        with self._lock:
            self._received += 1
            if depth > self._max_depth:
                self._max_depth = depth

    def _drain(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                self._write(*item)
            except Exception:  # a write failure must be visible, not kill the thread silently
                logger.exception("recorder failed to write a sample on %s", item[0])

    def _write(self, key: str, payload: bytes, received_ns: int) -> None:
        try:
            message = decode(payload)
        except WireError:
            message = None
        publish_ns = message.stamp_ns if message is not None else received_ns
        seq = message.seq if message is not None else 0
        self._writer.write_raw(key, payload, message_encoding=WIRE_ENCODING, log_time_ns=received_ns,
                               publish_time_ns=publish_ns, sequence=seq % 2**32)
        with self._lock:
            self._written += 1
            self._bytes += len(payload)
            self._per_key[key] = self._per_key.get(key, 0) + 1
            if message is None:
                self._undecodable += 1
            else:
                last = self._last_seq.get(key)
                if last is not None:
                    if seq > last + 1:
                        self._gaps += seq - last - 1
                    elif seq <= last:
                        self._out_of_order += 1
                if last is None or seq > last:
                    self._last_seq[key] = seq
        if message is not None and self.config.views:
            self._write_views(key, message, received_ns)

    def _write_views(self, key: str, message: Any, received_ns: int) -> None:
        stamps = {"log_time_ns": received_ns, "publish_time_ns": message.stamp_ns, "sequence": message.seq % 2**32}
        view = to_log_dict(message) if not isinstance(message, Feature) else _feature_view(message, received_ns)
        self._writer.write_json(f"{key}/json", view, **stamps)
        if isinstance(message, Frame):
            self._writer.write_image(f"{key}/agent_view", message.agent_jpeg, frame_id="agent_view", **stamps)
            self._writer.write_image(f"{key}/wrist_view", message.wrist_jpeg, frame_id="wrist_view", **stamps)
        elif isinstance(message, Feature):
            self._writer.write_ndarray(f"{key}/array", message.features, **stamps)

    def stats(self) -> RecorderStats:
        with self._lock:
            return RecorderStats(
                received=self._received, written=self._written, dropped_queue_full=self._dropped,
                undecodable=self._undecodable, seq_gaps=self._gaps, seq_out_of_order=self._out_of_order,
                bytes_written=self._bytes, max_queue_depth=self._max_depth, elapsed_s=(monotonic_ns() - self._started_ns) / 1e9,
                per_key=dict(self._per_key),
            )

    def close(self) -> RecorderStats:
        """Stop subscribing, write everything queued, finish the file; returns the final stats."""
        if self._closed:
            return self.stats()
        self._closed = True
        self._subscriber.undeclare()
        self._queue.put(None)
        self._thread.join()
        stats = self.stats()
        summary = {k: str(v) for k, v in asdict(stats).items() if k != "per_key"}
        self._writer.add_metadata("recorder_stats", summary)
        self._writer.close()
        if self._own_session:
            self._session.close()
        logger.info("recorder closed: %d written, %d dropped, %d undecodable, %d seq gaps",
                    stats.written, stats.dropped_queue_full, stats.undecodable, stats.seq_gaps)
        return stats

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def write_stats_json(path: str, stats: RecorderStats) -> None:
    """Write `stats` as a JSON object to `path` atomically: a reader sees the previous file or the
    complete new one, never a partial one (temp file in the same directory, fsync, os.replace)."""
    directory, name = os.path.split(os.path.abspath(path))
    tmp = os.path.join(directory, f".{name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    # os.open, not mkstemp: the file gets the usual 0o666 & ~umask, not mkstemp's 0o600
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(asdict(stats), f, indent=2, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _feature_view(feature: Feature, received_ns: int) -> dict[str, Any]:
    view = to_log_dict(feature)
    array = feature.features
    view["features"] = {"dtype": array.dtype.str, "shape": list(array.shape)}
    view["age_ms"] = (received_ns - feature.source_capture_ns) / 1e6
    return view
