"""Scenarios: YAML files in ``config/scenarios/`` that say what to simulate.

Each file has a ``kind`` that selects its parameter set; every other key is a parameter of that
kind (dotted ``--set`` overrides reach any of them, e.g. ``plant.films.C1``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deva_ros.errors import ConfigError
from deva_ros.params import (
    PlantParams,
    Validated,
    from_mapping,
    param,
    positive,
    read_yaml,
    with_overrides,
)

PACKAGE = "deva_ros"


def config_dir() -> Path:
    """The package's config folder: the source tree's, else the installed share/deva_ros one."""
    source = Path(__file__).resolve().parent.parent / "config"
    if source.is_dir():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE)) / "config"
    except (ImportError, LookupError) as err:
        raise ConfigError(
            "cannot find the deva_ros config folder (package not installed?)"
        ) from err


def scenario_names() -> list[str]:
    """Names of the scenarios shipped in config/scenarios/."""
    return sorted(p.stem for p in (config_dir() / "scenarios").glob("*.yaml"))


def scenario_path(name_or_path: str) -> Path:
    """Resolve a scenario name (``fig5``) or a path to a scenario YAML file."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ConfigError(f"{path}: no such scenario file")
        return path
    shipped = config_dir() / "scenarios" / f"{name_or_path}.yaml"
    if not shipped.is_file():
        names = ", ".join(scenario_names()) or "none"
        raise ConfigError(f"unknown scenario {name_or_path!r} (shipped: {names})")
    return shipped


@dataclass(frozen=True)
class ForcePositionScenario(Validated):
    """Open-loop force-position cycles with the motion imposed (paper Fig 5, MODEL.md §7).

    For every frequency and every voltage set (v1[i], v2[i]) the output follows
    delta = amplitude sin(2 pi f t) from relaxed films, with m = 0 and F_int the load-cell force.
    """

    kind: str = param("force_position", "", "scenario kind", choices=("force_position",))
    description: str = param("", "", "what the scenario shows")
    amplitude: float = positive(0.04, "m", "amplitude A of the imposed sine")
    frequencies_hz: tuple[float, ...] = positive((0.001, 0.5), "Hz", "cycle frequencies")
    v1: tuple[float, ...] = param((0.0, 6700.0, 0.0), "V", "V1 of each voltage set", low=0.0)
    v2: tuple[float, ...] = param((0.0, 0.0, 6700.0), "V", "V2 of each voltage set", low=0.0)
    cycles: int = param(5, "", "full cycles per curve", low=1)
    samples_per_cycle: int = param(2000, "", "samples per cycle", low=16)
    plant: PlantParams = field(default_factory=PlantParams)

    def check(self) -> None:
        if len(self.v1) != len(self.v2):
            raise ConfigError("v2: must have as many entries as v1 (one pair per voltage set)")

    @property
    def voltage_sets(self) -> list[tuple[float, float]]:
        """The (V1, V2) pairs [V]."""
        return list(zip(self.v1, self.v2, strict=True))


Scenario = ForcePositionScenario
KINDS: dict[str, type[Any]] = {"force_position": ForcePositionScenario}


def scenario_from_mapping(data: Mapping[str, Any], source: str = "scenario") -> Scenario:
    """Build the scenario of the mapping's ``kind``; errors name the source and key."""
    kind = data.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"{source}: kind: must be one of {', '.join(KINDS)}, got {kind!r}")
    try:
        return from_mapping(KINDS[kind], data)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from err


def load_scenario(name_or_path: str, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load a scenario by name or path and apply dotted-key overrides (validated)."""
    path = scenario_path(name_or_path)
    scenario = scenario_from_mapping(read_yaml(path), str(path))
    if overrides:
        try:
            scenario = with_overrides(scenario, overrides)
        except ConfigError as err:
            raise ConfigError(f"--set {err}") from err
    return scenario
