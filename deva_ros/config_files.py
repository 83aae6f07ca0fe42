"""The parameter files in ``config/`` that are generated from the parameter specs.

``python -m deva_ros.config_files`` (``make config``) rewrites them; a test checks that the
committed files equal what the code declares, so config/ never drifts from the defaults.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from deva_ros.params import (
    ControllerNodeParams,
    PlantNodeParams,
    RecorderNodeParams,
    ReferenceNodeParams,
    to_ros_yaml,
)

HEADER = (
    "Generated from the parameter declarations by `make config`; edit a copy, not this file.\n"
    "Load with `--ros-args --params-file` or `sim --set`; SI units (REP-103).\n"
)

GENERATED: dict[str, tuple[Any, str, str]] = {
    "plant.yaml": (
        PlantNodeParams(),
        "plant",
        "Plant parameters: DE films (MODEL.md §1), HV supplies (§8), environment, sensors.\n",
    ),
    "controller.yaml": (
        ControllerNodeParams(),
        "controller",
        "Controller parameters: observer, impedance law and admissibility (MODEL.md §5), DOB\n"
        "(§6); films and mass are the controller's model of the plant.\n",
    ),
    "reference.yaml": (
        ReferenceNodeParams(),
        "reference",
        "Reference node: which scenario's reference, impedance and force profiles it plays.\n",
    ),
    "recorder.yaml": (
        RecorderNodeParams(),
        "recorder",
        "Recorder node: the topics it records into a rosbag2 bag, storage, flushing, splits.\n",
    ),
}


def render(name: str) -> str:
    """The text of one generated config file."""
    params, node, title = GENERATED[name]
    return to_ros_yaml(params, node, title + HEADER)


def main(config_dir: Path | None = None) -> int:
    """Write every generated file into config_dir (default: this source tree's config/)."""
    folder = config_dir or Path(__file__).resolve().parent.parent / "config"
    for name in GENERATED:
        (folder / name).write_text(render(name), encoding="utf-8")
        print(f"wrote {folder / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
