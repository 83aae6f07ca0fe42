"""Process plumbing of the DDS benchmarks on deva_ros.processes (as bringup's and the tests'):
a free ROS domain of the benchmark's own (BENCH_DOMAINS), child processes in their own
process groups (stopped with SIGINT, then SIGKILL, even on errors), their logs and their JSON
results.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from subprocess import Popen
from typing import Any

from deva_ros.processes import Domains, Processes, node_env

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
BENCH_DOMAINS = range(20, 61)
STOP_GRACE = 5.0  # s a child gets after SIGINT before SIGKILL
_DOMAINS = Domains(BENCH_DOMAINS, BENCH_DOMAINS.start + os.getpid() % len(BENCH_DOMAINS), "bench")


@contextlib.contextmanager
def claimed_domain() -> Iterator[int]:
    """A ROS domain in BENCH_DOMAINS, locked for the duration and seen empty."""
    with _DOMAINS.claim() as claim:
        yield claim.number


class Procs(Processes):
    """Children of one benchmark run in one ROS domain (the repo and bench/ on their
    PYTHONPATH); ``close()`` stops them all."""

    def __init__(self, domain: int, logs: Path) -> None:
        path = os.pathsep.join([str(REPO), str(BENCH_DIR)])
        super().__init__(logs, node_env(domain) | {"PYTHONPATH": path}, cwd=REPO)

    def start(
        self, name: str, cmd: Sequence[str], *, env: Mapping[str, str] | None = None
    ) -> Popen[bytes]:
        """Start ``cmd``; stdout/stderr to logs/NAME.out/.err; DEVA_BENCH_TRACE=logs/NAME.npz
        for a probe's raw series."""
        trace = {"DEVA_BENCH_TRACE": str(self.logs / f"{name}.npz")}
        return super().start(name, cmd, env={**(self.env if env is None else env), **trace})

    def python(self, name: str, *args: str) -> Popen[bytes]:
        return self.start(name, [sys.executable, *args])

    def alive(self) -> None:
        """Raise if a child has died."""
        for name, code in self.exited().items():
            raise RuntimeError(f"{name} exited with {code}:{self.log_tail(name, 6)}")

    def stop(
        self,
        names: Iterable[str] | None = None,
        *,
        grace: float = STOP_GRACE,
        on_kill: Callable[[str], None] | None = None,
    ) -> dict[str, int]:
        return super().stop(names, grace=grace, on_kill=on_kill)

    def result(self, name: str) -> dict[str, Any]:
        """The last JSON line a child printed on stdout."""
        lines = (self.logs / f"{name}.out").read_text().strip().splitlines()
        if not lines:
            raise RuntimeError(f"{name} printed no result:{self.log_tail(name, 6)}")
        return json.loads(lines[-1])

    def close(self) -> None:
        self.stop()


@contextlib.contextmanager
def ros_run(logs: Path) -> Iterator[Procs]:
    """A claimed domain and its children, all stopped at the end (also on errors)."""
    with claimed_domain() as domain:
        procs = Procs(domain, logs)
        try:
            yield procs
        finally:
            procs.close()
