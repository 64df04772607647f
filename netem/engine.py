"""The zenoh-free heart of the proxy: shapers + release scheduler + stats, per direction.

`NetemEngine.submit` is what a transport callback calls for each sample: it decides the
sample's fate (a `DirectionShaper`), holds it in the `ReleaseScheduler`, and the scheduler's
thread later calls `publish(target, payload, decision)`.  A runtime profile change starts a
new *epoch*: fresh shapers (seeded from seed and epoch) and fresh stats; samples already held
keep the due time they were given.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from netem.decision_log import DecisionLog
from netem.profiles import DIRECTIONS, Profile
from netem.scheduler import ReleaseScheduler
from netem.shaper import Decision, DirectionShaper
from netem.stats import DirectionStats

logger = logging.getLogger(__name__)

PublishFn = Callable[[Any, Any, Decision], None]


class NetemEngine:
    """Shapes and releases samples of both directions under a (switchable) `Profile`."""

    def __init__(
        self,
        profile: Profile,
        publish: PublishFn,
        *,
        seed: int = 0,
        spin_ns: int = 200_000,
        decision_log: DecisionLog | None = None,
        history_epochs: int = 8,
    ) -> None:
        self.seed = seed
        self._publish = publish
        self._log = decision_log
        self._lock = threading.Lock()
        self._history_epochs = history_epochs
        self._epoch = -1
        self._profiles: dict[int, Profile] = {}
        self._shapers: dict[str, DirectionShaper] = {}
        self._stats: dict[int, dict[str, DirectionStats]] = {}
        self._scheduler = ReleaseScheduler(self._on_release, spin_ns=spin_ns, discard=self._on_discard)
        self.set_profile(profile)

    # -- profile ---------------------------------------------------------------------------
    @property
    def profile(self) -> Profile:
        with self._lock:
            return self._profiles[self._epoch]

    @property
    def epoch(self) -> int:
        return self._epoch

    def set_profile(self, profile: Profile) -> int:
        """Switch profile for samples arriving from now on; returns the new epoch number."""
        with self._lock:
            epoch = self._epoch + 1
            self._shapers = {
                d: DirectionShaper(d, profile.direction(d), seed=self.seed, epoch=epoch) for d in DIRECTIONS
            }
            self._stats[epoch] = {d: DirectionStats(d, profile.direction(d).delay, epoch) for d in DIRECTIONS}
            self._profiles[epoch] = profile
            for old in [e for e in self._stats if e <= epoch - self._history_epochs]:
                del self._stats[old]
                del self._profiles[old]
            self._epoch = epoch
        logger.info("netem profile %r active (epoch %d)", profile.name, epoch)
        return epoch

    # -- data path -------------------------------------------------------------------------
    def submit(
        self,
        direction: str,
        payload: Any,
        target: Any,
        *,
        size_bytes: int | None = None,
        arrival_ns: int | None = None,
        key: str | None = None,
        msg_seq: int | None = None,
    ) -> Decision:
        """Decide and hold one sample; returns the decision (dropped or scheduled)."""
        if arrival_ns is None:
            arrival_ns = time.monotonic_ns()
        size = len(payload) if size_bytes is None else size_bytes
        with self._lock:
            shaper = self._shapers[direction]
            stats = self._stats[shaper.epoch][direction]
            decision = shaper.admit(size, arrival_ns, pending=stats.pending())
            decision.key = key
            decision.msg_seq = msg_seq
            stats.record_arrival(decision)
            if decision.dropped is None:
                self._scheduler.submit(decision, (target, payload, stats))
        if decision.dropped is not None and self._log is not None:
            self._log.write(decision)
        return decision

    def _on_release(self, decision: Decision, held: Any) -> None:
        target, payload, stats = held
        try:
            self._publish(target, payload, decision)
        finally:
            stats.record_release(decision)
            if self._log is not None:
                self._log.write(decision)

    def _on_discard(self, decision: Decision, held: Any) -> None:
        held[2].record_discard(decision)
        if self._log is not None:
            self._log.write(decision)

    @property
    def pending(self) -> int:
        return self._scheduler.pending

    def direction_stats(self, direction: str, epoch: int | None = None) -> DirectionStats:
        """The live tally of one direction in one kept epoch (default: the current one)."""
        with self._lock:
            return self._stats[self._epoch if epoch is None else epoch][direction]

    # -- reporting -------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """JSON-ready: the active profile and per-direction figures of each kept epoch.

        A release is counted once its publish has returned, so code called from inside the publish
        (a subscriber on the same session) sees the count one behind."""
        with self._lock:
            epochs = sorted(self._stats)
            snapshot = {e: (self._profiles[e], self._stats[e]) for e in epochs}
            current = self._epoch
        return {
            "seed": self.seed,
            "epoch": current,
            "profile": snapshot[current][0].name,
            "spin_us": self._scheduler.spin_ns / 1000,
            "release_thread_policy": self._scheduler.policy,
            "timer_slack_1us": self._scheduler.timer_slack_set,
            "pending": self._scheduler.pending,
            "release_failures": self._scheduler.release_failures,
            "epochs": [
                {
                    "epoch": e,
                    "profile": snapshot[e][0].to_dict(),
                    "directions": {d: s.summary() for d, s in snapshot[e][1].items()},
                }
                for e in epochs
            ],
        }

    def close(self, *, flush: bool = False) -> None:
        """Stop releasing; held samples are released now (`flush`) or counted as 'closed'."""
        self._scheduler.close(flush=flush)

    def __enter__(self) -> "NetemEngine":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
