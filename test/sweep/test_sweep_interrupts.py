"""Ctrl-C and SIGTERM while a sweep's chunks run (sweep/engine.py): held until the loop is
between two waits, so that no KeyboardInterrupt lands inside distributed's ``sync``."""

from __future__ import annotations

import os
import signal
import threading

from deva_ros.sweep.engine import interrupts_between_waits


def test_signals_only_set_the_event_and_the_handlers_come_back() -> None:
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in (signal.SIGINT, signal.SIGTERM):
        with interrupts_between_waits() as interrupted:
            assert not interrupted.is_set()
            os.kill(os.getpid(), sig)  # no KeyboardInterrupt here
            assert interrupted.wait(5.0)
        assert {s: signal.getsignal(s) for s in before} == before


def test_outside_the_main_thread_nothing_changes() -> None:
    seen: list[object] = []

    def body() -> None:
        with interrupts_between_waits() as interrupted:
            seen.extend([signal.getsignal(signal.SIGINT), interrupted.is_set()])

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(10.0)
    assert seen == [signal.getsignal(signal.SIGINT), False]
