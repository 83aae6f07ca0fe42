"""A shutdown that always ends, even when destroying DDS entities deadlocks.

Fast DDS can deadlock while a writer or reader is destroyed (eProsima/Fast-DDS #6193, #6502:
the entity's destructor waits for the participant's event thread, which waits for a lock the
destructor holds; seen here after remote participants were killed). rclpy keeps Python's GIL
through these calls, so while one hangs no Python thread can run. Each teardown step therefore
runs under two watchdogs:

- a Python timer: when the step is over its time and the GIL is free (the step waits in Python
  or in a call that releases the GIL), it writes one line naming the step and ends the process
  with its intended exit status (``os._exit``);
- faulthandler's C thread, which needs no GIL, ``BACKSTOP`` s later: it writes every thread's
  stack to stderr (the hung step is in the main thread's) and ends the process with status 1.

Callers put what must not be lost (a bag's close) in a step before the DDS destruction.
"""

from __future__ import annotations

import faulthandler
import os
import sys
import threading
from collections.abc import Callable
from typing import IO

STEP_LIMIT = 5.0  # s a DDS destruction step may take (normally a few ms)
BACKSTOP = 1.0  # s after a step's limit: faulthandler's stack dump and exit 1
# faulthandler has one watchdog timer, which each step takes over. A process that runs a
# watchdog of its own on it (the test suite's hang guard) sets this to re-arm that one after
# every step; otherwise a step leaves no timer behind.
after_step: Callable[[], None] | None = None


class Teardown:
    """Runs the steps of a process's shutdown in order, each under a time limit.

    ``status`` is the exit status the process ends with if a watchdog fires (its intended
    one: 0 after Ctrl-C). ``stream`` takes the watchdog's line and stack dump (a real file:
    faulthandler writes to its descriptor).
    """

    def __init__(self, prog: str, *, status: int = 0, stream: IO[str] | None = None) -> None:
        self.prog = prog
        self.status = status
        self.stream = stream if stream is not None else _real_stderr()
        self.current = ""  # the step running now ("" between steps)
        self._generation = 0

    def step(self, name: str, fn: Callable[[], object], limit: float = STEP_LIMIT) -> None:
        """Run ``fn`` as the step ``name``; end the process if it has not returned within
        ``limit`` s (see the module docstring). Exceptions of ``fn`` propagate."""
        self._generation += 1
        generation = self._generation
        self.current = name
        timer = threading.Timer(limit, self._expired, args=(name, limit, generation))
        timer.daemon = True
        timer.start()
        faulthandler.dump_traceback_later(limit + BACKSTOP, exit=True, file=self.stream)
        try:
            fn()
        finally:
            faulthandler.cancel_dump_traceback_later()
            timer.cancel()
            self.current = ""
            if after_step is not None:
                after_step()

    def _expired(self, name: str, limit: float, generation: int) -> None:
        if generation != self._generation or self.current != name:
            return  # the step returned just in time
        line = (
            f"{self.prog}: shutdown step '{name}' did not return within {limit:g} s (a known "
            f"Fast DDS teardown deadlock, eProsima/Fast-DDS#6502); exiting with status "
            f"{self.status} without finishing it\n"
        )
        try:
            os.write(self.stream.fileno(), line.encode())
        finally:
            os._exit(self.status)


def _real_stderr() -> IO[str]:
    """sys.stderr if it is backed by a file descriptor, else the process's original one."""
    try:
        sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        return sys.__stderr__ if sys.__stderr__ is not None else sys.stderr
    return sys.stderr
