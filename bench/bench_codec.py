"""Codec cost: encode+decode of a 56×256 fp16 feature and of a 128×128 JPEG frame message.

    .venv/bin/python bench/bench_codec.py [--iterations 5000] [--gap-ms 0] [--checksum] [--json]

Times are per message, µs (median and p99 over single calls, timed with perf_counter_ns).
`--gap-ms 50` sleeps before each call, as a 20 Hz loop does: the cold-cache cost.
`--checksum` encodes with the CRC-32 (`encode(..., checksum=True)`; the default sends none).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from collections.abc import Iterator  # noqa: E402

from common.codec import decode, encode  # noqa: E402
from common.keys import DEFAULT_KEYS, Side  # noqa: E402
from common.messages import Action, Feature, Frame, RobotState, Telemetry  # noqa: E402


def synthetic_jpeg(size: int = 128, seed: int = 0, quality: int = 90) -> bytes:
    """A smooth random image (JPEG size close to a rendered scene: ≈ 5 KB at 128²)."""
    import cv2

    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.integers(0, 255, (size, size, 3), dtype=np.uint8), (9, 9), 3)
    ok, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buffer.tobytes()


def sample_frame(seq: int = 0, stamp_ns: int = 0) -> Frame:
    jpeg = synthetic_jpeg()
    return Frame("robot-0", "ep-0", seq, stamp_ns, jpeg, jpeg, np.zeros(8, np.float32), "put the cube in the box", "pick")


def sample_feature(seq: int = 0, stamp_ns: int = 0, dim: int = 256) -> Feature:
    features = np.random.default_rng(1).standard_normal((56, dim)).astype(np.float16)
    return Feature("robot-0", "ep-0", seq, stamp_ns, seq, stamp_ns, features, "bench", 1000, 2000)


# Synthetic traffic shared by bench_replay.py and bench_recorder.py: each tick of a robot is a
# frame (2 JPEGs + proprio), a feature (56×256 fp16), a robot state, an action chunk and a
# telemetry message, already encoded, with their keys.
class Traffic:
    """Builds the messages of one tick for one robot."""

    def __init__(self, robots: int, *, feature_dim: int = 256) -> None:
        self.robots = [f"robot-{i}" for i in range(robots)]
        self.jpegs = [synthetic_jpeg(seed=i) for i in range(4)]
        self.features = np.random.default_rng(0).standard_normal((56, feature_dim)).astype(np.float16)
        self.actions = np.zeros((8, 7), np.float32)
        self.proprio = np.zeros(8, np.float32)

    def tick(self, robot: str, seq: int, stamp_ns: int, *, feature_age_ns: int = 60_000_000) -> Iterator[tuple[str, bytes]]:
        j = self.jpegs[seq % len(self.jpegs)]
        yield DEFAULT_KEYS.frames(Side.EDGE, robot), encode(
            Frame(robot, "ep-0", seq, stamp_ns, j, j, self.proprio, "put the cube in the box", "pick"))
        yield DEFAULT_KEYS.features(Side.CLOUD, robot), encode(
            Feature(robot, "ep-0", seq, stamp_ns, max(0, seq - 1), max(0, stamp_ns - feature_age_ns), self.features,
                    "bench", 1_000_000, 20_000_000))
        yield DEFAULT_KEYS.state(robot), encode(
            RobotState(robot, "ep-0", seq, stamp_ns, np.zeros(7), np.zeros(7), np.zeros(3), np.array([1.0, 0, 0, 0]), 0.04))
        yield DEFAULT_KEYS.actions(robot), encode(Action(robot, "ep-0", seq, stamp_ns, self.actions, max(0, seq - 1), stamp_ns))
        yield DEFAULT_KEYS.telemetry(robot), encode(
            Telemetry(robot, seq, stamp_ns, "edge", {"feature_age_ms": feature_age_ns / 1e6, "mode": "nominal"}))


def _time_us(fn, iterations: int, gap_s: float = 0.0) -> dict[str, float]:
    for _ in range(min(200, iterations)):
        fn()
    samples = []
    for _ in range(iterations):
        if gap_s:
            time.sleep(gap_s)  # idle like a 20 Hz loop: caches and CPU go cold in between
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    samples.sort()
    return {
        "median_us": statistics.median(samples) / 1e3,
        "p99_us": samples[int(0.99 * (len(samples) - 1))] / 1e3,
        "mean_us": statistics.fmean(samples) / 1e3,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=5000, help="timed calls per case (default: 5000)")
    parser.add_argument("--gap-ms", type=float, default=0.0,
                        help="sleep this long before each timed call (cold-cache cost, as in a paced loop)")
    parser.add_argument("--checksum", action="store_true", help="encode with the CRC-32 (default: none)")
    parser.add_argument("--json", action="store_true", help="print results as JSON")
    args = parser.parse_args()
    gap_s = args.gap_ms / 1e3
    crc = args.checksum
    results: dict[str, dict] = {}
    for name, message in (("feature_56x256_fp16", sample_feature()), ("frame_2x128x128_jpeg", sample_frame())):
        data = encode(message, checksum=crc)
        results[name] = {
            "bytes": len(data),
            "encode": _time_us(lambda m=message: encode(m, checksum=crc), args.iterations, gap_s),
            "decode": _time_us(lambda d=data: decode(d), args.iterations, gap_s),
            "encode_decode": _time_us(lambda m=message: decode(encode(m, checksum=crc)), args.iterations, gap_s),
        }
    results["config"] = {"iterations": args.iterations, "gap_ms": args.gap_ms, "checksum": crc}
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for name, r in results.items():
            if name == "config":
                continue
            print(f"{name} ({r['bytes']} B): encode {r['encode']['median_us']:.1f} µs, decode {r['decode']['median_us']:.1f} µs, "
                  f"encode+decode {r['encode_decode']['median_us']:.1f} µs (p99 {r['encode_decode']['p99_us']:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
