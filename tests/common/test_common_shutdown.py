"""stop_requests: the first signal is a request, a second stops at once, handlers come back."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from common.shutdown import stop_requests


def test_first_signal_sets_the_request_second_raises_and_handlers_are_restored() -> None:
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with stop_requests() as stop:
        assert not stop.requested
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.signum == signal.SIGTERM  # os.kill runs a pending handler before it returns
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert {s: signal.getsignal(s) for s in before} == before


def test_outside_the_main_thread_nothing_is_installed() -> None:
    seen: list[object] = []

    def body() -> None:
        with stop_requests() as stop:
            seen.append(signal.getsignal(signal.SIGTERM))
            seen.append(stop.requested)

    t = threading.Thread(target=body)
    t.start()
    t.join(timeout=10)
    assert seen == [signal.getsignal(signal.SIGTERM), False]
