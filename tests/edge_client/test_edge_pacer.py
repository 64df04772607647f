"""Deadline pacer: deadlines advance by the period, overruns skip ahead and are counted."""

from __future__ import annotations

import pytest

from edge_client.errors import EdgeConfigError
from edge_client.pacer import DeadlinePacer


class FakeClock:
    """A clock that only moves when the code under test sleeps or the test advances it."""

    def __init__(self) -> None:
        self.now_ns = 1_000_000_000

    def __call__(self) -> int:
        return self.now_ns

    def sleep_until(self, deadline_ns: int) -> None:
        self.now_ns = max(self.now_ns, deadline_ns)

    def advance_ms(self, ms: float) -> None:
        self.now_ns += int(ms * 1e6)


def test_deadlines_are_previous_deadline_plus_period() -> None:
    clock = FakeClock()
    pacer = DeadlinePacer(50_000_000, clock_ns=clock, sleep_until=clock.sleep_until)
    first = pacer.wait()
    deadlines = [first.deadline_ns]
    for work_ms in (10, 49, 0, 30):
        clock.advance_ms(work_ms)  # tick work that fits inside the period
        deadlines.append(pacer.wait().deadline_ns)
    assert [b - a for a, b in zip(deadlines, deadlines[1:])] == [50_000_000] * 4
    assert pacer.overruns == 0


def test_overrun_skips_missed_ticks_and_counts() -> None:
    clock = FakeClock()
    pacer = DeadlinePacer(50_000_000, clock_ns=clock, sleep_until=clock.sleep_until)
    t0 = pacer.wait()
    clock.advance_ms(130)  # overran by more than two periods
    t1 = pacer.wait()
    assert pacer.overruns == 1
    assert t1.skipped == 1
    # re-anchored on the grid: t0 + 2 periods (100 ms) is the latest grid point <= now
    assert t1.deadline_ns == t0.deadline_ns + 100_000_000
    t2 = pacer.wait()
    assert t2.deadline_ns == t0.deadline_ns + 150_000_000
    assert t2.late_ns == 0


def test_real_clock_ticks_never_start_early_and_stay_on_the_grid() -> None:
    # Invariants of the real clock that hold however loaded the machine is (a mean-period bound
    # does not: under a parallel evaluation it measured 12 ms against 5): every tick starts at or
    # after its deadline, and every deadline is the first one plus a whole number of periods,
    # that number being the ticks so far plus the periods skipped.
    period_ns = 5_000_000
    pacer = DeadlinePacer(period_ns)
    ticks = [pacer.wait() for _ in range(20)]
    d0 = ticks[0].deadline_ns
    skipped = 0
    for t in ticks:
        skipped += t.skipped
        assert t.start_ns >= t.deadline_ns and t.late_ns == t.start_ns - t.deadline_ns
        assert t.deadline_ns - d0 == (t.index + skipped) * period_ns
    assert pacer.overruns == sum(1 for t in ticks if t.skipped)
    # 19 periods at least separate the first and last start, never fewer
    assert ticks[-1].start_ns - ticks[0].start_ns >= 19 * period_ns - (ticks[0].late_ns)


def test_bad_period_rejected() -> None:
    with pytest.raises(EdgeConfigError, match="period_ns"):
        DeadlinePacer(0)
