"""The suite's last line of defence against a hang that no Python code can interrupt.

pytest-timeout (signal method) fails a test whose Python code hangs. A hang inside a C call
that keeps the GIL, such as a Fast DDS deadlock while rclpy destroys a node
(deva_ros.nodes.teardown), cannot be interrupted that way: no signal handler and no Python
thread runs again. faulthandler's C watchdog needs no GIL: armed per test (conftest.py) and
tighter around the harness's own DDS teardown (``within``), it writes the test's id and every
thread's stack to ``HANG_LOG`` and ends the run with status 1 (a pytest-xdist worker: its own
log, ``out/test-hang-gw0.log``, ...; the worker ends and xdist reports its test as failed).
``SIGUSR1`` writes the stacks there too, without ending the run (``.ci/run`` sends it to a run
over its time limit).
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")  # "gw0", ... in an xdist worker
_LOG_NAME = f"test-hang-{_WORKER}.log" if _WORKER else "test-hang.log"
HANG_LOG = Path(__file__).resolve().parent.parent / "out" / _LOG_NAME


class _Guard:
    """faulthandler's single watchdog, shared by a test's bound and its steps' bounds."""

    def __init__(self) -> None:
        self._log: IO[str] | None = None
        self.deadline: float | None = None  # time.monotonic() of the test's bound
        self.what = ""

    @property
    def log(self) -> IO[str]:
        if self._log is None:
            HANG_LOG.parent.mkdir(parents=True, exist_ok=True)
            self._log = HANG_LOG.open("w", encoding="utf-8")
        return self._log

    def rearm(self, seconds: float, what: str) -> None:
        self.log.seek(0)
        self.log.truncate()
        self.log.write(f"hung: {what} (no progress for {seconds:.0f} s); stacks follow\n")
        self.log.flush()
        faulthandler.dump_traceback_later(max(seconds, 0.1), exit=True, file=self.log)

    def left(self) -> float | None:
        return None if self.deadline is None else self.deadline - time.monotonic()


_GUARD = _Guard()


def install() -> None:
    """SIGUSR1: every thread's stack into HANG_LOG (the run goes on). A node's shutdown step
    in this process (deva_ros.nodes.teardown) takes faulthandler's one timer over; the
    test's bound is re-armed after it."""
    from deva_ros.nodes import teardown

    faulthandler.register(signal.SIGUSR1, file=_GUARD.log, all_threads=True)
    teardown.after_step = _resume


def _resume() -> None:
    """Re-arm the test's bound, if one is armed, with what is left of it."""
    left = _GUARD.left()
    if left is not None:
        _GUARD.rearm(left, _GUARD.what)


def arm(seconds: float, what: str) -> None:
    """End the run with the stacks in HANG_LOG unless ``disarm`` comes within ``seconds``."""
    _GUARD.deadline, _GUARD.what = time.monotonic() + seconds, what
    _GUARD.rearm(seconds, what)


def disarm() -> None:
    faulthandler.cancel_dump_traceback_later()
    _GUARD.deadline = None


@contextlib.contextmanager
def within(seconds: float, step: str) -> Iterator[None]:
    """A tighter bound for one step: ``seconds``, or what is left of the test's bound."""
    left = _GUARD.left()
    _GUARD.rearm(seconds if left is None else min(seconds, left), f"{_GUARD.what}: {step}")
    try:
        yield
    finally:
        left = _GUARD.left()
        if left is None:
            faulthandler.cancel_dump_traceback_later()
        else:
            _GUARD.rearm(left, _GUARD.what)
