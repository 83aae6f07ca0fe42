"""deva_ros.processes with tiny Python children (no ROS): process groups stopped whole and in
order, SIGINT escalated to SIGKILL after the grace, children ending with their parent, the
domain claim's lock files, the environment, /proc sizes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from deva_ros.errors import ProcessError
from deva_ros.processes import Domains, Processes, node_env, status_kib

PY = sys.executable
REPO = Path(__file__).resolve().parents[2]


def _child(code: str) -> list[str]:
    return [PY, "-c", textwrap.dedent(code)]


def _gone(pid: int, timeout: float = 20.0) -> bool:
    """Whether ``pid`` is gone (or a zombie) within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.05)
    return False


def _wait_line(path: Path, timeout: float = 30.0, index: int = 0) -> str:
    """Line ``index`` of what children wrote into ``path`` (they are ready), once there."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        lines = path.read_text().splitlines() if path.exists() else []
        if len(lines) > index:
            return lines[index]
        time.sleep(0.05)
    raise AssertionError(f"{path.name} stayed empty for {timeout:g} s")


IGNORES_SIGINT = textwrap.dedent("""
    import signal, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("ready", flush=True)
    time.sleep(120)
""")


def test_a_process_group_is_stopped_whole(tmp_path: Path) -> None:
    """A child's own child that ignores SIGINT is killed with the group once the child has
    exited on SIGINT."""
    procs = Processes(tmp_path)
    procs.start("parent", _child(f"""
        import subprocess, sys, time
        grandchild = subprocess.Popen([sys.executable, "-c", {IGNORES_SIGINT!r}])
        print(grandchild.pid, flush=True)
        time.sleep(120)
    """))  # fmt: skip
    grandchild = int(_wait_line(tmp_path / "parent.out"))
    assert _wait_line(tmp_path / "parent.out", index=1) == "ready"  # (the grandchild's)
    codes = procs.stop(grace=30.0)
    assert codes == {"parent": -signal.SIGINT}  # (KeyboardInterrupt, uncaught)
    assert _gone(grandchild), f"the grandchild {grandchild} outlived its group's stop"


def test_sigint_ignored_is_escalated_to_sigkill_after_the_grace(tmp_path: Path) -> None:
    killed: list[str] = []
    procs = Processes(tmp_path, joined=True)
    procs.start("stubborn", _child(IGNORES_SIGINT))
    assert _wait_line(tmp_path / "stubborn.log") == "ready"
    t0 = time.monotonic()
    codes = procs.stop(grace=0.3, on_kill=killed.append)
    took = time.monotonic() - t0
    assert codes == {"stubborn": -signal.SIGKILL} and killed == ["stubborn"]
    assert 0.3 <= took < 20.0, f"stopped after {took:.2f} s (grace 0.3 s)"


def test_groups_are_stopped_in_order(tmp_path: Path) -> None:
    """The second group gets its SIGINT only once the first has exited: "late" exits 0 if
    "early" has already written its flag on SIGINT, 3 otherwise."""
    flag = tmp_path / "early_done"
    early = f"""
        import pathlib, time
        try:
            print("ready", flush=True)
            time.sleep(120)
        except KeyboardInterrupt:
            time.sleep(0.3)
            pathlib.Path({str(flag)!r}).write_text("done")
    """
    late = f"""
        import pathlib, sys, time
        try:
            print("ready", flush=True)
            time.sleep(120)
        except KeyboardInterrupt:
            sys.exit(0 if pathlib.Path({str(flag)!r}).exists() else 3)
    """
    for order, expected in (((("early",), ("late",)), 0), ((("late",), ("early",)), 3)):
        flag.unlink(missing_ok=True)
        procs = Processes(tmp_path / str(expected))
        procs.start("early", _child(early))
        procs.start("late", _child(late))
        for name in ("early", "late"):
            assert _wait_line(procs.logs / f"{name}.out") == "ready"
        assert procs.stop_in_order(order, grace=30.0) == {"early": 0, "late": expected}


def test_a_child_dies_with_its_parent(tmp_path: Path) -> None:
    """A node process started by a process that is killed with SIGKILL gets SIGTERM."""
    procs = Processes(tmp_path, cwd=REPO)
    procs.start("middle", _child(f"""
        import sys, time
        from pathlib import Path
        from deva_ros.processes import Processes
        node = Processes(Path({str(tmp_path / "inner")!r})).start("node", [sys.executable, "-c",
                         "import time; time.sleep(120)"])
        print(node.pid, flush=True)
        time.sleep(120)
    """))  # fmt: skip
    node = int(_wait_line(tmp_path / "middle.out"))
    assert not _gone(node, timeout=0.2)
    os.kill(procs.procs["middle"].pid, signal.SIGKILL)
    assert _gone(node), f"the node {node} outlived its parent"
    procs.stop(grace=5.0)


def test_exit_statuses_and_log_tails(tmp_path: Path) -> None:
    procs = Processes(tmp_path)
    joined = Processes(tmp_path / "joined", joined=True)
    code = "import sys; print('to stdout'); print('last words', file=sys.stderr); sys.exit(3)"
    for p in (procs, joined):
        p.start("failing", [PY, "-c", code]).wait(timeout=60)
        p.start("running", _child("import time; print('ready', flush=True); time.sleep(120)"))
        assert _wait_line(p.log_paths("running")[-1]) == "ready"
        assert p.exited() == {"failing": 3}
        assert p.exited(["running"]) == {}
    assert "[failing.err] last words" in procs.log_tail("failing")
    assert "[failing.out] to stdout" in procs.log_tail("failing")
    assert "to stdout" in joined.log_tail("failing") and "last words" in joined.log_tail("failing")
    for p in (procs, joined):
        assert p.stop(grace=30.0) == {"failing": 3, "running": -signal.SIGINT}


def test_a_child_stops_on_sigint_though_started_with_sigint_ignored(tmp_path: Path) -> None:
    """A starter that ignores SIGINT (a background job of a non-interactive shell: how CI runs
    the suite) passes that on through exec; the children get SIGINT's default back, so
    ``stop``'s SIGINT still ends them (not the SIGKILL after the grace)."""
    procs = Processes(tmp_path)
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        procs.start("node", _child("import time; print('ready', flush=True); time.sleep(120)"))
    finally:
        signal.signal(signal.SIGINT, before)
    assert _wait_line(procs.log_paths("node")[-1]) == "ready"
    assert procs.stop(grace=30.0) == {"node": -signal.SIGINT}


def test_the_domain_claim_skips_locked_and_busy_domains(tmp_path: Path) -> None:
    heard = {6: ["plant"]}
    probed: list[int] = []

    def probe(number: int) -> list[str]:
        probed.append(number)
        return heard.get(number, [])

    other = Domains(range(5, 9), 5, "t", lock_dir=tmp_path, probe=lambda n: [])
    held = other.claim()  # another run holds 5
    assert held.number == 5
    ours = Domains(range(5, 9), 5, "t", lock_dir=tmp_path, probe=probe)
    with ours.claim() as claim:
        assert claim.number == 7 and probed == [6, 7]  # 5 locked, 6 has a node
        heard[8] = ["controller"]
        with pytest.raises(ProcessError, match=r"in use: 8: controller; 6: plant$"):
            ours.claim()  # from 8 on: 8 in use, 5 locked, 6 in use, 7 ours
    held.close()
    assert ours.claim().number == 5  # released
    with pytest.raises(ValueError, match="first domain 4"):
        Domains(range(5, 9), 4, "t")


def test_node_env() -> None:
    base = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "3", "X": "1"}
    env = node_env(42, base=base)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "42", "X": "1",
                   "PYTHONUNBUFFERED": "1"}  # fmt: skip
    assert node_env(base=base, localhost=False) == base | {"PYTHONUNBUFFERED": "1"}


def test_status_sizes(tmp_path: Path) -> None:
    """VmRSS of this process (within its peak VmHWM and a sane range); None once gone."""
    rss, hwm = status_kib(os.getpid()), status_kib(os.getpid(), "VmHWM")
    assert rss is not None and hwm is not None
    assert 1024 < rss <= hwm < 64 * 1024 * 1024
    procs = Processes(tmp_path)
    proc = procs.start("brief", [PY, "-c", "pass"])
    proc.wait(timeout=60)
    assert status_kib(proc.pid) is None
    assert status_kib(os.getpid(), "NoSuchField") is None


def test_ros_free_at_import() -> None:
    """bringup's, the tests' and the benchmarks' process layer imports no ROS."""
    code = "import sys, deva_ros.processes; print(sorted(m for m in sys.modules if 'rcl' in m))"
    proc = subprocess.run([PY, "-c", code], cwd=REPO, capture_output=True, text=True,
                          timeout=60, check=True)  # fmt: skip
    assert proc.stdout.strip() == "[]", proc.stdout
