"""Typed, validated parameter sets, loaded from YAML.

Every parameter is a dataclass field declared with :func:`param`: default, unit, description
and valid range in one place. The same specs validate YAML files and ``--set`` overrides here
and, later, become ROS parameter descriptors. Nested dataclasses give dotted keys
(``films.C1``), exactly as ROS flattens nested ``ros__parameters``.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml

from deva_ros.errors import ConfigError

T = TypeVar("T")

EPS_0 = 8.85e-12  # F/m, vacuum permittivity as the paper rounds it


@dataclass(frozen=True)
class Spec:
    """Unit, description and valid range of one parameter."""

    unit: str
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    choices: tuple[str, ...] = ()


def param(
    default: Any,
    unit: str,
    description: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    choices: tuple[str, ...] = (),
) -> Any:
    """Declare a parameter field: ``low`` is inclusive unless ``low_open``; ``high`` inclusive."""
    spec = Spec(unit, description, low, high, low_open, choices)
    return field(default=default, metadata={"spec": spec})


def positive(default: float, unit: str, description: str, **kw: Any) -> Any:
    """A parameter that must be > 0."""
    return param(default, unit, description, low=0.0, low_open=True, **kw)


def non_negative(default: float, unit: str, description: str, **kw: Any) -> Any:
    """A parameter that must be >= 0."""
    return param(default, unit, description, low=0.0, **kw)


def _check_value(key: str, value: Any, default: Any, spec: Spec) -> Any:
    """Return ``value`` coerced to the type of ``default``, or raise ConfigError naming ``key``."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        if spec.choices and value not in spec.choices:
            raise ConfigError(f"{key}: {value!r} is not one of {', '.join(spec.choices)}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list of numbers, got {value!r}")
        return tuple(_check_number(f"{key}[{i}]", v, 0.0, spec) for i, v in enumerate(value))
    return _check_number(key, value, default, spec)


def _check_number(key: str, value: Any, default: float, spec: Spec) -> float:
    """Check one number against its Spec (finite, in range); ints stay ints."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key}: expected a number [{spec.unit}], got {value!r}")
    if isinstance(default, int) and not isinstance(value, int):
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    value = type(default)(value)
    if not math.isfinite(value):
        raise ConfigError(f"{key}: must be finite, got {value!r}")
    if spec.low is not None and (value < spec.low or (spec.low_open and value == spec.low)):
        bound = ">" if spec.low_open else ">="
        raise ConfigError(f"{key}: must be {bound} {spec.low:g} {spec.unit}, got {value:g}")
    if spec.high is not None and value > spec.high:
        raise ConfigError(f"{key}: must be <= {spec.high:g} {spec.unit}, got {value:g}")
    return value


def validate_fields(obj: Any, prefix: str = "") -> None:
    """Check every parameter field of a dataclass instance against its Spec (in place)."""
    for f in dataclasses.fields(obj):
        key = prefix + f.name
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(f.type) or dataclasses.is_dataclass(value):
            continue  # nested sets validate themselves in their own __post_init__
        spec = f.metadata.get("spec")
        if spec is None:
            continue
        checked = _check_value(key, value, f.default, spec)
        object.__setattr__(obj, f.name, checked)


class Validated:
    """Mixin: validate every field after construction; subclasses add cross-field checks."""

    def __post_init__(self) -> None:
        validate_fields(self)
        self.check()

    def check(self) -> None:
        """Cross-field checks; raise ConfigError naming the key."""


def unflatten(data: Mapping[str, Any]) -> dict[str, Any]:
    """Expand dotted keys (``films.C1: 1``, as ROS params files allow) into nested mappings."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        node = out
        *parents, leaf = str(key).split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{key}: conflicts with a value given for {part}")
        if isinstance(value, Mapping):
            value = unflatten(value)
            if isinstance(node.get(leaf), dict):
                node[leaf].update(value)
                continue
        node[leaf] = value
    return out


def from_mapping(
    cls: type[T], data: Mapping[str, Any] | None, prefix: str = "", base: T | None = None
) -> T:
    """Build ``cls`` from a nested mapping; keys not given keep the values of ``base``
    (default: ``cls()``). Unknown keys and bad values raise ConfigError naming the key."""
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix.rstrip('.') or 'parameters'}: expected a mapping")
    data = unflatten(data)
    base = cls() if base is None else base
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for name in data:
        if name not in names:
            raise ConfigError(f"{prefix}{name}: unknown key")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        current = getattr(base, name)
        if dataclasses.is_dataclass(current):
            kwargs[name] = from_mapping(type(current), value, f"{prefix}{name}.", current)
        else:
            kwargs[name] = value
    try:
        return dataclasses.replace(base, **kwargs)  # type: ignore[type-var]
    except ConfigError as err:
        if prefix and not str(err).startswith(prefix):
            raise ConfigError(prefix + str(err)) from err
        raise


def to_mapping(obj: Any) -> dict[str, Any]:
    """The nested mapping of a parameter set (inverse of :func:`from_mapping`)."""
    return dataclasses.asdict(obj)


def iter_specs(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any, Spec]]:
    """Yield ``(dotted_key, value, spec)`` for every leaf parameter of a parameter set."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from iter_specs(value, f"{prefix}{f.name}.")
        elif "spec" in f.metadata:
            yield prefix + f.name, value, f.metadata["spec"]


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads exponents without a dot (``5e3``) as floats (YAML 1.2)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.VERBOSE,
    ),
    list("-+0123456789."),
)


def load_yaml_text(text: str) -> Any:
    """Parse YAML text with :class:`_Loader` (numbers like ``5e3`` are floats)."""
    return yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: no arbitrary objects


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``key=value`` (value in YAML syntax, e.g. ``true``, ``1e3``) from a CLI flag."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise ConfigError(f"--set {text!r}: expected key=value")
    try:
        value = load_yaml_text(raw)
    except yaml.YAMLError as err:
        raise ConfigError(f"--set {key}: cannot parse value {raw!r}") from err
    return key.strip(), value


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping; a missing or malformed file raises ConfigError naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read ({err.strerror})") from err
    try:
        data = load_yaml_text(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}: malformed YAML{where}") from err
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


# --- plant parameter sets (MODEL.md §1, §4, §8) -------------------------------------------


@dataclass(frozen=True)
class FilmParams(Validated):
    """Geometry and material of the two identical conical VHB films (MODEL.md §1)."""

    r_M: float = positive(0.040, "m", "ring inner radius r_M")
    r_m: float = positive(0.012, "m", "platform outer radius r_m")
    d: float = positive(0.020, "m", "half ring spacing d; x = d is the OFF-state cone height")
    t0: float = positive(1.5e-3, "m", "undeformed VHB thickness t0")
    lambda_p: float = param(4.0, "1", "equibiaxial pre-stretch lambda_p", low=1.0)
    lambda_r: float = param(1.6, "1", "residual stretch (permanent set) lambda_r", low=1.0)
    eps_r: float = param(4.5, "1", "relative permittivity (eps = eps_r * 8.85e-12 F/m)", low=1.0)
    chi: float = positive(0.6, "1", "Maxwell-force correction chi (Eq 2)")
    C1: float = non_negative(30488.0, "Pa", "Yeoh constant C1 (Eq 6)")
    C2: float = param(151.0, "Pa", "Yeoh constant C2 (Eq 6)")
    C3: float = param(8.0, "Pa", "Yeoh constant C3 (Eq 6)")
    xi: float = positive(0.93, "1", "quasi-static correction xi (Eq 6)")
    c0: float = positive(0.83, "1", "relaxation coefficient c0 = g(inf) (Eq 4)", high=1.0)
    c1: float = param(0.22, "1", "relaxation coefficient c1 (Eq 4)")
    c2: float = param(-0.05, "1", "relaxation coefficient c2 = 1 - c0 - c1 (Eq 4)")
    v1: float = positive(4.30, "1/s", "relaxation rate v1 (Eq 4)")
    v2: float = positive(0.70, "1/s", "relaxation rate v2 (Eq 4)")

    def check(self) -> None:
        if self.r_m >= self.r_M:
            raise ConfigError(f"r_m: must be < r_M ({self.r_M:g} m), got {self.r_m:g}")
        total = self.c0 + self.c1 + self.c2
        if abs(total - 1.0) > 1e-9:
            raise ConfigError(f"c2: c0 + c1 + c2 must equal 1 (g(0) = 1), got {total:.12g}")
        if self.C1 + self.C2 <= 0:
            raise ConfigError("C1: C1 + C2 must be > 0 (positive small-strain stiffness)")

    @property
    def volume(self) -> float:
        """Film volume v = pi (r_M^2 - r_m^2) t0 / lambda_p^2 [m^3]."""
        return math.pi * (self.r_M**2 - self.r_m**2) * self.t0 / self.lambda_p**2

    @property
    def eps(self) -> float:
        """Permittivity eps [F/m]."""
        return self.eps_r * EPS_0

    @property
    def alpha(self) -> float:
        """alpha = chi pi^2 (r_M + r_m)^2 eps / v [N/(m V^2)] (Eq 11)."""
        return self.chi * math.pi**2 * (self.r_M + self.r_m) ** 2 * self.eps / self.volume


@dataclass(frozen=True)
class SupplyParams(Validated):
    """One high-voltage supply per film (MODEL.md §8); both supplies share these settings."""

    v_max: float = positive(10000.0, "V", "output limit; commands are clamped to [0, v_max]")
    bandwidth_hz: float = positive(500.0, "Hz", "first-order response corner frequency")
    slew_rate: float = positive(2.0e6, "V/s", "output slew-rate limit")
    watchdog_enabled: bool = param(True, "", "ramp to 0 V when commands stop arriving")
    watchdog_timeout: float = positive(0.05, "s", "command age that triggers the watchdog")
    watchdog_ramp_rate: float = positive(5.0e4, "V/s", "ramp-down rate once the watchdog fires")
    breakdown_check: bool = param(True, "", "trip a supply when V/t exceeds the breakdown field")
    breakdown_field: float = positive(150e6, "V/m", "breakdown field of pre-stretched VHB")


@dataclass(frozen=True)
class EnvironmentParams(Validated):
    """Interaction force F_int = external force + optional one-sided contact spring/damper."""

    external_force: float = param(0.0, "N", "constant externally applied force (+ pushes delta+)")
    contact_enabled: bool = param(False, "", "enable the contact wall")
    wall_position: float = param(0.01, "m", "wall position in delta")
    wall_side: str = param(
        "positive", "", "side of the wall that blocks", choices=("positive", "negative")
    )
    wall_stiffness: float = non_negative(1000.0, "N/m", "contact stiffness")
    wall_damping: float = non_negative(0.0, "N s/m", "contact damping (only while in contact)")


@dataclass(frozen=True)
class SensorParams(Validated):
    """Position encoder and load cell: quantisation and white noise, off by default."""

    position_resolution: float = non_negative(0.0, "m", "encoder step (0 = ideal)")
    position_noise: float = non_negative(0.0, "m", "position noise standard deviation")
    force_resolution: float = non_negative(0.0, "N", "load-cell step (0 = ideal)")
    force_noise: float = non_negative(0.0, "N", "load-cell noise standard deviation")
    seed: int = param(0, "", "seed of the noise generator", low=0)


@dataclass(frozen=True)
class PlantParams(Validated):
    """Everything the plant simulation needs (MODEL.md §1-4, §8)."""

    mass: float = non_negative(0.1, "kg", "inertial load m on the output (0 = quasi-static)")
    physics_rate_hz: float = param(5000.0, "Hz", "integrator sub-step rate", low=10.0)
    initial_delta: float = param(0.0, "m", "initial output position (films relaxed there)")
    films: FilmParams = field(default_factory=FilmParams)
    supply: SupplyParams = field(default_factory=SupplyParams)
    environment: EnvironmentParams = field(default_factory=EnvironmentParams)
    sensors: SensorParams = field(default_factory=SensorParams)

    def check(self) -> None:
        if abs(self.initial_delta) >= self.films.d:
            raise ConfigError(f"initial_delta: must be inside (-d, d), got {self.initial_delta:g}")
