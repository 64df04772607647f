"""Publish → record → replay → receive over real loopback Zenoh sessions, the recorder as a
subprocess (SIGTERM finishes the file, SIGKILL + `logs recover` keeps all but the last second),
and `logs info` on a log with known content."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from common.clock import wall_ns
from common.codec import decode, encode
from common.keys import DEFAULT_KEYS, Side
from common.log_info import log_info
from common.mcap_log import McapLogWriter, iter_messages, read_metadata
from common.messages import Feature, Frame, Telemetry
from common.recorder import WIRE_ENCODING, Recorder, RecorderConfig
from common.replay import ReplayConfig, Replayer, wire_samples
from common.session import declare_stream_publisher, free_tcp_port, loopback_config, open_session, wait_for_matching

REPO = Path(__file__).resolve().parents[2]
JPEG = b"\xff\xd8\xff\xe0" + bytes(range(200)) + b"\xff\xd9"


def _frame(robot: str, seq: int) -> Frame:
    return Frame(robot, "ep-0", seq, wall_ns(), JPEG + bytes([seq % 256]) + b"\xff\xd9", JPEG,
                 np.full(8, seq, np.float32), "stack the blocks", "stack")


def _feature(robot: str, seq: int, capture_ns: int) -> Feature:
    return Feature(robot, "ep-0", seq, wall_ns(), seq, capture_ns, np.full((56, 16), seq / 7, np.float16),
                   "v0", 1000, 2000)


class Collector:
    """Subscriber callback gathering (key, payload) with a condition to wait on."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()

    def __call__(self, sample) -> None:
        with self.cond:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self.cond.notify_all()

    def wait_for(self, count: int, timeout_s: float = 20.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: len(self.items) >= count, timeout=timeout_s)


def _wait(predicate, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_publish_record_replay_receive(tmp_path: Path) -> None:
    port = free_tcp_port()
    path = tmp_path / "run.mcap"
    sent: list[tuple[str, bytes]] = []
    with open_session(loopback_config(listen_port=port)) as hub, open_session(loopback_config(connect_ports=(port,))) as rec_session:
        recorder = Recorder(RecorderConfig(out_path=str(path), metadata={"test": "roundtrip"}), session=rec_session)
        keys = {
            "frames": DEFAULT_KEYS.frames(Side.EDGE, "r0"),
            "features": DEFAULT_KEYS.features(Side.CLOUD, "r0"),
            "telemetry": DEFAULT_KEYS.telemetry("r0"),
        }
        publishers = {name: declare_stream_publisher(hub, key, drop_when_congested=False) for name, key in keys.items()}
        assert all(wait_for_matching(p, 10) for p in publishers.values())
        for seq in range(30):
            frame = _frame("r0", seq)
            messages = [("frames", frame), ("features", _feature("r0", seq, frame.stamp_ns)),
                        ("telemetry", Telemetry("r0", seq, wall_ns(), "edge", {"tick": seq}))]
            for name, message in messages:
                payload = encode(message)
                publishers[name].put(payload)
                sent.append((keys[name], payload))
            time.sleep(0.004)
        publishers["telemetry"].put(b"not a cloudedge message")  # recorded raw and counted
        sent.append((keys["telemetry"], b"not a cloudedge message"))
        assert _wait(lambda: recorder.stats().written == len(sent))
        stats = recorder.close()
        assert (stats.dropped_queue_full, stats.undecodable, stats.seq_gaps) == (0, 1, 0)

        # What the file holds: exact wire bytes, and the Foxglove/JSON/ndarray views.
        wire = [(m.topic, m.value) for m in iter_messages(path, message_encodings=[WIRE_ENCODING])]
        assert sorted(wire) == sorted(sent)
        first = next(iter_messages(path, topics=[keys["frames"]]))
        frame0 = decode(sent[0][1])
        assert (first.publish_time_ns, first.sequence) == (frame0.stamp_ns, 0)
        images = [m.value for m in iter_messages(path, topics=[keys["frames"] + "/agent_view"])]
        assert images == [decode(p).agent_jpeg for k, p in sent if k == keys["frames"]]
        arrays = [m.value for m in iter_messages(path, topics=[keys["features"] + "/array"])]
        assert all(a.dtype == np.float16 and a.shape == (56, 16) for a in arrays) and len(arrays) == 30
        meta = read_metadata(path)
        assert meta["run"] == {"test": "roundtrip"} and meta["recorder_stats"]["written"] == str(len(sent))

        # Replay onto a fresh subscriber: the same samples, per key in the same order, same bytes.
        with open_session(loopback_config(connect_ports=(port,))) as receiver_session:
            collector = Collector()
            sub = receiver_session.declare_subscriber("cloudedge/**", collector)
            with Replayer(ReplayConfig(str(path), rate=2.0), hub) as replayer:
                assert all(wait_for_matching(p, 10) for p in replayer.declare_publishers())
                replay_stats = replayer.run()
            assert replay_stats.published == len(sent)
            assert collector.wait_for(len(sent))
            sub.undeclare()
    for key in keys.values():
        assert [p for k, p in collector.items if k == key] == [p for k, p in sent if k == key]


def _synthetic_log(path: Path) -> list[tuple[str, int, int]]:
    """Wire samples at known times: frames at 10 Hz for 2 s, features aged 100 + 10*i ms."""
    base = 1_800_000_000_000_000_000
    written = []
    with McapLogWriter(path) as writer:
        for i in range(21):
            t = base + i * 100_000_000
            frame_key = DEFAULT_KEYS.frames(Side.EDGE, "r1")
            frame = Frame("r1", "e", i, t, JPEG, JPEG, np.zeros(8, np.float32), "")
            writer.write_raw(frame_key, encode(frame), message_encoding=WIRE_ENCODING, log_time_ns=t, publish_time_ns=t, sequence=i)
            written.append((frame_key, i, t))
            if i % 2 == 0 and i != 10:  # seq 5 missing: one gap
                seq = i // 2
                feature_key = DEFAULT_KEYS.features(Side.EDGE, "r1")
                age_ns = 100_000_000 + 10_000_000 * seq
                feature = Feature("r1", "e", seq, t, i, t - age_ns, np.zeros((2, 2), np.float16), "v", 0, 0)
                writer.write_raw(feature_key, encode(feature), message_encoding=WIRE_ENCODING, log_time_ns=t, publish_time_ns=t, sequence=seq)
                written.append((feature_key, seq, t))
        writer.write_json("/note", {"x": 1}, log_time_ns=base, publish_time_ns=base, sequence=0)
    return written


def test_logs_info_reports_counts_rates_gaps_and_feature_age(tmp_path: Path) -> None:
    path = tmp_path / "synthetic.mcap"
    _synthetic_log(path)
    info = log_info(path)
    by_topic = {t.topic: t for t in info.topics}
    frames = by_topic["cloudedge/edge/r1/frames"]
    assert (frames.count, round(frames.rate_hz, 6)) == (21, 10.0)
    assert info.duration_s == pytest.approx(2.0) and not info.damaged
    assert info.seq_gaps == {"cloudedge/edge/r1/frames": 0, "cloudedge/edge/r1/features": 1}
    age = info.feature_age["cloudedge/edge/r1/features"]
    expected = [100.0 + 10 * s for s in range(11) if s != 5]
    assert (age.count, age.min_ms, age.max_ms) == (10, 100.0, 200.0)
    assert age.mean_ms == pytest.approx(sum(expected) / len(expected))
    proc = subprocess.run([sys.executable, "-m", "cloudedge", "logs", "info", str(path), "--json"],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["feature_age"]["cloudedge/edge/r1/features"]["count"] == 10


def test_replay_selection_by_topics_and_time(tmp_path: Path) -> None:
    path = tmp_path / "synthetic.mcap"
    written = _synthetic_log(path)
    base = written[0][2]

    def picked(**kwargs) -> list[tuple[str, int]]:
        return [(m.topic, m.sequence) for m in wire_samples(ReplayConfig(str(path), **kwargs))]

    assert len(picked()) == len(written)
    assert {t for t, _ in picked(include=("cloudedge/*/*/features",))} == {"cloudedge/edge/r1/features"}
    assert {t for t, _ in picked(exclude=("cloudedge/edge/r1/frames",))} == {"cloudedge/edge/r1/features"}
    window = picked(start_s=0.5, end_s=1.0, include=("**/frames",))
    assert window == [("cloudedge/edge/r1/frames", i) for i in range(5, 11)]
    assert all(t >= base for _, _, t in written)


def test_replay_loop_and_bad_arguments(tmp_path: Path) -> None:
    path = tmp_path / "synthetic.mcap"
    written = _synthetic_log(path)
    with open_session(loopback_config()) as session, Replayer(ReplayConfig(str(path), rate=0, loop=True), session) as replayer:
        count = [0]

        def progress(n: int) -> None:
            count[0] += n
            if count[0] >= 2 * len(written) + 3:
                replayer.stop()

        stats = replayer.run(progress=progress)
    assert stats.passes == 3 and stats.published == 2 * len(written) + 3
    proc = subprocess.run([sys.executable, "-m", "cloudedge", "replay", str(path), "--rate", "-1"],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2 and "rate" in proc.stderr


def _start_recorder(out: Path, port: int, status: Path) -> subprocess.Popen:
    """The recorder, its stderr (a progress line every 50 ms) in `status`."""
    with open(status, "wb") as err:
        return subprocess.Popen(
            [sys.executable, "-m", "cloudedge", "record", "--out", str(out), "--listen", f"tcp/127.0.0.1:{port}",
             "--keys", "cloudedge/**", "--json", "--status-interval-s", "0.05"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True,
        )


def _written(status: Path) -> int:
    """Samples written to the file, as the recorder's last progress line says (0 before the first)."""
    counts = re.findall(r"^record: (\d+) written", status.read_text(), re.MULTILINE)
    return int(counts[-1]) if counts else 0


def _publish_until(publisher, stop_after_s: float, status: Path | None = None,
                   written: list[tuple[int, int]] | None = None) -> list[tuple[int, int]]:
    """Publish telemetry at ~100 Hz; returns (seq, stamp_ns) of everything sent. With `status`,
    appends to `written` (wall ns, samples written) each time the recorder's progress line moved."""
    sent = []
    deadline = time.monotonic() + stop_after_s
    seq = 0
    while time.monotonic() < deadline:
        message = Telemetry("r9", seq, wall_ns(), "edge", {"seq": seq})
        publisher.put(encode(message))
        sent.append((seq, message.stamp_ns))
        seq += 1
        if status is not None and written is not None:
            n = _written(status)
            if not written or n > written[-1][1]:
                written.append((wall_ns(), n))
        time.sleep(0.01)
    return sent


def test_recorder_subprocess_sigterm_finishes_and_sigkill_recovers(tmp_path: Path) -> None:
    key = DEFAULT_KEYS.telemetry("r9")
    # 1) SIGTERM: a finished, indexed file and the final stats on stdout.
    port = free_tcp_port()
    clean, status = tmp_path / "clean.mcap", tmp_path / "clean.stderr"
    proc = _start_recorder(clean, port, status)
    try:
        with open_session(loopback_config(connect_ports=(port,))) as session:
            publisher = declare_stream_publisher(session, key, drop_when_congested=False)
            assert wait_for_matching(publisher, 30), status.read_text()
            sent = _publish_until(publisher, 0.5)
            # stop only once the last samples crossed loopback: SIGTERM undeclares the subscriber, and
            # a sample still on its way then never arrives (a fixed pause was a guess that load can beat)
            assert _wait(lambda: _written(status) == len(sent)), (len(sent), status.read_text()[-500:])
            proc.send_signal(signal.SIGTERM)
            try:
                out, _ = proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:  # once under a loaded VM (thirty-fifth session): say where it was
                pytest.fail(f"recorder still running 30 s after SIGTERM; its stderr ends: {status.read_text()[-1500:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, status.read_text()
    assert json.loads(out)["written"] == len(sent)
    with open(clean, "rb") as stream:
        assert make_reader(stream).get_summary().statistics.channel_message_counts

    # 2) SIGKILL mid-run, then `logs recover`: everything written more than 1 s before the kill is kept.
    port = free_tcp_port()
    killed, fixed, status = tmp_path / "killed.mcap", tmp_path / "fixed.mcap", tmp_path / "killed.stderr"
    proc = _start_recorder(killed, port, status)
    written: list[tuple[int, int]] = []  # (wall ns, samples written by then), from the progress lines
    try:
        with open_session(loopback_config(connect_ports=(port,))) as session:
            publisher = declare_stream_publisher(session, key, drop_when_congested=False)
            assert wait_for_matching(publisher, 30), status.read_text()
            sent = _publish_until(publisher, 2.5, status, written)
            kill_ns = wall_ns()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    result = subprocess.run([sys.executable, "-m", "cloudedge", "logs", "recover", str(killed), str(fixed), "--json"],
                            capture_output=True, text=True, timeout=60, cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["damaged"] is True  # a killed file has no footer
    recovered = {m.sequence for m in iter_messages(fixed, topics=[key])}
    # The flush bound is on when a sample was written, not sent: one sent just over 1 s before the
    # kill can reach the writer later under load. The recorder writes in arrival order (one publisher,
    # one writer thread), so the first n samples were written when a progress line said n.
    n = max((count for seen_ns, count in written if seen_ns < kill_ns - 1_000_000_000), default=0)
    must_have = {seq for seq, _ in sent[:n]}
    assert must_have and must_have <= recovered, (n, len(sent), sorted(set(range(n)) - recovered)[:10])
    assert log_info(fixed).damaged is False


def test_cli_replay_reaches_a_subscriber(tmp_path: Path) -> None:
    path = tmp_path / "synthetic.mcap"
    written = _synthetic_log(path)
    port = free_tcp_port()
    with open_session(loopback_config(listen_port=port)) as session:
        collector = Collector()
        sub = session.declare_subscriber("cloudedge/edge/*/frames", collector)
        proc = subprocess.run(
            [sys.executable, "-m", "cloudedge", "replay", str(path), "--rate", "0", "--topics", "cloudedge/edge/*/frames",
             "--connect", f"tcp/127.0.0.1:{port}", "--wait-subscribers-s", "20", "--json"],
            capture_output=True, text=True, timeout=60, cwd=REPO,
        )
        assert proc.returncode == 0, proc.stderr
        frames = [key for key, _, _ in written if key.endswith("/frames")]
        assert json.loads(proc.stdout)["published"] == len(frames)
        assert collector.wait_for(len(frames))
        sub.undeclare()
    assert [decode(p).seq for _, p in collector.items] == list(range(len(frames)))


def test_logs_info_measures_delay_across_the_proxy(tmp_path: Path) -> None:
    path = tmp_path / "both_sides.mcap"
    base = 1_800_000_000_000_000_000
    with McapLogWriter(path) as writer:
        for seq in range(10):
            t = base + seq * 50_000_000
            frame = encode(Frame("r2", "e", seq, t, JPEG, JPEG, np.zeros(8, np.float32), ""))
            for side, delay_ms in ((Side.EDGE, 0), (Side.CLOUD, 20 + seq)):
                writer.write_raw(DEFAULT_KEYS.frames(side, "r2"), frame, message_encoding=WIRE_ENCODING,
                                 log_time_ns=t + delay_ms * 1_000_000, publish_time_ns=t, sequence=seq)
    delay = log_info(path).link_delay["r2/frames"]
    assert (delay.count, delay.min_ms, delay.max_ms) == (10, 20.0, 29.0)


def test_replay_refuses_a_damaged_file_up_front(tmp_path: Path) -> None:
    from common.errors import McapLogError

    path, cut = tmp_path / "synthetic.mcap", tmp_path / "cut.mcap"
    _synthetic_log(path)
    cut.write_bytes(path.read_bytes()[:-300])  # footer and summary gone
    with open_session(loopback_config()) as session, Replayer(ReplayConfig(str(cut), rate=0), session) as replayer:
        count = [0]
        with pytest.raises(McapLogError, match="recover"):
            replayer.run(progress=lambda n: count.__setitem__(0, count[0] + n))
    assert count[0] == 0  # nothing half-replayed: recover first


@pytest.mark.parametrize(
    "kwargs, match",
    [({"rate": -1.0}, "rate"), ({"start_s": 2.0, "end_s": 1.0}, "end_s"), ({"realtime_priority": 100}, "realtime_priority"),
     ({"prefetch": 0}, "prefetch"), ({"include": ("a//b",)}, "key expression")],
)
def test_replay_config_is_validated(tmp_path: Path, kwargs, match) -> None:
    from common.errors import ReplayError

    path = tmp_path / "x.mcap"
    _synthetic_log(path)
    with pytest.raises(ReplayError, match=match):
        ReplayConfig(str(path), **kwargs)
    with pytest.raises(ReplayError, match="no such"):
        ReplayConfig(str(tmp_path / "missing.mcap"))
