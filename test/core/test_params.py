"""Parameter sets: MODEL.md §1 constants and validation of mappings, YAML files and overrides."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from deva_ros.config_files import load_plant_params, ros_parameters, with_overrides
from deva_ros.control.params import Admissibility, ControllerParams, DobVariant, Mode, ObserverMode
from deva_ros.errors import ConfigError
from deva_ros.params import from_mapping, iter_specs, parse_override, read_yaml
from deva_ros.physics.params import FilmParams, PlantParams

# MODEL.md §1, written out here independently of deva_ros.params
R_M, R_m, T0, LAMBDA_P = 0.040, 0.012, 1.5e-3, 4.0
EPS, CHI = 4.5 * 8.85e-12, 0.6
V_REF = math.pi * (R_M**2 - R_m**2) * T0 / LAMBDA_P**2
ALPHA_REF = CHI * math.pi**2 * (R_M + R_m) ** 2 * EPS / V_REF


def test_volume_matches_model() -> None:
    """v = pi (r_M^2 - r_m^2) t0 / lambda_p^2 ≈ 4.29e-7 m^3 (MODEL.md §1)."""
    assert FilmParams().volume == pytest.approx(V_REF, rel=1e-3, abs=0.0)
    assert FilmParams().volume == pytest.approx(4.29e-7, abs=0.005e-7)  # 3 digits as printed


def test_alpha_matches_model() -> None:
    """alpha = chi pi^2 (r_M + r_m)^2 eps / v ≈ 1.49e-6 N/(m V^2) (Eq 11)."""
    assert FilmParams().alpha == pytest.approx(ALPHA_REF, rel=1e-3, abs=0.0)
    assert FilmParams().alpha == pytest.approx(1.49e-6, abs=0.005e-6)  # 3 digits as printed


def test_defaults_match_model_table() -> None:
    """Every default of FilmParams is the MODEL.md §1 value."""
    p = FilmParams()
    expected = {
        "r_M": 0.040, "r_m": 0.012, "d": 0.020, "t0": 1.5e-3, "lambda_p": 4.0,
        "lambda_r": 1.6, "chi": 0.6, "C1": 30488.0, "C2": 151.0, "C3": 8.0, "xi": 0.93,
        "c0": 0.83, "c1": 0.22, "c2": -0.05, "v1": 4.30, "v2": 0.70,
    }  # fmt: skip
    for key, value in expected.items():
        assert getattr(p, key) == pytest.approx(value, rel=1e-12, abs=0.0), key
    assert p.eps == pytest.approx(EPS, rel=1e-12, abs=0.0)


def _raises_naming(data: dict[str, Any], *words: str) -> None:
    """from_mapping(PlantParams, data) must raise ConfigError whose message has every word."""
    with pytest.raises(ConfigError) as info:
        from_mapping(PlantParams, data)
    for word in words:
        assert word in str(info.value), f"{word!r} not in {str(info.value)!r}"


@pytest.mark.parametrize(
    ("data", "words"),
    [
        ({"films": {"r_M": -1.0}}, ("films.r_M",)),
        ({"films": {"t0": 0.0}}, ("films.t0",)),  # positive: 0 is invalid too
        ({"mass": -0.1}, ("mass",)),
        ({"films": {"c1": 0.3}}, ("films.c", "c0 + c1 + c2")),
        ({"films": {"C1": math.nan}}, ("films.C1", "finite")),
        ({"supply": {"v_max": math.inf}}, ("supply.v_max", "finite")),
        ({"mass": "heavy"}, ("mass", "number")),
        ({"films": {"C1": "1e4"}}, ("films.C1",)),
        ({"supply": {"watchdog_enabled": 1}}, ("supply.watchdog_enabled",)),
        ({"sensors": {"seed": 1.5}}, ("sensors.seed", "integer")),
        ({"films": {"foo": 1.0}}, ("films.foo", "unknown")),
        ({"foo": 1.0}, ("foo", "unknown")),
        ({"films": {"r_m": 0.05}}, ("films.r_m",)),
        ({"films": {"r_m": 0.04}}, ("films.r_m",)),  # r_m == r_M is also invalid
        ({"films.r_M": -1.0}, ("films.r_M",)),  # dotted keys are validated the same way
        ({"environment": {"wall_side": "left"}}, ("environment.wall_side",)),
        ({"initial_delta": 0.02}, ("initial_delta",)),  # |initial_delta| must be < d
    ],
)
def test_invalid_values_raise_naming_the_key(data: dict[str, Any], words: tuple[str]) -> None:
    """Invalid values raise ConfigError with the dotted key in the message."""
    _raises_naming(data, *words)


def test_valid_mapping_is_applied_and_coerced() -> None:
    """Valid values arrive; an int for a float parameter becomes a float."""
    p = from_mapping(PlantParams, {"mass": 1, "films": {"C1": 2.5e4}, "supply": {"v_max": 8e3}})
    assert p.mass == 1.0 and isinstance(p.mass, float)
    assert p.films.C1 == 2.5e4
    assert p.supply.v_max == 8e3
    assert p.films.C2 == FilmParams().C2  # untouched keys keep their default


def test_dotted_keys_equal_nested_keys() -> None:
    """{"films.C1": 1e4} builds the same parameter set as {"films": {"C1": 1e4}}."""
    dotted = from_mapping(PlantParams, {"films.C1": 1e4, "supply.bandwidth_hz": 200.0})
    nested = from_mapping(PlantParams, {"films": {"C1": 1e4}, "supply": {"bandwidth_hz": 200.0}})
    assert dotted == nested
    assert dotted.films.C1 == 1e4
    assert dotted != PlantParams()


def test_with_overrides_applies_and_validates() -> None:
    """with_overrides replaces dotted keys and validates like a file."""
    base = PlantParams()
    new = with_overrides(base, {"films.C1": 2e4, "mass": 0.5})
    assert new.films.C1 == 2e4 and new.mass == 0.5
    assert base.films.C1 == 30488.0  # the original is unchanged
    with pytest.raises(ConfigError, match=r"films\.C1"):
        with_overrides(base, {"films.C1": -1.0})
    with pytest.raises(ConfigError, match=r"films\.c"):
        with_overrides(base, {"films.c0": 0.9})
    with pytest.raises(ConfigError, match=r"films\.nope"):
        with_overrides(base, {"films.nope": 1.0})
    with pytest.raises(ConfigError, match="films"):
        with_overrides(base, {"films": 1.0})  # a whole set is not a leaf


def test_read_yaml_malformed_names_file_and_line(tmp_path: Path) -> None:
    """A syntax error on line 3 is reported with the file name and 'line 3'."""
    path = tmp_path / "bad.yaml"
    path.write_text("mass: 0.1\nphysics_rate_hz: 5000.0\nfilms: C1: 3\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        read_yaml(path)
    assert str(path) in str(info.value)
    assert "line 3" in str(info.value)


def test_read_yaml_missing_file_names_it(tmp_path: Path) -> None:
    """A missing file raises ConfigError naming it."""
    path = tmp_path / "missing.yaml"
    with pytest.raises(ConfigError, match=r"missing\.yaml"):
        read_yaml(path)


def test_ros_parameters_unwraps_node_section() -> None:
    """{plant: {ros__parameters: {...}}} gives the inner mapping; a plain mapping passes."""
    inner = {"mass": 0.2, "films": {"C1": 1e4}}
    assert ros_parameters({"plant": {"ros__parameters": inner}}, "plant") == inner
    assert ros_parameters(inner, "plant") == inner
    assert ros_parameters({"other": {"ros__parameters": inner}}, "plant") == {
        "other": {"ros__parameters": inner}
    }


def test_load_plant_params_ros_form(tmp_path: Path) -> None:
    """A ROS params file with nested and dotted keys loads into PlantParams."""
    path = tmp_path / "plant.yaml"
    path.write_text(
        "plant:\n  ros__parameters:\n    mass: 0.25\n    films.C1: 20000.0\n"
        "    supply:\n      v_max: 8000.0\n",
        encoding="utf-8",
    )
    p = load_plant_params(path)
    assert (p.mass, p.films.C1, p.supply.v_max) == (0.25, 20000.0, 8000.0)


def test_load_plant_params_bad_key_names_file_and_key(tmp_path: Path) -> None:
    """A bad key in a file is reported with the file name and the dotted key."""
    path = tmp_path / "plant.yaml"
    path.write_text("plant:\n  ros__parameters:\n    films:\n      Cx: 1.0\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_plant_params(path)
    assert str(path) in str(info.value)
    assert "films.Cx" in str(info.value)


def test_parse_override_bool_and_decimal() -> None:
    """YAML-syntax values: booleans and decimal floats."""
    assert parse_override("supply.watchdog_enabled=false") == ("supply.watchdog_enabled", False)
    key, value = parse_override("mass=0.5")
    assert key == "mass" and value == 0.5 and isinstance(value, float)
    with pytest.raises(ConfigError):
        parse_override("mass")


def test_parse_override_exponent_gives_float() -> None:
    """'supply.v_max=5e3' gives the float 5000.0 (plain YAML 1.1 would give the string '5e3')."""
    key, value = parse_override("supply.v_max=5e3")
    assert key == "supply.v_max"
    assert isinstance(value, float) and value == 5000.0
    assert with_overrides(PlantParams(), {key: value}).supply.v_max == 5000.0


def test_yaml_file_exponent_without_dot_is_a_number(tmp_path: Path) -> None:
    """A ROS-style value written 3e4 (valid YAML 1.2 / ROS float) loads as 30000.0."""
    path = tmp_path / "plant.yaml"
    path.write_text("films:\n  C1: 3e4\n", encoding="utf-8")
    assert load_plant_params(path).films.C1 == 30000.0


@pytest.mark.parametrize(
    ("key", "modes"),
    [("admissibility", Admissibility), ("observer", ObserverMode), ("dob_variant", DobVariant)],
)
def test_modes_are_the_enums_names(key: str, modes: type[Mode]) -> None:
    """A mode parameter takes exactly its Enum's member names (lower case); a typo is refused
    naming the key; each value maps to its member."""
    spec = {k: s for k, _, s in iter_specs(ControllerParams())}[key]
    assert spec.choices == tuple(m.name.lower() for m in modes)
    for value in spec.choices:
        assert modes.of(getattr(from_mapping(ControllerParams, {key: value}), key)).name == (
            value.upper())  # fmt: skip
    with pytest.raises(ConfigError, match=key):
        from_mapping(ControllerParams, {key: spec.choices[0].replace("_", "-") + "x"})


CONFIG = Path(__file__).resolve().parents[2] / "config"


def test_a_group_takes_a_parameter_file(tmp_path: Path) -> None:
    """``--set plant=FILE``: a plain mapping or the node's params-file section (how the node
    runs is left out, so config/plant.yaml itself is accepted), merged with the other
    overrides in their order."""
    from deva_ros.scenarios import ClosedLoopScenario

    plain = tmp_path / "films.yaml"
    plain.write_text("mass: 0.2\nfilms: {C1: 31000.0, v1: 5.0}\n", encoding="utf-8")
    ros = tmp_path / "ros.yaml"
    ros.write_text("/**/plant:\n  ros__parameters:\n    films:\n      chi: 0.7\n"
                   "/**/controller:\n  ros__parameters:\n    films.chi: 0.5\n    mass: 0.3\n",
                   encoding="utf-8")  # fmt: skip
    sc = with_overrides(ClosedLoopScenario(), {"plant": str(plain), "plant.films.v1": 6.0,
                                               "controller": str(ros)})  # fmt: skip
    assert (sc.plant.mass, sc.plant.films.C1, sc.plant.films.v1) == (0.2, 31000.0, 6.0)
    assert (sc.controller.films.chi, sc.controller.mass) == (0.5, 0.3)
    assert sc.plant.films.C2 == FilmParams().C2  # what the file does not give stays
    sc = with_overrides(ClosedLoopScenario(), {"plant.films.v1": 6.0, "plant": str(ros)})
    assert (sc.plant.films.chi, sc.plant.films.v1) == (0.7, 6.0)
    node_file = with_overrides(ClosedLoopScenario(), {"plant": str(CONFIG / "plant.yaml")})
    assert node_file.plant == PlantParams()


def test_a_group_file_is_checked_like_a_file(tmp_path: Path) -> None:
    from deva_ros.scenarios import ClosedLoopScenario

    bad = tmp_path / "bad.yaml"
    bad.write_text("C1: -1.0\n", encoding="utf-8")
    cases = {
        "plant": (5, "plant: a group: give a parameter file"),
        "controller": (str(CONFIG / "plant.yaml"), "no section for the controller node"),
        "plant.films": (str(bad), "C1: must be >= 0"),
    }
    for key, (value, message) in cases.items():
        with pytest.raises(ConfigError, match=message):
            with_overrides(ClosedLoopScenario(), {key: value})
    with pytest.raises(ConfigError, match=r"plant: .*missing\.yaml: cannot read"):
        with_overrides(ClosedLoopScenario(), {"plant": str(tmp_path / "missing.yaml")})
