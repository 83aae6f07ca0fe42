"""Parameter files: a parameter set read from, overridden by and written to YAML.

A file is a plain mapping or a ROS params file (``/**/NODE: ros__parameters: ...``); a key
that names a group takes such a file. ``python -m deva_ros.config_files`` (``make config``)
rewrites the files in ``config/``; a test checks that the committed files equal what the code
declares, so config/ never drifts from the defaults.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from deva_ros.errors import ConfigError
from deva_ros.node_params import (
    NODE_PARAMS,
    ControllerNodeParams,
    PlantNodeParams,
    RecorderNodeParams,
    ReferenceNodeParams,
)
from deva_ros.params import Spec, from_mapping, iter_specs, read_yaml, to_mapping, unflatten
from deva_ros.physics.params import PlantParams

T = TypeVar("T")


def ros_parameters(data: Mapping[str, Any], node_name: str) -> dict[str, Any]:
    """Unwrap the ROS params-file form ``{KEY: {ros__parameters: {...}}}`` if present, with
    KEY ``/**/NODE`` (any namespace), ``NODE``, ``/NODE``, ``/NS/NODE`` or ``/**``."""
    for key, section in data.items():
        matches = key in ("/**", node_name, f"/**/{node_name}") or (
            isinstance(key, str) and key.startswith("/") and key.rsplit("/", 1)[-1] == node_name
        )
        if matches and isinstance(section, dict) and "ros__parameters" in section:
            return dict(section["ros__parameters"] or {})
    return dict(data)


def load_params(cls: type[T], path: str | Path, node_name: str) -> T:
    """Load a parameter set from a YAML file (plain mapping or ROS params-file form)."""
    data = ros_parameters(read_yaml(path), node_name)
    data.pop("use_sim_time", None)  # rclpy's own
    try:
        return from_mapping(cls, data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from err


def load_plant_params(path: str | Path, node_name: str = "plant") -> PlantParams:
    """Load PlantParams (the model only) from a YAML file."""
    return load_params(PlantParams, path, node_name)


def with_overrides(obj: T, overrides: Mapping[str, Any]) -> T:
    """A copy of ``obj`` with dotted-key values replaced, validated like a file. A key that
    names a group (``plant``, ``controller``, ``plant.films``) takes the path of a parameter
    file for it (:func:`group_file`), merged with the other overrides in their order."""
    data: dict[str, Any] = {}
    known = to_mapping(obj)
    for key, value in overrides.items():
        node, ref, group = data, known, obj
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(ref.get(part), dict):
                raise ConfigError(f"{key}: unknown key")
            node, ref, group = node.setdefault(part, {}), ref[part], getattr(group, part)
        leaf = parts[-1]
        if leaf not in ref:
            raise ConfigError(f"{key}: unknown key")
        if isinstance(ref[leaf], dict):
            if not isinstance(value, str):
                msg = f"{key}: a group: give a parameter file ({key}=FILE.yaml) or a key in it"
                raise ConfigError(msg)
            try:
                values = group_file(type(getattr(group, leaf)), value, leaf)
            except ConfigError as err:
                raise ConfigError(f"{key}: {err}") from err
            _merge(node.setdefault(leaf, {}), values)
        else:
            node[leaf] = value
    return from_mapping(type(obj), data, base=obj)


def _merge(into: dict[str, Any], data: Mapping[str, Any]) -> None:
    """Nested ``data`` into ``into``, in place (later values win)."""
    for key, value in data.items():
        if isinstance(value, Mapping) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def group_file(cls: type[Any], path: str | Path, node_name: str) -> dict[str, Any]:
    """The values a parameter file gives a group of type ``cls``: a plain mapping, or the ROS
    params-file section of ``node_name`` (as :func:`ros_parameters` finds it). A node's own
    file (config/plant.yaml, a file of ``identify``) is accepted as it is: the keys of how
    the node runs (NODE_PARAMS) are left out."""
    text = read_yaml(path)
    data = ros_parameters(text, node_name)
    sections = [k for k, v in text.items() if isinstance(v, dict) and "ros__parameters" in v]
    if data == text and sections:
        raise ConfigError(f"{path}: no section for the {node_name} node "
                          f"(it has {', '.join(map(str, sections))})")  # fmt: skip
    data = unflatten(data)
    data.pop("use_sim_time", None)  # rclpy's own
    node_class = NODE_PARAMS.get(cls)
    if node_class is not None:
        own = {f.name for f in dataclasses.fields(cls)}
        for f in dataclasses.fields(node_class):
            if f.name not in own:
                data.pop(f.name, None)
    return data


def unit_text(spec: Spec) -> str:
    """`` [unit]`` after a value or description ('' for a dimensionless parameter)."""
    return f" [{spec.unit}]" if spec.unit and spec.unit != "1" else ""


def limits_text(spec: Spec) -> list[str]:
    """The valid values as text: the choices, else each bound (``> 0``, ``<= 99``)."""
    if spec.choices:
        return ["one of " + ", ".join(spec.choices)]
    low = [] if spec.low is None else [f"{'>' if spec.low_open else '>='} {spec.low:g}"]
    return low + ([] if spec.high is None else [f"<= {spec.high:g}"])


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(_yaml_scalar(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)  # always with a '.' or exponent: ROS types it as a double
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def to_yaml(obj: Any) -> str:
    """A parameter set (e.g. a scenario) as a plain YAML mapping that loads back to it."""
    return yaml.safe_dump(_plain(to_mapping(obj)), sort_keys=False)


def _plain(value: object) -> object:
    """Tuples to lists, recursively (safe_dump writes no tuples)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def to_ros_yaml(
    obj: Any, node_name: str, header: str = "", *, only: tuple[str, ...] | None = None
) -> str:
    """A ROS params file (``node: ros__parameters:``) of a parameter set, one commented line
    per parameter (description, unit, range), nested like the dataclasses; with ``only``,
    just those top-level keys and groups."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    lines += [f"/**/{node_name}:", "  ros__parameters:"]  # the node in any namespace
    last_groups: list[str] = []
    for key, value, spec in iter_specs(obj):
        if only is not None and key.split(".")[0] not in only:
            continue
        *groups, name = key.split(".")
        common = 0
        while groups[common : common + 1] == last_groups[common : common + 1] != []:
            common += 1
        for depth in range(common, len(groups)):
            lines.append("    " + "  " * depth + f"{groups[depth]}:")
        last_groups = groups
        limits = ", ".join(limits_text(spec))
        comment = f"{spec.description}{unit_text(spec)}" + (f"; {limits}" if limits else "")
        lines.append("    " + "  " * len(groups) + f"{name}: {_yaml_scalar(value)}  # {comment}")
    return "\n".join(lines) + "\n"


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
