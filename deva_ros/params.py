"""The parameter framework: typed, validated parameter sets, and the YAML they are read from.

Every parameter is a dataclass field declared with :func:`param`: default, unit, description
and valid range in one place. The same specs validate YAML files and ``--set`` overrides and
become the nodes' ROS parameter descriptors. Nested dataclasses give dotted keys
(``films.C1``), exactly as ROS flattens nested ``ros__parameters``. The sets live beside their
owners (``physics.params``, ``control.params``, ``node_params``); ``config_files`` reads,
overrides and writes parameter files.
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
    number = type(default)(value)
    if not math.isfinite(number):
        raise ConfigError(f"{key}: must be finite, got {number!r}")
    if spec.low is not None and (number < spec.low or (spec.low_open and number == spec.low)):
        bound = ">" if spec.low_open else ">="
        raise ConfigError(f"{key}: must be {bound} {spec.low:g} {spec.unit}, got {number:g}")
    if spec.high is not None and number > spec.high:
        raise ConfigError(f"{key}: must be <= {spec.high:g} {spec.unit}, got {number:g}")
    return number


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
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]  # T: any dataclass, no Protocol for it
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
        return dataclasses.replace(base, **kwargs)  # type: ignore[type-var]  # T: as above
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
