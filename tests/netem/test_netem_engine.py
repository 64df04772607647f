"""NetemEngine + ReleaseScheduler in real time (no zenoh): timing, order, stats, epochs, logs."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from netem.decision_log import DecisionLog
from netem.delay import ConstantDelay, NormalDelay
from netem.engine import NetemEngine
from netem.profiles import DirectionSpec, Profile, named_profile
from netem.scheduler import ReleaseScheduler
from netem.shaper import DROP_CLOSED, NS_PER_MS, Decision
from runtime_support import wait_until


class Sink:
    """Collects what the engine publishes, with the time it arrived.

    `done` is set from inside the publish call, which the release thread makes *before* it records
    the release in the stats (`NetemEngine._on_release`): wait on the stats' own counts before
    reading them."""

    def __init__(self, expected: int) -> None:
        self.items: list[tuple[object, object, Decision, int]] = []
        self.expected = expected
        self.done = threading.Event()
        self._lock = threading.Lock()

    def __call__(self, target: object, payload: object, decision: Decision) -> None:
        with self._lock:
            self.items.append((target, payload, decision, time.monotonic_ns()))
            if len(self.items) >= self.expected:
                self.done.set()


def test_constant_delay_released_on_time() -> None:
    profile = Profile(name="c30", up=DirectionSpec(delay=ConstantDelay(30.0)))
    sink = Sink(expected=100)
    with NetemEngine(profile, sink, seed=0) as engine:
        for i in range(100):
            engine.submit("up", b"x" * 64, f"key/{i}")
            time.sleep(0.002)
        assert sink.done.wait(5.0)
        assert wait_until(lambda: engine.direction_stats("up").released == 100, 5)
        stats = engine.stats()["epochs"][0]["directions"]["up"]
    achieved = np.array([(t - d.arrival_ns) / NS_PER_MS for _, _, d, t in sink.items])
    assert np.all(achieved >= 30.0)
    assert np.median(achieved) < 32.0  # generous: this 2-core VM is shared by several jobs
    assert [target for target, *_ in sink.items] == [f"key/{i}" for i in range(100)]  # FIFO
    assert stats["received"] == stats["released"] == 100
    assert stats["release_error_ms"]["p50"] < 2.0
    assert stats["ks"]["achieved_tol_1ms"] < 0.3


def test_reorder_releases_by_due_time() -> None:
    profile = Profile(
        name="jitter", up=DirectionSpec(delay=NormalDelay(mean_ms=20.0, jitter_ms=8.0), order="reorder")
    )
    sink = Sink(expected=200)
    with NetemEngine(profile, sink, seed=5) as engine:
        for i in range(200):
            engine.submit("up", i, "k", size_bytes=1)
            time.sleep(0.001)
        assert sink.done.wait(5.0)
        assert wait_until(lambda: engine.direction_stats("up").released == 200, 5)
        stats = engine.stats()["epochs"][0]["directions"]["up"]
    seqs = [d.seq for _, _, d, _ in sink.items]
    assert seqs != sorted(seqs)  # jitter larger than the spacing reorders
    assert stats["reordered"] > 0
    due = [d.due_ns for _, _, d, _ in sink.items]
    # Out-of-due-order releases only happen within a sub-millisecond batch.
    assert all(b >= a - NS_PER_MS for a, b in zip(due, due[1:]))


def test_profile_switch_starts_new_epoch(tmp_path: Path) -> None:
    sink = Sink(expected=20)
    with DecisionLog(tmp_path / "decisions.jsonl") as log:
        with NetemEngine(named_profile("rtt400"), sink, seed=1, decision_log=log) as engine:
            engine.submit("down", b"slow", "k")
            assert engine.set_profile(named_profile("rtt0")) == 1
            for _ in range(19):
                engine.submit("down", b"fast", "k")
            assert sink.done.wait(5.0)
            # the last sample published is the slow one, epoch 0's: wait until it is counted there too
            assert wait_until(lambda: engine.direction_stats("down", 0).released == 1
                              and engine.direction_stats("down", 1).released == 19, 5)
            stats = engine.stats()
    # The rtt0 samples overtake the one still held under rtt400.
    assert [p for _, p, _, _ in sink.items][-1] == b"slow"
    assert stats["profile"] == "rtt0" and stats["epoch"] == 1
    by_epoch = {e["epoch"]: e for e in stats["epochs"]}
    assert by_epoch[0]["directions"]["down"]["released"] == 1
    assert by_epoch[1]["directions"]["down"]["released"] == 19
    lines = [json.loads(line) for line in (tmp_path / "decisions.jsonl").read_text().splitlines()]
    assert len(lines) == 20 and {line["epoch"] for line in lines} == {0, 1}
    assert all(line["released_ns"] >= line["due_ns"] for line in lines)


def test_close_discards_held_samples_as_closed() -> None:
    sink = Sink(expected=1)
    engine = NetemEngine(named_profile("rtt1000"), sink, seed=0)
    decisions = [engine.submit("up", b"x", "k") for _ in range(3)]
    engine.close()
    assert not sink.items
    assert all(d.dropped == DROP_CLOSED for d in decisions)
    up = engine.stats()["epochs"][0]["directions"]["up"]
    assert up["dropped"]["closed"] == 3 and up["pending"] == 0


def test_scheduler_survives_a_failing_release() -> None:
    calls: list[int] = []

    def release(decision: Decision, payload: object) -> None:
        calls.append(decision.seq)
        if decision.seq == 0:
            raise RuntimeError("publisher failed")

    with ReleaseScheduler(release) as scheduler:
        now = time.monotonic_ns()
        for seq in range(3):
            scheduler.submit(Decision("up", seq, 1, now, 0, now + seq * NS_PER_MS, None, 0), None)
        deadline = time.monotonic() + 2.0
        while len(calls) < 3 and time.monotonic() < deadline:
            time.sleep(0.005)
    assert calls == [0, 1, 2] and scheduler.release_failures == 1


def test_pending_limit_is_per_direction_and_counted() -> None:
    spec = DirectionSpec(delay=ConstantDelay(1000.0), max_pending=3)
    engine = NetemEngine(Profile(name="held", up=spec, down=spec), Sink(expected=1), seed=0)
    try:
        up = [engine.submit("up", b"x", "k").dropped for _ in range(5)]
        down = engine.submit("down", b"x", "k").dropped
        stats = engine.stats()["epochs"][0]["directions"]
    finally:
        engine.close()
    assert up == [None, None, None, "pending_overflow", "pending_overflow"] and down is None
    assert stats["up"]["dropped"]["pending_overflow"] == 2 and stats["up"]["pending"] == 3
