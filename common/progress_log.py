"""Progress as log lines, for long runs started without a progress bar (`--no-progress`, nohup):
at most one line per interval, with the count, this run's rate and an ETA at that rate.  Where items
differ in size (a sweep's 500-step long-suite episodes beside 250-step ones), the caller can give
each item's work and the ETA divides the work left by the rate of work done."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

DEFAULT_INTERVAL_S = 300.0


def format_duration(seconds: float) -> str:
    """'42 s', '1 min 02 s' (under 10 min), '47 min', '2 h 05 min'."""
    if seconds < 59.5:
        return f"{seconds:.0f} s"
    if seconds < 599.5:
        whole = int(round(seconds))
        return f"{whole // 60} min {whole % 60:02d} s"
    minutes = int(round(seconds / 60))
    if minutes < 60:
        return f"{minutes} min"
    return f"{minutes // 60} h {minutes % 60:02d} min"


class ProgressLog:
    """Counts finished items of `total` (`initial` of them done before this run) and logs
    "<what>: done/total (pct %), N this run at R per min, ETA ~ T" on `logger` when `interval_s`
    has passed since the last line (or the start), and once more at the last item.

    With `work_left` (the summed work of the items not yet done, in any unit), each `update`
    names the work it finished and the ETA is work left / work per second of this run, so an
    early run of large items does not inflate it (nor small ones shrink it)."""

    def __init__(self, logger: logging.Logger, what: str, total: int, initial: int = 0,
                 interval_s: float = DEFAULT_INTERVAL_S, clock: Callable[[], float] = time.monotonic,
                 work_left: float | None = None) -> None:
        if total < 0 or not 0 <= initial <= total:
            raise ValueError(f"ProgressLog: need 0 <= initial ({initial}) <= total ({total})")
        if interval_s <= 0:
            raise ValueError(f"ProgressLog: interval_s={interval_s} must be > 0")
        if work_left is not None and work_left < 0:
            raise ValueError(f"ProgressLog: work_left={work_left} must be >= 0")
        self._logger = logger
        self.what = what
        self.total = total
        self.done = initial
        self.ran = 0
        self.interval_s = interval_s
        self._clock = clock
        self._t0 = self._last = clock()
        self.work_left = work_left
        self.work_ran = 0.0

    def update(self, n: int = 1, work: float | None = None) -> str | None:
        """Count `n` more (with `work` done by them, where the log was given `work_left`);
        returns the line logged, if one was."""
        if (work is None) != (self.work_left is None):
            raise ValueError("ProgressLog.update: give work exactly when the log was made with work_left")
        self.done += n
        self.ran += n
        if work is not None and self.work_left is not None:
            self.work_ran += work
            self.work_left = max(0.0, self.work_left - work)
        now = self._clock()
        if now - self._last < self.interval_s and self.done < self.total:
            return None
        self._last = now
        line = self.line(now)
        self._logger.info("%s", line)
        return line

    def line(self, now: float | None = None) -> str:
        now = self._clock() if now is None else now
        elapsed = max(now - self._t0, 1e-9)
        rate = self.ran / elapsed  # per second
        pct = 100.0 * self.done / self.total if self.total else 100.0
        text = f"{self.what}: {self.done}/{self.total} ({pct:.1f} %), {self.ran} this run at {rate * 60:.1f} per min"
        left = self.total - self.done
        if left == 0:
            return text + f", finished in {format_duration(elapsed)}"
        if self.work_left is not None:
            if self.work_ran > 0:
                eta = self.work_left / (self.work_ran / elapsed)
                text += f", ETA ~ {format_duration(eta)} at this rate of work"
        elif rate > 0:
            text += f", ETA ~ {format_duration(left / rate)} at this rate"
        return text
