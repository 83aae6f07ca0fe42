"""Chunks of a sweep on a Dask cluster: a local one by default, any scheduler unchanged.

The local cluster has one single-threaded worker process per core (``--workers N``), on
127.0.0.1, without dashboards; ``--scheduler tcp://HOST:PORT`` connects to an existing one
(``dask scheduler`` / ``dask worker``, dask-jobqueue, Kubernetes: the workers need deva_ros
installed). One chunk is one task. A worker that dies while running a chunk costs nothing
but time: the scheduler gives the task to another worker (up to Dask's
``distributed.scheduler.allowed-failures``, default 3 deaths per task). Every call to the
cluster is bounded in time; a cluster without any worker for ``WORKER_TIMEOUT`` fails the
sweep instead of waiting forever.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from deva_ros.errors import ConfigError, DevaError
from deva_ros.scenarios import ClosedLoopScenario
from deva_ros.sweep.chunk import ChunkResult, run_chunk

if TYPE_CHECKING:  # (distributed is imported where a cluster is made: it takes ~1 s)
    from distributed import Client

CONNECT_TIMEOUT = 30.0  # s, to reach the scheduler / start the local cluster
WORKER_TIMEOUT = 120.0  # s without any worker before the sweep fails
POLL = 0.5  # s between checks while chunks run
CLOSE_TIMEOUT = 20.0  # s to close the client / the local cluster
# The environment of the local cluster's worker processes: one thread each (numba included).
# Dask's default also sets MALLOC_TRIM_THRESHOLD_=65536, which made the batch path's many
# temporary arrays cost 15-20 % more CPU (3.5x the page faults, measured on a 2500-member
# chunk): left at the C library's default here.
WORKER_ENV = dict.fromkeys(
    ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"), 1
)
ADDRESS = re.compile(r"^(tcp|tls)://[^\s:/]+:\d{1,5}$")
DASK_CONFIG = {  # bound every message to the cluster; no dashboard dependency
    "distributed.comm.timeouts.connect": f"{CONNECT_TIMEOUT:g}s",
    "distributed.comm.timeouts.tcp": "60s",
}


class SweepError(DevaError, RuntimeError):
    """The cluster failed the sweep (unreachable, no workers, a chunk raised)."""


def check_address(address: str) -> str:
    """``tcp://HOST:PORT`` (or ``tls://``); ConfigError otherwise."""
    if not ADDRESS.match(address):
        raise ConfigError(f"--scheduler: expected tcp://HOST:PORT, got {address!r}")
    return address


def local_workers() -> int:
    """One worker per core this process may use."""
    return len(os.sched_getaffinity(0))


@dataclass(frozen=True)
class Cluster:
    """Where the chunks run: ``client`` (a distributed.Client) and what it is."""

    client: Client
    description: str  # "local cluster, 2 workers" / "tcp://host:8786"
    threads: int  # worker threads at connection time


@contextlib.contextmanager
def connect(scheduler: str | None, workers: int | None) -> Iterator[Cluster]:
    """A client of the scheduler at ``scheduler``, else of a new local cluster with
    ``workers`` single-threaded worker processes (default: one per core); closed (and the
    local cluster stopped) on exit, also on KeyboardInterrupt."""
    import dask
    from distributed import Client, LocalCluster

    with dask.config.set(DASK_CONFIG):
        cluster = None
        try:
            if scheduler is not None:
                client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT:g}s")
                description = scheduler
            else:
                n = workers or local_workers()
                with dask.config.set({"distributed.nanny.pre-spawn-environ": WORKER_ENV}):
                    cluster = LocalCluster(
                        n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,
                        preload=["deva_ros.sweep.worker_setup"],
                    )  # fmt: skip
                client = Client(cluster, timeout=f"{CONNECT_TIMEOUT:g}s")
                description = f"local cluster, {n} worker{'s' * (n != 1)}"
        except (OSError, TimeoutError, RuntimeError) as err:  # RuntimeError: a nanny failed
            if cluster is not None:
                cluster.close(timeout=CLOSE_TIMEOUT)
            where = scheduler or "the local cluster"
            raise SweepError(f"cannot reach {where}: {err}") from err
        try:
            try:
                client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
            except TimeoutError as err:
                msg = f"{description}: no worker within {WORKER_TIMEOUT:g} s"
                raise SweepError(msg) from err
            yield Cluster(client, description, sum(client.nthreads().values()))
        finally:
            with contextlib.suppress(Exception):
                client.close(timeout=CLOSE_TIMEOUT)
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close(timeout=CLOSE_TIMEOUT)


@contextlib.contextmanager
def interrupts_between_waits() -> Iterator[threading.Event]:
    """In the main thread, Ctrl-C and SIGTERM only set the event while the chunks run; the
    loop raises KeyboardInterrupt between two waits. A KeyboardInterrupt raised inside
    distributed's ``sync`` before its coroutine has started makes the loop thread log a
    NameError traceback (distributed 2026.8 ``utils.sync``: ``cancel`` reads ``future``
    before it is assigned; ci53). Elsewhere (not the main thread) nothing changes."""
    event = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield event
        return

    def handler(signum: int, frame: object) -> None:
        event.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield event
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def run_chunks(
    cluster: Cluster,
    jobs: Mapping[int, Sequence[ClosedLoopScenario]],
    record_every: int,
    on_result: Callable[[int, ChunkResult], None],
) -> None:
    """Run every chunk of ``jobs`` (index -> members) as one task; ``on_result(index,
    result)`` as each finishes, in the order they finish. Raises SweepError when a chunk
    fails, the cluster has no worker for WORKER_TIMEOUT or the scheduler is lost;
    KeyboardInterrupt passes through (the tasks are cancelled)."""
    from distributed import wait

    client = cluster.client
    token = uuid.uuid4().hex[:8]
    futures = {}
    for i, members in jobs.items():
        key = f"sweep-chunk-{i:05d}-{token}"
        futures[client.submit(run_chunk, members, record_every, key=key, pure=False)] = i
    pending = set(futures)
    last_worker = time.monotonic()
    try:
        with interrupts_between_waits() as interrupted:
            while pending and not interrupted.is_set():
                try:
                    done, pending = wait(pending, timeout=POLL, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    if client.nthreads():
                        last_worker = time.monotonic()
                    elif time.monotonic() - last_worker > WORKER_TIMEOUT:
                        msg = f"{cluster.description}: no worker for {WORKER_TIMEOUT:g} s"
                        raise SweepError(msg) from None
                    continue
                for future in done:
                    index = futures[future]
                    if future.status == "error":
                        error = future.exception(timeout=CLOSE_TIMEOUT)
                        raise SweepError(f"chunk {index}: {type(error).__name__}: {error}")
                    if future.status != "finished":
                        raise SweepError(f"chunk {index}: {future.status} by the cluster")
                    on_result(index, future.result(timeout=CLOSE_TIMEOUT))
                    future.release()
            if interrupted.is_set():  # (Ctrl-C or SIGTERM: here, between waits)
                raise KeyboardInterrupt
    except OSError as err:  # CommClosedError and friends: the scheduler went away
        raise SweepError(f"{cluster.description}: lost the scheduler ({err})") from err
    finally:
        if pending:
            with contextlib.suppress(Exception):
                client.cancel(list(pending))
