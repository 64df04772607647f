"""Clean shutdown of long-running commands on SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

logger = logging.getLogger(__name__)


def stop_event_on_signals() -> threading.Event:
    """An event set by SIGINT/SIGTERM, so a command can finish its files before exiting.

    Call from the main thread of an entry point (signal handlers can only be installed there).
    """
    stop = threading.Event()

    def handler(signum: int, _frame: Any) -> None:
        logger.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def wait_for_stop(stop: threading.Event, poll_s: float = 0.5) -> None:
    """Block the main thread until `stop` is set, waking every `poll_s`.

    An untimed `stop.wait()` can sleep through SIGINT: with zenoh's threads running, the kernel may
    deliver the signal to one of them, the main thread's wait is never interrupted, and the Python
    handler (which only runs on the main thread) waits with it — seen with a TLS router in 1 of 10
    starts. A timed wait returns to the interpreter, which runs the pending handler."""
    while not stop.wait(poll_s):
        pass


@dataclass
class StopRequest:
    """Set by `stop_requests`: the first SIGINT/SIGTERM's number, or None while none came."""

    signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None


@contextmanager
def stop_requests() -> Iterator[StopRequest]:
    """Within the block, the first SIGINT/SIGTERM only sets the yielded request, so a loop can
    stop at its next safe point (a training step's end) and save; a second one raises
    KeyboardInterrupt at once.  The previous handlers come back after the block.  Outside the
    main thread (where handlers cannot be installed) signals keep their handlers and the request
    stays unset."""
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handler(signum: int, _frame: Any) -> None:
        if request.signum is not None:
            raise KeyboardInterrupt
        request.signum = signum
        logger.warning("received %s: stopping at the next safe point (again to stop at once)",
                       signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield request
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
