"""The ROS nodes' console entry points (setup.py). ``-h``/``--help`` before any ``--ros-args``
is answered here, from the node's parameter set (deva_ros.node_params), without importing
rclpy, the middleware or the compiled kernels (about 1 s); anything else runs the node's own
``main``."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from deva_ros.config_files import limits_text, unit_text
from deva_ros.params import Spec, iter_specs


@dataclass(frozen=True)
class NodeEntry:
    """What ``--help`` says of a node, and where its ``main`` is."""

    module: str  # deva_ros.nodes.<module>
    summary: str
    params: str  # its parameter set in deva_ros.node_params
    options: str = ""  # command-line options of its own (besides --ros-args)


NODES = {
    "plant": NodeEntry("plant_node", "Simulated DE actuator (films, HV supplies, sensors); "
                       "parameters: config/plant.yaml.", "PlantNodeParams"),
    "controller": NodeEntry("controller_node", "Impedance controller (observer, law, DOB); "
                            "parameters: config/controller.yaml.", "ControllerNodeParams"),
    "reference": NodeEntry("reference_node", "Scenario player (reference, impedance, external "
                           "force); parameters: config/reference.yaml.", "ReferenceNodeParams"),
    "recorder": NodeEntry(
        "recorder_node", "Record the actuator's topics into a rosbag2 bag; parameters: "
        "config/recorder.yaml. Ctrl-C closes the bag.", "RecorderNodeParams",
        "  -o, --output BAG   bag folder to create (parameter 'output')\n"
        "  --overwrite        replace an existing bag (parameter 'overwrite')\n",
    ),
}  # fmt: skip


def wants_help(argv: Sequence[str]) -> bool:
    """``-h`` or ``--help`` among the node's own arguments (those before ``--ros-args``)."""
    own = list(argv[1:])
    if "--ros-args" in own:
        own = own[: own.index("--ros-args")]
    return "-h" in own or "--help" in own


def _spec_line(key: str, default: Any, spec: Spec) -> str:
    limits = limits_text(spec)
    bounds = f" ({'; '.join(limits)})" if limits else ""
    return f"  {key} = {default!r}{unit_text(spec)}{bounds}: {spec.description}"


def help_text(name: str) -> str:
    """Usage, summary, own options and every parameter (default, unit, range) of a node."""
    from deva_ros import node_params

    entry = NODES[name]
    defaults = getattr(node_params, entry.params)()
    lines = [f"usage: {name} [options] [--ros-args -p KEY:=VALUE ... --params-file FILE]", "",
             entry.summary, ""]  # fmt: skip
    if entry.options:
        lines += ["options:", entry.options]
    lines.append("parameters (KEY = default [unit] (range): meaning):")
    lines += [_spec_line(key, default, spec) for key, default, spec in iter_specs(defaults)]
    return "\n".join(lines)


def run(name: str, argv: Sequence[str] | None = None) -> int:
    """``--help``, or the node's ``main``."""
    args = list(sys.argv if argv is None else argv)
    if wants_help(args):
        print(help_text(name))
        return 0
    main: Callable[[Sequence[str]], int] = importlib.import_module(
        f"deva_ros.nodes.{NODES[name].module}"
    ).main
    return main(args)


def plant() -> int:
    """``plant``."""
    return run("plant")


def controller() -> int:
    """``controller``."""
    return run("controller")


def reference() -> int:
    """``reference``."""
    return run("reference")


def recorder() -> int:
    """``recorder``."""
    return run("recorder")
