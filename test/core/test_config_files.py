"""config/ stays true to the code: generated files match, every shipped YAML loads."""

from __future__ import annotations

from pathlib import Path

import pytest

from deva_ros import config_files
from deva_ros.config_files import load_params
from deva_ros.node_params import ControllerNodeParams, PlantNodeParams, ReferenceNodeParams
from deva_ros.scenarios import load_scenario, scenario_names

CONFIG = Path(__file__).resolve().parents[2] / "config"


@pytest.mark.parametrize("name", sorted(config_files.GENERATED))
def test_generated_config_matches_declarations(name: str) -> None:
    committed = (CONFIG / name).read_text(encoding="utf-8")
    assert committed == config_files.render(name), f"config/{name} is stale: run `make config`"


@pytest.mark.parametrize(
    ("name", "cls"),
    [("plant", PlantNodeParams), ("controller", ControllerNodeParams),
     ("reference", ReferenceNodeParams)],
)  # fmt: skip
def test_node_yaml_loads_to_the_defaults(name: str, cls: type) -> None:
    assert load_params(cls, CONFIG / f"{name}.yaml", name) == cls()


def test_plant_yaml_documents_every_parameter() -> None:
    text = (CONFIG / "plant.yaml").read_text(encoding="utf-8")
    for line in text.splitlines():
        if ":" in line and not line.lstrip().startswith("#") and not line.rstrip().endswith(":"):
            assert "  # " in line, f"undocumented parameter line: {line!r}"


@pytest.mark.parametrize("name", scenario_names())
def test_every_shipped_scenario_loads(name: str) -> None:
    scenario = load_scenario(name)
    assert scenario.description
