"""Linux scheduling knobs that decide timing accuracy on a busy machine (netem release thread, edge loop).

- Timer slack (per thread): how late the kernel may fire a timed wait to batch wake-ups. The
  default 50 us shows up directly as release error; the release thread lowers its own to 1 us.
- SCHED_FIFO (opt-in, `cloudedge netem --rt-priority N`): measured here with other jobs
  keeping both cores busy (load average 6-7), the release error p99 was 28-93 ms under normal
  scheduling and 0.014 ms (with the final spin) under SCHED_FIFO.  It has to cover the whole
  process: every thread that takes the GIL (zenoh callbacks, the release thread) must be
  real-time, otherwise the release thread waits for a GIL holder that ordinary processes have
  preempted.  Threads inherit the policy, so call `enter_realtime` before opening the session.

Both are best effort: they return False (and change nothing) when not permitted or not Linux.
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys

logger = logging.getLogger(__name__)

_PR_SET_TIMERSLACK = 29


def set_thread_timer_slack_ns(slack_ns: int) -> bool:
    """Set the calling thread's timer slack; True when the kernel accepted it."""
    if not sys.platform.startswith("linux") or slack_ns < 1:
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        logger.debug("prctl(PR_SET_TIMERSLACK) unavailable", exc_info=True)
        return False


def enter_realtime(priority: int) -> bool:
    """Put the calling thread (and the threads it creates later) under SCHED_FIFO `priority`.

    Needs CAP_SYS_NICE (root, or `docker run --cap-add SYS_NICE`).  The kernel's RT throttling
    (`/proc/sys/kernel/sched_rt_runtime_us`, 95% by default) still leaves other work some CPU.
    """
    if not 1 <= priority <= 99:
        raise ValueError(f"SCHED_FIFO priority must be in [1, 99], got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        logger.warning("SCHED_FIFO priority %d refused (%s); keeping normal scheduling", priority, exc)
        return False
    return True


def current_policy() -> str:
    """'fifo:<priority>', 'rr:<priority>' or 'other' for the calling thread."""
    try:
        policy = os.sched_getscheduler(0)
        priority = os.sched_getparam(0).sched_priority
    except (OSError, AttributeError):
        return "unknown"
    if policy == getattr(os, "SCHED_FIFO", -1):
        return f"fifo:{priority}"
    if policy == getattr(os, "SCHED_RR", -1):
        return f"rr:{priority}"
    return "other"


def rt_priority_arg(text: str) -> int:
    """argparse `type=` for --rt-priority: an int in [0, 99], 0 meaning normal scheduling."""
    from common.cli_types import bounded

    return bounded(int, 0, 99, note="(0 = off)")(text)
