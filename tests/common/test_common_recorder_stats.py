"""`cloudedge record --stats-json PATH`: the final stats in a file, written atomically, on
--duration-s and on SIGINT/SIGTERM, equal to what --json prints on stdout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from common.clock import wall_ns
from common.codec import encode
from common.keys import DEFAULT_KEYS
from common.messages import Telemetry
from common.recorder import RecorderStats, write_stats_json
from common.session import declare_stream_publisher, free_tcp_port, loopback_config, open_session, wait_for_matching
from runtime_support import wait_until

REPO = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "cloudedge"]


def _stats(written: int, per_key: dict[str, object] | None = None) -> RecorderStats:
    return RecorderStats(received=written, written=written, dropped_queue_full=0, undecodable=0, seq_gaps=0,
                         seq_out_of_order=0, bytes_written=10 * written, max_queue_depth=1, elapsed_s=1.5,
                         per_key=per_key if per_key is not None else {"k": written})  # type: ignore[arg-type]


def test_write_stats_json_replaces_the_file_whole(tmp_path: Path) -> None:
    path = tmp_path / "recorder.json"
    write_stats_json(str(path), _stats(3))
    assert json.loads(path.read_text())["written"] == 3
    write_stats_json(str(path), _stats(7))  # over an existing file
    assert json.loads(path.read_text()) == {
        "received": 7, "written": 7, "dropped_queue_full": 0, "undecodable": 0, "seq_gaps": 0, "seq_out_of_order": 0,
        "bytes_written": 70, "max_queue_depth": 1, "elapsed_s": 1.5, "per_key": {"k": 7}}
    with pytest.raises(TypeError):  # fails half-way through serialising: the old file stays, no temp file left
        write_stats_json(str(path), _stats(9, per_key={"k": object()}))
    assert json.loads(path.read_text())["written"] == 7
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recorder.json"]
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # an ordinary file, not mkstemp's 0600


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_record_writes_stats_json_on_signal(tmp_path: Path, signum: signal.Signals) -> None:
    port = free_tcp_port()
    stats_path = tmp_path / "out" / "recorder.json"
    stats_path.parent.mkdir()
    status = tmp_path / "recorder.stderr"
    key = DEFAULT_KEYS.telemetry("r5")
    with open(status, "wb") as err:
        proc = subprocess.Popen(
            [*CLI, "record", "--out", str(tmp_path / "run.mcap"), "--listen", f"tcp/127.0.0.1:{port}",
             "--keys", key, "--json", "--stats-json", str(stats_path), "--status-interval-s", "0.1"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True,
        )
    try:
        with open_session(loopback_config(connect_ports=(port,))) as session:
            publisher = declare_stream_publisher(session, key, drop_when_congested=False)
            assert wait_for_matching(publisher, 30), status.read_text()
            for seq in range(20):
                publisher.put(encode(Telemetry("r5", seq, wall_ns(), "edge", {"seq": seq})))
            # the progress line says when all 20 are written
            assert wait_until(lambda: "record: 20 written" in status.read_text(), 20), status.read_text()
            proc.send_signal(signum)
            out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, status.read_text()
    from_file = json.loads(stats_path.read_text())
    assert from_file == json.loads(out)  # stdout still carries the same object
    assert from_file["written"] == 20 and from_file["per_key"] == {key: 20}
    assert sorted(p.name for p in stats_path.parent.iterdir()) == ["recorder.json"]  # no temp file left


def test_record_writes_stats_json_at_the_end_of_duration(tmp_path: Path) -> None:
    stats_path = tmp_path / "recorder.json"
    proc = subprocess.run(
        [*CLI, "record", "--out", str(tmp_path / "run.mcap"), "--listen", f"tcp/127.0.0.1:{free_tcp_port()}",
         "--duration-s", "0.5", "--stats-json", str(stats_path)],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(stats_path.read_text())["written"] == 0
    assert proc.stdout.startswith("recorded 0 samples")  # the human line stays on stdout without --json


@pytest.mark.parametrize(("target", "message"), [
    ("missing-dir/recorder.json", "does not exist"),
    (".", "is a directory"),
])
def test_record_bad_stats_json_path_fails_before_recording(tmp_path: Path, target: str, message: str) -> None:
    out = tmp_path / "run.mcap"
    proc = subprocess.run(
        [*CLI, "record", "--out", str(out), "--listen", f"tcp/127.0.0.1:{free_tcp_port()}",
         "--stats-json", str(tmp_path / target)],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "cloudedge record: --stats-json" in proc.stderr and message in proc.stderr
    assert not out.exists()
