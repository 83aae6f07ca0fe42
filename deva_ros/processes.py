"""Node processes: started in a process group of their own that ends with this process,
isolated (a ROS domain, localhost discovery), logged to files, watched, and stopped in order
(SIGINT, a bounded wait, SIGKILL of the group); a free ROS domain claimed (a lock file, and no
node heard in it); a process's sizes from /proc.

bringup, the multi-process tests (test/ros_harness.py) and the DDS benchmarks
(bench/ros_procs.py) start and stop their processes with it. ROS-free at import: rclpy is
imported only to listen for the nodes of a domain (``nodes_in_domain``).
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import itertools
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

from deva_ros.errors import ProcessError

PR_SET_PDEATHSIG = 1  # prctl option (linux/prctl.h)
# libc, opened once here: the children's pre-exec code then opens nothing after the fork
_LIBC = ctypes.CDLL(None, use_errno=True)
_LIBC.signal.restype = ctypes.c_void_p
_LIBC.signal.argtypes = (ctypes.c_int, ctypes.c_void_p)


def node_env(
    domain: int | None = None, *, base: Mapping[str, str] | None = None, localhost: bool = True
) -> dict[str, str]:
    """The environment of a child: ``base`` (default this process's) with ROS_DOMAIN_ID =
    ``domain`` (None: as in ``base``), ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (``localhost``;
    else as in ``base``) and unbuffered Python output (its log is complete when it dies)."""
    env = dict(os.environ if base is None else base, PYTHONUNBUFFERED="1")
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    if localhost:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def node_command(kind: str, *ros_args: str) -> list[str]:
    """``python -m deva_ros.nodes.KIND_node --ros-args ROS_ARGS...`` (this interpreter)."""
    return [sys.executable, "-m", f"deva_ros.nodes.{kind}_node", "--ros-args", *ros_args]


def die_with_parent() -> None:
    """In a child, before exec (``preexec_fn``): SIGTERM when its parent dies, even by
    SIGKILL (Linux PR_SET_PDEATHSIG; strictly, when the thread that started it ends: start
    nodes from a thread that lives as long as they should): no node outlives its starter."""
    _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _in_child() -> None:
    """In a child, before exec (``preexec_fn``): ``die_with_parent``, and SIGINT back to its
    default action. A process started with SIGINT ignored (a background job of a
    non-interactive shell, as CI runs the suite) passes that on through exec, and its
    children would not stop on ``stop``'s SIGINT. (libc's signal(): Python's signal module
    may be used only in the main thread, and Popen may be called from another.)"""
    _LIBC.signal(signal.SIGINT, None)  # SIG_DFL
    die_with_parent()


def signal_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    """Send ``sig`` to the process group ``proc`` leads (nothing if it is gone)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


class Processes:
    """Named child processes, each in a session (process group) of its own that ends with this
    process, SIGINT at its default action, stdin from /dev/null; output to ``logs``/NAME.out
    and NAME.err, or with ``joined`` both to NAME.log."""

    def __init__(
        self,
        logs: Path,
        env: Mapping[str, str] | None = None,
        *,
        cwd: Path | None = None,
        joined: bool = False,
    ) -> None:
        self.logs = logs
        logs.mkdir(parents=True, exist_ok=True)
        self.env = dict(node_env() if env is None else env)
        self.cwd = cwd
        self.joined = joined
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def log_paths(self, name: str) -> tuple[Path, ...]:
        """The log files of ``name``: (NAME.err, NAME.out), or (NAME.log,) when joined."""
        if self.joined:
            return (self.logs / f"{name}.log",)
        return (self.logs / f"{name}.err", self.logs / f"{name}.out")

    def start(
        self, name: str, cmd: Sequence[str], *, env: Mapping[str, str] | None = None
    ) -> subprocess.Popen[bytes]:
        """Start ``cmd`` as ``name`` (environment ``env``, default ``self.env``)."""
        paths = self.log_paths(name)
        with contextlib.ExitStack() as files:  # (the child has its own descriptors)
            streams = [files.enter_context(p.open("wb")) for p in paths]
            proc = subprocess.Popen(
                list(cmd), cwd=self.cwd, env=dict(self.env if env is None else env),
                stdin=subprocess.DEVNULL, stdout=streams[-1],
                stderr=subprocess.STDOUT if self.joined else streams[0],
                start_new_session=True, preexec_fn=_in_child,
            )  # fmt: skip
        self.procs[name] = proc
        return proc

    def exited(self, names: Iterable[str] | None = None) -> dict[str, int]:
        """The exit statuses of the processes (of ``names``) that have exited."""
        chosen = self.procs if names is None else names
        codes = {n: self.procs[n].poll() for n in chosen if n in self.procs}
        return {n: code for n, code in codes.items() if code is not None}

    def log_tail(self, name: str, lines: int = 8) -> str:
        """The last ``lines`` non-blank lines of each log of ``name``, one block a file."""
        text = ""
        for path in self.log_paths(name):
            if path.exists():
                kept = [x for x in path.read_text(errors="replace").splitlines() if x.strip()]
                text += f"\n  [{path.name}] " + "\n  ".join(kept[-lines:])
        return text

    def stop(
        self,
        names: Iterable[str] | None = None,
        *,
        grace: float,
        on_kill: Callable[[str], None] | None = None,
    ) -> dict[str, int]:
        """Stop the processes (of ``names``) together: SIGINT to the process group of each
        that runs, up to ``grace`` s for them to exit, then ``on_kill(name)`` and SIGKILL of
        the group of each left; each group SIGKILLed also once its leader has exited (what it
        left behind). Their exit statuses."""
        running = {n: self.procs[n] for n in (self.procs if names is None else names)
                   if n in self.procs}  # fmt: skip
        for proc in running.values():
            if proc.poll() is None:
                signal_group(proc, signal.SIGINT)
        deadline = time.monotonic() + grace
        codes: dict[str, int] = {}
        for name, proc in running.items():
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                if on_kill is not None:
                    on_kill(name)
                signal_group(proc, signal.SIGKILL)
                proc.wait()
            signal_group(proc, signal.SIGKILL)
            codes[name] = proc.returncode
        return codes

    def stop_in_order(
        self,
        order: Iterable[Iterable[str]],
        *,
        grace: float,
        on_kill: Callable[[str], None] | None = None,
    ) -> dict[str, int]:
        """``stop`` each group of ``order`` in turn (the next once the last has exited)."""
        codes: dict[str, int] = {}
        for group in order:
            codes |= self.stop(group, grace=grace, on_kill=on_kill)
        return codes


# --- a free ROS domain ----------------------------------------------------------------------


def nodes_in_domain(number: int, listen: float = 0.6) -> list[str]:
    """Names of the ROS nodes heard in domain ``number`` within ``listen`` s (this process's
    discovery range)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=number, signal_handler_options=SignalHandlerOptions.NO)
    try:
        probe = Node("domain_probe", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(probe)
        end = time.monotonic() + listen
        names: list[str] = []
        while time.monotonic() < end and not names:
            executor.spin_once(timeout_sec=0.05)
            names = [n for n in probe.get_node_names() if n != "domain_probe"]
        executor.shutdown()
        probe.destroy_node()
        return names
    finally:
        ctx.try_shutdown()


@dataclass
class DomainClaim:
    """A claimed ROS domain: its number, held while its lock file is open (``close``)."""

    number: int
    lock: IO[str]

    def close(self) -> None:
        self.lock.close()

    def __enter__(self) -> DomainClaim:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class Domains:
    """ROS domains of one kind of user (``owner``: 'test', 'bench'), claimed one at a time: a
    domain is taken when its lock file (in the temporary folder) is free, so that other runs
    skip it, and ``probe`` hears no node in it (other suites, leftover processes): nodes of
    two runs in one domain would drive each other. Tried in turn from ``first`` on, each
    claim going on from where the last one stopped."""

    def __init__(
        self,
        numbers: range,
        first: int,
        owner: str,
        *,
        lock_dir: Path | None = None,
        probe: Callable[[int], list[str]] = nodes_in_domain,
    ) -> None:
        if first not in numbers:
            raise ValueError(f"first domain {first} not in {numbers}")
        self.numbers = numbers
        self.owner = owner
        self.lock_dir = Path(tempfile.gettempdir()) if lock_dir is None else lock_dir
        self.probe = probe
        after = numbers.index(first)
        self._order = itertools.cycle([*numbers[after:], *numbers[:after]])

    def lock_path(self, number: int) -> Path:
        return self.lock_dir / f"deva_ros_{self.owner}_domain_{number}.lock"

    def claim(self) -> DomainClaim:
        """The next free domain, locked (ProcessError when every one is taken or in use)."""
        busy = []
        for _ in range(len(self.numbers)):
            number = next(self._order)
            lock = self.lock_path(number).open("w")
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                lock.close()
                continue
            try:
                found = self.probe(number)
            except BaseException:
                lock.close()
                raise
            if not found:
                return DomainClaim(number, lock)
            busy.append(f"{number}: {', '.join(found[:3])}")
            lock.close()
        raise ProcessError(f"no free ROS domain in {self.numbers}; in use: {'; '.join(busy)}")


# --- the process's figures ------------------------------------------------------------------


def status_kib(pid: int, field: str = "VmRSS") -> int | None:
    """A size of /proc/PID/status [KiB] (VmRSS, VmHWM, ...); None once the process is gone
    or without that field."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def fifo_permitted() -> bool:
    """Whether this process may use SCHED_FIFO (root, or an rtprio limit)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (PermissionError, OSError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True
