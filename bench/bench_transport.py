"""One-way latency of frames and features between two processes on loopback, through our
stack (build message + encode → put → callback → decode) and through bare zenoh put/subscribe
of the same bytes (send stamp patched into the payload, receiver only copies the bytes).

    .venv/bin/python bench/bench_transport.py [--count 500] [--period-ms 5] [--rounds 2] [--json]
        [--rt-priority 10] [--stages] [--checksum]

Both processes read CLOCK_MONOTONIC (system-wide on Linux), so one-way = receive − send.
The four modes are interleaved message by message (ours-frame, bare-frame, ours-feature,
bare-feature, every `period_ms`, each on its own key), so background load hits all of them
alike. Samples above 5 ms are counted as stalls (this VM shows scheduler outliers, DESIGN §4).
`--rt-priority P` runs both processes (and the zenoh threads they start) SCHED_FIFO at P, so a
background load does not decide the result (needs root/CAP_SYS_NICE). `--stages` adds the
median of each step per mode: build the message, serialise (encode; for bare the stamp patch and
copy), `put`, wire (put start → callback entry), `to_bytes`, decode (bare: unpack the stamp).
`--checksum` makes "ours" send with the CRC-32 (`encode(..., checksum=True)`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

MODES = ("ours-frame", "bare-frame", "ours-feature", "bare-feature")
STALL_NS = 5_000_000
STAGES = ("build", "serialise", "put", "wire", "to_bytes", "decode", "one_way")


def _key(prefix: str, mode: str) -> str:
    return f"{prefix}/{mode}"


def _set_rt_priority(priority: int) -> None:
    """SCHED_FIFO for this process (threads started later inherit it); exits naming the option."""
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        raise SystemExit(f"--rt-priority {priority}: cannot set SCHED_FIFO ({exc}); run as root or use 0") from None


def _publisher(args: argparse.Namespace) -> int:
    import numpy as np

    from bench_codec import sample_feature, sample_frame
    from common.codec import encode
    from common.messages import Feature, Frame
    from common.session import declare_stream_publisher, loopback_config, open_session, wait_for_matching

    _set_rt_priority(args.rt_priority)
    f, h = sample_frame(), sample_feature()
    bare = {"bare-frame": bytearray(encode(f)), "bare-feature": bytearray(encode(h))}
    proprio = np.zeros(8, np.float32)
    checksum = args.checksum
    # per mode: (t0 = stamp, built, serialised, put done); put starts at `serialised`
    stamps: dict[str, list[tuple[int, int, int, int]]] = {mode: [] for mode in MODES}
    with open_session(loopback_config(connect_ports=(args.port,))) as session:
        publishers = {mode: declare_stream_publisher(session, _key(args.key, mode)) for mode in MODES}
        if not all(wait_for_matching(p, 30) for p in publishers.values()):
            return 3
        time.sleep(0.2)
        next_ns = time.monotonic_ns()
        for seq in range(args.count):
            for mode in MODES:
                next_ns += int(args.period_ms * 1e6)
                remaining_ns = next_ns - time.monotonic_ns()
                if remaining_ns > 0:  # plain sleep: pacing need not be precise, and a spin would
                    time.sleep(remaining_ns / 1e9)  # compete with zenoh's threads on a small machine
                t0 = time.monotonic_ns()
                if mode == "ours-frame":
                    message = Frame(f.robot_id, f.episode_id, seq, t0, f.agent_jpeg, f.wrist_jpeg, proprio,
                                    f.instruction, f.instruction_id)
                    t1 = time.monotonic_ns()
                    payload = encode(message, checksum=checksum)
                elif mode == "ours-feature":
                    message = Feature(h.robot_id, h.episode_id, seq, t0, seq, t0, h.features, h.model_version,
                                      h.queue_ns, h.inference_ns)
                    t1 = time.monotonic_ns()
                    payload = encode(message, checksum=checksum)
                else:
                    t1 = t0
                    struct.pack_into("<q", bare[mode], 0, t0)
                    payload = bytes(bare[mode])
                t2 = time.monotonic_ns()
                publishers[mode].put(payload)
                if args.stages_out:
                    stamps[mode].append((t0, t1, t2, time.monotonic_ns()))
    if args.stages_out:
        Path(args.stages_out).write_text(json.dumps(stamps))
    return 0


def _stage_medians(sent: list[list[int]], received: dict[int, tuple[int, int, int]]) -> dict[str, float]:
    """Median µs of each stage over the messages seen on both sides (joined on the send stamp)."""
    rows: dict[str, list[int]] = {stage: [] for stage in STAGES}
    for t0, built, serialised, put_done in sent:
        got = received.get(t0)
        if got is None:
            continue
        callback, copied, decoded = got
        for stage, value in zip(STAGES, (built - t0, serialised - built, put_done - serialised, callback - serialised,
                                         copied - callback, decoded - copied, decoded - t0)):
            rows[stage].append(value)
    return {f"{stage}_us": statistics.median(values) / 1e3 for stage, values in rows.items() if values}


def _summary(latencies_ns: list[int], expected: int) -> dict[str, float]:
    values = sorted(latencies_ns)
    if not values:
        return {"received": 0, "expected": expected}
    pick = lambda q: values[min(len(values) - 1, int(q * (len(values) - 1)))] / 1e3  # noqa: E731
    return {
        "received": len(values), "expected": expected, "p50_us": pick(0.50), "p90_us": pick(0.90),
        "p99_us": pick(0.99), "max_us": values[-1] / 1e3, "stalls_over_5ms": sum(v > STALL_NS for v in values),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=500, help="messages per mode and round (default: 500)")
    parser.add_argument("--warmup", type=int, default=50, help="leading messages per mode not counted (default: 50)")
    parser.add_argument("--period-ms", type=float, default=5.0,
                        help="time between consecutive messages (of any mode), ms (default: 5)")
    parser.add_argument("--rounds", type=int, default=1, help="publisher processes run one after another (default: 1)")
    parser.add_argument("--rt-priority", type=int, default=0,
                        help="SCHED_FIFO priority for both processes, 1-99 (default: 0 = normal scheduling)")
    parser.add_argument("--stages", action="store_true", help="also report the median of each step per mode")
    parser.add_argument("--checksum", action="store_true", help="'ours' sends with the CRC-32 (encode checksum=True)")
    parser.add_argument("--json", action="store_true", help="print results as JSON")
    parser.add_argument("--stages-out", help=argparse.SUPPRESS)
    parser.add_argument("--role", choices=("main", "pub"), default="main", help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--key", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if not 0 <= args.rt_priority <= 99:
        parser.error(f"--rt-priority must be in 0..99, got {args.rt_priority}")
    if args.role == "pub":
        return _publisher(args)

    import tempfile

    from common.codec import decode
    from common.session import free_tcp_port, loopback_config, open_session

    _set_rt_priority(args.rt_priority)
    port = free_tcp_port()
    latencies: dict[str, list[int]] = {mode: [] for mode in MODES}
    stage_rows: dict[str, dict[str, list[float]]] = {mode: {} for mode in MODES}
    scratch = tempfile.TemporaryDirectory(prefix="bench_transport_")
    with open_session(loopback_config(listen_port=port)) as session:
        for round_index in range(args.rounds):
            got: dict[str, list[int]] = {mode: [] for mode in MODES}
            seen: dict[str, dict[int, tuple[int, int, int]]] = {mode: {} for mode in MODES}
            lock = threading.Lock()

            def on_sample(sample, got=got, seen=seen) -> None:
                entered = time.monotonic_ns()
                data = sample.payload.to_bytes()
                copied = time.monotonic_ns()
                mode = str(sample.key_expr).rsplit("/", 1)[1]
                if mode.startswith("ours"):
                    stamp = decode(data).stamp_ns
                else:
                    stamp = struct.unpack_from("<q", data, 0)[0]
                done = time.monotonic_ns()
                with lock:
                    got[mode].append(done - stamp)
                    seen[mode][stamp] = (entered, copied, done)

            prefix = f"bench/transport/{round_index}"
            stages_out = Path(scratch.name) / f"round{round_index}.json"
            subscribers = [session.declare_subscriber(_key(prefix, mode), on_sample) for mode in MODES]
            command = [sys.executable, __file__, "--role", "pub", "--port", str(port), "--key", prefix,
                       "--count", str(args.count), "--period-ms", str(args.period_ms),
                       "--rt-priority", str(args.rt_priority)]
            command += ["--checksum"] * args.checksum + ["--stages-out", str(stages_out)] * args.stages
            child = subprocess.run(command, cwd=ROOT, timeout=900)
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and sum(map(len, got.values())) < args.count * len(MODES):
                time.sleep(0.01)
            for subscriber in subscribers:
                subscriber.undeclare()
            if child.returncode != 0:
                print(f"publisher failed with {child.returncode}", file=sys.stderr)
                return 1
            for mode in MODES:
                latencies[mode].extend(got[mode][args.warmup:])
            if args.stages:
                sent = json.loads(stages_out.read_text())
                for mode in MODES:
                    with lock:
                        received = dict(seen[mode])
                    for stage, value in _stage_medians(sent[mode][args.warmup:], received).items():
                        stage_rows[mode].setdefault(stage, []).append(value)
    scratch.cleanup()
    results: dict[str, dict] = {
        mode: _summary(values, args.rounds * (args.count - args.warmup)) for mode, values in latencies.items()
    }
    for kind in ("frame", "feature"):
        ours, bare = results[f"ours-{kind}"], results[f"bare-{kind}"]
        if "p50_us" in ours and "p50_us" in bare:
            results[f"overhead-{kind}"] = {
                "p50_ratio": ours["p50_us"] / bare["p50_us"], "p50_extra_us": ours["p50_us"] - bare["p50_us"],
            }
    if args.stages:  # median over rounds of each round's per-stage median
        results["stages"] = {mode: {stage: statistics.median(v) for stage, v in rows.items()}
                             for mode, rows in stage_rows.items()}
    results["config"] = {"count": args.count, "warmup": args.warmup, "period_ms": args.period_ms, "rounds": args.rounds,
                         "rt_priority": args.rt_priority, "checksum": args.checksum}
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for mode in MODES:
            r = results[mode]
            print(f"{mode:13s} n={r['received']:5d}/{r['expected']} p50 {r.get('p50_us', 0):7.1f} µs  "
                  f"p90 {r.get('p90_us', 0):7.1f}  p99 {r.get('p99_us', 0):8.1f}  max {r.get('max_us', 0):9.1f}  "
                  f"stalls>5ms {r.get('stalls_over_5ms', 0)}")
        for kind in ("frame", "feature"):
            o = results.get(f"overhead-{kind}")
            if o:
                print(f"overhead {kind}: p50 ratio {o['p50_ratio']:.3f} ({o['p50_extra_us']:+.1f} µs)")
        for mode, row in results.get("stages", {}).items():
            print(f"stages {mode:13s} " + "  ".join(f"{k[:-3]} {v:6.1f}" for k, v in row.items()) + "  (µs, medians)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
