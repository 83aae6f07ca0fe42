"""The nodes' console entry points: ``--help`` lists every parameter of the node, from its
parameter set, in a fresh process that imports neither rclpy nor the compiled kernels;
anything else goes to the node module's ``main``."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from deva_ros import node_params
from deva_ros.nodes.entry_points import NODES, help_text, wants_help
from deva_ros.params import iter_specs

REPO = Path(__file__).parents[2]


@pytest.mark.parametrize("name", sorted(NODES))
def test_help_lists_every_parameter_with_its_default_and_range(name: str) -> None:
    defaults = getattr(node_params, NODES[name].params)()
    lines = help_text(name).splitlines()
    assert lines[0].startswith(f"usage: {name} ")
    for key, default, spec in iter_specs(defaults):
        line = next((x for x in lines if x.startswith(f"  {key} = ")), None)
        assert line is not None, f"{key} is not in {name} --help"
        assert line.startswith(f"  {key} = {default!r}") and spec.description in line
        if spec.high is not None:
            assert f"<= {spec.high:g}" in line


def test_help_shows_ranges_choices_and_own_options() -> None:
    plant = help_text("plant")
    assert "  realtime_priority = 10 (>= 0; <= 99):" in plant
    assert "  time_mode = 'realtime' (one of realtime, lockstep):" in plant
    assert "-o, --output BAG" in help_text("recorder")


def test_help_is_asked_only_before_ros_args() -> None:
    assert wants_help(["plant", "--help"]) and wants_help(["recorder", "-o", "b", "-h"])
    assert not wants_help(["plant"])
    assert not wants_help(["plant", "--ros-args", "-p", "output:=-h"])
    assert not wants_help(["plant", "--ros-args", "--help"])  # (rcl's, not the node's)


@pytest.mark.parametrize("name", sorted(NODES))
def test_help_in_a_fresh_process_imports_neither_rclpy_nor_numba(name: str) -> None:
    heavy = "{'rclpy', 'numba', 'scipy', 'matplotlib'}"
    code = (f"import sys\nfrom deva_ros.nodes.entry_points import run\n"
            f"status = run({name!r}, [{name!r}, '--help'])\n"
            f"print(status, sorted({heavy} & set(sys.modules)))")  # fmt: skip
    ran = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=REPO, check=True)  # fmt: skip
    assert ran.stdout.splitlines()[-1] == "0 []"
    assert ran.stdout.startswith(f"usage: {name} ")


@pytest.mark.parametrize("name", sorted(NODES))
def test_each_entry_runs_its_node_modules_main(name: str) -> None:
    module = importlib.import_module(f"deva_ros.nodes.{NODES[name].module}")
    assert callable(module.main) and module.__name__.endswith(f"{name}_node")


def test_run_node_answers_help_itself_for_its_own_nodes_and_others(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``python -m deva_ros.nodes.plant_node --help`` (run_node) says what the console script
    says; a node the entry points do not know (bench/dds_probe.py) gets its class's text."""
    from deva_ros.nodes.common import run_node

    class Probe:
        """A probe node."""

    assert run_node(Probe, "plant", ["plant", "--help"]) == 0  # type: ignore[arg-type]
    assert capsys.readouterr().out.strip() == help_text("plant")
    assert run_node(Probe, "probe", ["probe", "-h"]) == 0  # type: ignore[arg-type]
    assert capsys.readouterr().out == "usage: probe [--ros-args ...]\n\nA probe node.\n"
