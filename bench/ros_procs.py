"""Process plumbing of the DDS benchmarks: a free ROS domain of the benchmark's own, child
processes in their own process groups (stopped with SIGINT, then SIGKILL, even on errors),
their logs and their JSON results, and VmRSS sampling.

Every ROS run gets a domain in BENCH_DOMAINS that is locked (``/tmp`` lock file) and in which
no node is seen, plus ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
BENCH_DOMAINS = range(20, 61)
STOP_GRACE = 5.0  # s a child gets after SIGINT before SIGKILL


def _domain_in_use(number: int, listen: float = 0.6) -> bool:
    """Whether a ROS node is seen in domain ``number`` within ``listen`` s."""
    code = (
        "import sys, time, rclpy\n"
        "from rclpy.node import Node\n"
        f"rclpy.init(domain_id={number})\n"
        "n = Node('bench_domain_probe')\n"
        f"end = time.monotonic() + {listen}\n"
        "while time.monotonic() < end:\n"
        "    rclpy.spin_once(n, timeout_sec=0.05)\n"
        "    if [x for x in n.get_node_names() if x != 'bench_domain_probe']:\n"
        "        sys.exit(1)\n"
    )
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    probe = subprocess.run([sys.executable, "-c", code], env=env, timeout=30, check=False)
    return probe.returncode != 0


@contextlib.contextmanager
def claimed_domain() -> Iterator[int]:
    """A ROS domain in BENCH_DOMAINS, locked for the duration and seen empty."""
    start = BENCH_DOMAINS.start + os.getpid() % len(BENCH_DOMAINS)
    order = [*range(start, BENCH_DOMAINS.stop), *range(BENCH_DOMAINS.start, start)]
    for number in order:
        lock = (Path(tempfile.gettempdir()) / f"deva_ros_bench_domain_{number}.lock").open("w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            continue
        if _domain_in_use(number):
            lock.close()
            continue
        try:
            yield number
        finally:
            lock.close()
        return
    raise RuntimeError(f"no free ROS domain in {BENCH_DOMAINS}")


class Procs:
    """Children of one benchmark run in one ROS domain; ``close()`` stops them all."""

    def __init__(self, domain: int, logs: Path) -> None:
        self.logs = logs
        logs.mkdir(parents=True, exist_ok=True)
        self.env = dict(
            os.environ,
            ROS_DOMAIN_ID=str(domain),
            ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
            PYTHONUNBUFFERED="1",
            PYTHONPATH=os.pathsep.join([str(REPO), str(BENCH_DIR)]),
        )
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, cmd: Sequence[str]) -> subprocess.Popen:
        """Start ``cmd`` in its own process group; stdout/stderr to logs/NAME.out/.err;
        DEVA_BENCH_TRACE=logs/NAME.npz for a probe's raw series."""
        with (
            (self.logs / f"{name}.out").open("w") as out,
            (self.logs / f"{name}.err").open("w") as err,
        ):
            proc = subprocess.Popen(
                list(cmd), cwd=REPO, stdout=out, stderr=err,
                env=self.env | {"DEVA_BENCH_TRACE": str(self.logs / f"{name}.npz")},
                stdin=subprocess.DEVNULL, start_new_session=True,
            )  # fmt: skip
        self.procs[name] = proc
        return proc

    def python(self, name: str, *args: str) -> subprocess.Popen:
        return self.start(name, [sys.executable, *args])

    def alive(self) -> None:
        """Raise if a child has died."""
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                raise RuntimeError(f"{name} exited with {proc.returncode}: {self.tail(name)}")

    def tail(self, name: str, lines: int = 6) -> str:
        path = self.logs / f"{name}.err"
        text = path.read_text(errors="replace").splitlines() if path.exists() else []
        return " | ".join(text[-lines:])

    def stop(self, names: Sequence[str] | None = None) -> None:
        """SIGINT each process group, SIGKILL what is left after STOP_GRACE s."""
        chosen = [n for n in (names or list(self.procs)) if n in self.procs]
        for name in chosen:
            _signal_group(self.procs[name], signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE
        for name in chosen:
            proc = self.procs[name]
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait(timeout=10)
            _signal_group(proc, signal.SIGKILL)

    def result(self, name: str) -> dict[str, Any]:
        """The last JSON line a child printed on stdout."""
        lines = (self.logs / f"{name}.out").read_text().strip().splitlines()
        if not lines:
            raise RuntimeError(f"{name} printed no result: {self.tail(name)}")
        return json.loads(lines[-1])

    def close(self) -> None:
        self.stop()


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


@contextlib.contextmanager
def ros_run(logs: Path) -> Iterator[Procs]:
    """A claimed domain and its children, all stopped at the end (also on errors)."""
    with claimed_domain() as domain:
        procs = Procs(domain, logs)
        try:
            yield procs
        finally:
            procs.close()


def vm_rss_kib(pid: int) -> int | None:
    """VmRSS of a process [KiB] (None once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def wait_file(path: Path, timeout: float, procs: Procs) -> None:
    """Wait until ``path`` exists (a child's ready flag)."""
    deadline = time.monotonic() + timeout
    while not path.exists():
        procs.alive()
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path.name} not there after {timeout:g} s")
        time.sleep(0.05)
