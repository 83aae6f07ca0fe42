"""Nothing hangs: a shutdown step that never returns ends the process within its bound
(deva_ros.nodes.teardown), by the Python watchdog with the intended status and the step named,
or, when the stuck call holds the GIL as rclpy's destroy calls do, by the C backstop with
every thread's stack; the hang guard's bound on a test holds after such a step (the recorder's
case over DDS: test/integration/test_teardown.py)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from deva_ros.nodes.teardown import BACKSTOP

REPO = Path(__file__).resolve().parents[2]


def _python(code: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO, text=True,
                          capture_output=True, timeout=timeout, check=False)  # fmt: skip


def test_a_step_stuck_in_python_ends_the_process_with_its_status_naming_the_step() -> None:
    done = _python("""
        import threading
        from deva_ros.nodes.teardown import Teardown
        teardown = Teardown("prog", status=3)
        teardown.step("quick step", lambda: print("quick step done"), 5.0)
        teardown.step("stuck step", threading.Event().wait, 0.2)
        print("after the stuck step")
    """)
    assert done.returncode == 3, done.stderr
    assert done.stdout.splitlines() == ["quick step done"]
    assert "prog: shutdown step 'stuck step' did not return within 0.2 s" in done.stderr
    assert "Timeout (" not in done.stderr  # the Python watchdog, not the backstop


def test_a_step_stuck_holding_the_gil_ends_by_the_backstop_with_the_stacks() -> None:
    done = _python("""
        import re
        from deva_ros.nodes.teardown import Teardown

        def hold_the_gil():  # exponential backtracking: the regex engine never lets go
            re.match(r"(a+)+$", "a" * 64 + "b")

        Teardown("prog", status=0).step("stuck step", hold_the_gil, 0.2)
        print("after the stuck step")
    """)
    assert done.returncode == 1, done.stderr  # faulthandler's exit
    assert done.stdout == ""
    assert f"Timeout (0:00:0{0.2 + BACKSTOP:g}" in done.stderr, done.stderr
    assert "in hold_the_gil" in done.stderr and "in step" in done.stderr, done.stderr
    assert "did not return" not in done.stderr  # no Python thread could run meanwhile


def test_the_test_bound_of_the_hang_guard_holds_after_a_teardown_step(tmp_path: Path) -> None:
    """A node's shutdown step inside the test process takes faulthandler's one timer over;
    the hang guard's bound on the test is re-armed after it and still ends a hang."""
    log = tmp_path / "hang.log"
    code = f"""
        import re, sys, time
        sys.path.insert(0, {str(REPO / "test")!r})
        import hang_guard
        from deva_ros.nodes.teardown import Teardown
        hang_guard.HANG_LOG = __import__("pathlib").Path({str(log)!r})
        hang_guard.install()
        hang_guard.arm(1.0, "the test")
        Teardown("prog", status=0).step("quick step", lambda: None, 5.0)
        print("after the step", flush=True)
        re.match(r"(a+)+$", "a" * 64 + "b")  # holds the GIL for ever
    """
    done = _python(code, timeout=30.0)
    assert done.returncode == 1, done.stderr  # faulthandler's exit, from the guard's bound
    assert done.stdout == "after the step\n"
    text = log.read_text()
    assert text.startswith("hung: the test (no progress for 1 s)"), text
    assert "most recent call first" in text, text
