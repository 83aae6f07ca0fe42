"""Preload of the local cluster's workers (``distributed`` calls ``dask_setup``).

A Ctrl-C on the terminal reaches every process of the foreground group; the sweep's own
process stops the cluster, so its workers ignore SIGINT instead of dying mid-task with a
traceback each.
"""

from __future__ import annotations

import signal
import threading


def dask_setup(worker: object) -> None:
    """Ignore SIGINT in this worker process (signals can only be set in the main thread)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
