"""Progress log lines for runs without a bar: rate-limited, with count, rate and ETA."""

from __future__ import annotations

import logging

import pytest

from common.progress_log import ProgressLog, format_duration


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_lines_come_at_most_once_per_interval_and_at_the_end(caplog) -> None:
    clock = _Clock()
    log = ProgressLog(logging.getLogger("test.progress"), "sweep", total=10, initial=4, interval_s=60, clock=clock)
    with caplog.at_level(logging.INFO, logger="test.progress"):
        clock.t += 30
        assert log.update() is None  # 30 s < 60 s
        clock.t += 30
        line = log.update()  # 60 s in, 2 run: 2 per min, 4 left → 2 min
        assert line == "sweep: 6/10 (60.0 %), 2 this run at 2.0 per min, ETA ~ 2 min 00 s at this rate"
        clock.t += 1
        assert log.update() is None
        clock.t += 1
        assert log.update(3) is not None and log.done == 10  # the last item always logs
    assert [r.getMessage() for r in caplog.records][-1].endswith("finished in 1 min 02 s")
    assert len(caplog.records) == 2


def test_bad_arguments_and_durations() -> None:
    with pytest.raises(ValueError, match="initial"):
        ProgressLog(logging.getLogger("x"), "x", total=3, initial=4)
    with pytest.raises(ValueError, match="interval_s"):
        ProgressLog(logging.getLogger("x"), "x", total=3, interval_s=0)
    assert ([format_duration(s) for s in (42, 62, 420, 2830, 7500)]
            == ["42 s", "1 min 02 s", "7 min 00 s", "47 min", "2 h 05 min"])


def test_eta_by_work_divides_the_work_left_by_this_runs_rate_of_work() -> None:
    clock = _Clock()
    # 4 items: two large (500 each) done first, two small (250 each) left
    log = ProgressLog(logging.getLogger("test.progress"), "sweep", total=4, interval_s=1, clock=clock,
                      work_left=1500.0)
    clock.t += 100
    line = log.update(work=500.0)  # 500 work per 100 s; 1000 left → 200 s (a count-rate ETA says 300 s)
    assert line == "sweep: 1/4 (25.0 %), 1 this run at 0.6 per min, ETA ~ 3 min 20 s at this rate of work"
    clock.t += 100
    assert log.update(work=500.0).endswith("ETA ~ 1 min 40 s at this rate of work")  # 500 left at 5 per s
    with pytest.raises(ValueError, match="work"):
        log.update()  # a weighted log needs each item's work
    with pytest.raises(ValueError, match="work"):
        ProgressLog(logging.getLogger("x"), "x", total=3).update(work=1.0)
    with pytest.raises(ValueError, match="work_left"):
        ProgressLog(logging.getLogger("x"), "x", total=3, work_left=-1.0)
