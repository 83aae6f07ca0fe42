"""The CLIs' shared frame (deva_ros/cli/frame.py): every CLI's typed arguments match its
options, errors become one stderr line with their exit code, Ctrl-C as each CLI chose, and the
frame itself stays light for ``--help``."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from deva_ros.cli import frame
from deva_ros.errors import BagError, ConfigError, DevaError, ProcessError

CLIS = ("sim", "bringup", "analyze", "replay", "rerun", "repair", "sweep", "identify")


@pytest.mark.parametrize("name", CLIS)
def test_every_option_is_a_field_of_the_cli_arguments(name: str) -> None:
    cli = importlib.import_module(f"deva_ros.cli.{name}")
    dests = {a.dest for a in cli._parser()._actions if a.dest != "help"}
    assert dests == {f.name for f in dataclasses.fields(cli.Args)}


def test_the_set_option_collects_overrides_in_yaml_syntax() -> None:
    parser = argparse.ArgumentParser(prog="x")
    frame.add_set(parser, "a value")
    texts = parser.parse_args(["--set", "mass=5e-2", "--set", "films.C1=3e4"]).overrides
    assert frame.overrides(texts) == {"mass": 0.05, "films.C1": 30000.0}
    with pytest.raises(ConfigError, match="expected key=value"):
        frame.overrides(["mass"])


@dataclasses.dataclass(frozen=True)
class _Args:
    what: str

    def __post_init__(self) -> None:
        if self.what == "usage":
            raise frame.UsageError("--what: not that")


def _run(args: _Args) -> int:
    errors: dict[str, BaseException] = {
        "config": ConfigError("bad\n  key"),
        "damaged": BagError("damaged"),
        "process": ProcessError("died"),
        "os": PermissionError("denied"),
        "bug": ZeroDivisionError("bug"),
        "ctrl-c": KeyboardInterrupt(),
    }
    if args.what in errors:
        raise errors[args.what]
    return 7


def _main(
    what: str,
    errors: Callable[[], frame.Errors] = lambda: frame.USAGE_ERRORS,
    interrupted: str | None = None,
) -> int:
    parser = argparse.ArgumentParser(prog="tool")
    parser.add_argument("what")
    return frame.main(parser, _Args, _run, [what], errors=errors, interrupted=interrupted)


def test_run_s_status_is_the_exit_status() -> None:
    assert _main("fine") == 7


def test_errors_are_one_line_with_their_status(capsys: pytest.CaptureFixture[str]) -> None:
    assert _main("config") == frame.Exit.USAGE
    assert _main("os") == frame.Exit.USAGE
    assert capsys.readouterr().err == "tool: error: bad key\ntool: error: denied\n"
    order = ((ProcessError, frame.Exit.FAILED), *frame.USAGE_ERRORS)  # first match wins
    assert _main("process", errors=lambda: order) == frame.Exit.FAILED
    assert _main("damaged", errors=lambda: order) == frame.Exit.USAGE
    assert capsys.readouterr().err == "tool: error: died\ntool: error: damaged\n"


def test_a_bug_is_not_hidden() -> None:
    with pytest.raises(ZeroDivisionError):
        _main("bug")
    with pytest.raises(ConfigError):
        _main("config", errors=lambda: ((OSError, 1),))


def test_a_usage_error_is_reported_as_argparse_does(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exited:
        _main("usage")
    assert exited.value.code == frame.Exit.USAGE
    err = capsys.readouterr().err
    assert err.startswith("usage: tool") and err.endswith("tool: error: --what: not that\n")


def test_ctrl_c_as_the_cli_chose(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(KeyboardInterrupt):
        _main("ctrl-c")
    assert _main("ctrl-c", interrupted="") == frame.Exit.INTERRUPTED == 130
    assert capsys.readouterr().err == ""
    assert _main("ctrl-c", interrupted="tool: interrupted") == 130
    assert capsys.readouterr().err == "tool: interrupted\n"
    assert issubclass(frame.UsageError, DevaError)


def test_the_frame_imports_nothing_heavy() -> None:
    heavy = "{'numpy', 'scipy', 'matplotlib', 'rclpy', 'yaml'}"
    code = f"import sys, deva_ros.cli.frame\nprint(sorted({heavy} & set(sys.modules)))"
    ran = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=Path(__file__).parents[2], check=True)  # fmt: skip
    assert ran.stdout.strip() == "[]"


def test_repair_reports_each_file_and_a_bad_path_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import numpy as np

    from deva_ros.bag.writer import ContractBagWriter
    from deva_ros.cli import repair

    bag = tmp_path / "a_bag"
    with ContractBagWriter(bag) as writer:
        writer.write_periods(np.arange(100) * 1e-3, {"delta_measured": np.zeros(100)},
                             ["joint_states"])  # fmt: skip
    assert repair.main([str(bag)]) == frame.Exit.OK
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith(": 100 messages, intact") and out[-1] == (
        f"{bag}: metadata.yaml rebuilt, 100 messages"
    )
    assert repair.main([str(tmp_path / "none")]) == frame.Exit.USAGE
    assert capsys.readouterr().err == f"repair: error: {tmp_path / 'none'}: no such bag folder\n"


def test_a_console_script_freezes_what_is_left_for_its_exit_a_call_does_not() -> None:
    """frame.main with argv None (the console script: the process ends next) moves the live
    objects out of the garbage collector's reach; called with arguments (a test, a caller in
    its own process) it leaves the collector alone."""
    code = ("import gc, sys\nfrom deva_ros.cli import sim\n"
            "before = gc.get_freeze_count()\nsim.main(['--list'])\n"
            "called = gc.get_freeze_count()\n"
            "sys.argv = ['sim', '--list']\nsim.main()\n"
            "print(before, called, gc.get_freeze_count() > 1000)")  # fmt: skip
    ran = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=Path(__file__).parents[2], check=True)  # fmt: skip
    assert ran.stdout.splitlines()[-1] == "0 0 True"
