"""What a sweep runs: grid axes, Monte-Carlo spreads and fixed values over one closed-loop
scenario, and the members (one scenario each) they make.

Keys are the dotted keys of ``sim --set`` (``b.offset``, ``plant.films.C1``). A grid axis is
``KEY=START:STOP:STEP`` (STOP included when on the step) or ``KEY=V1,V2,...``; ``K1,K2=...``
ties several keys to the same values. A spread is ``KEY=REL[,uniform|normal]``: member j
gets ``value * (1 + REL z_j)`` with z uniform in [-1, 1] or standard normal, drawn from a
stream of its own per key (seeded by ``--seed`` and the key), so member j is the same for
any N and whatever other spreads are given. Grid cells vary slowest (first axis slowest),
Monte-Carlo members fastest; every cell sees the same draws. When c0 or c1 of a film set
varies and its c2 is not given, c2 = 1 - c0 - c1 follows (g(0) = 1, MODEL.md §2).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from decimal import ROUND_FLOOR, Decimal, InvalidOperation
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deva_ros.config_files import with_overrides
from deva_ros.errors import ConfigError
from deva_ros.params import iter_specs, load_yaml_text, parse_override
from deva_ros.scenarios import ClosedLoopScenario, load_scenario

MAX_AXIS_VALUES = 100_000
DEFAULT_RECORD_EVERY = 10
NOT_SHARED = ("kind", "description", "plant", "controller")  # may differ within a batch


class Distribution(enum.Enum):
    """How a Monte-Carlo factor 1 + REL z is drawn."""

    UNIFORM = "uniform"  # z uniform in [-1, 1]
    NORMAL = "normal"  # z standard normal: REL is the relative standard deviation


@dataclass(frozen=True)
class SweepSpec:
    """A sweep as given on the command line (the texts are kept: they are the record)."""

    scenario: str  # name in config/scenarios or path to a scenario YAML
    sets: tuple[str, ...] = ()  # KEY=VALUE, as ``sim --set``
    grids: tuple[str, ...] = ()  # KEY=START:STOP:STEP or KEY=V1,V2,...
    spreads: tuple[str, ...] = ()  # KEY=REL[,uniform|normal]
    samples: int = 0  # --monte-carlo N (0: no Monte-Carlo)
    seed: int = 0
    record_every: int = DEFAULT_RECORD_EVERY  # periods between recorded samples

    def to_json(self) -> dict[str, Any]:
        """The spec as JSON-ready values (lists for the tuples)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SweepSpec:
        """Inverse of :meth:`to_json`."""
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v
                                  for k, v in data.items() if k in names}  # fmt: skip
        return cls(**kwargs)


@dataclass(frozen=True)
class Axis:
    """A grid axis: the key(s) set to each value (several keys: tied to the same value)."""

    name: str  # the key text exactly as given: the table's column
    keys: tuple[str, ...]
    values: tuple[Any, ...]  # validated (coerced to each parameter's type)


@dataclass(frozen=True)
class Spread:
    """A Monte-Carlo spread of one real-valued parameter."""

    key: str
    rel: float  # REL of the factor 1 + REL z
    distribution: Distribution
    nominal: float  # the parameter's value in the base scenario

    def draws(self, seed: int, n: int) -> NDArray[np.float64]:
        """z of members 0 .. n-1: a stream of this key's own (the first n of any longer run)."""
        rng = np.random.default_rng([seed, zlib.crc32(self.key.encode())])
        if self.distribution is Distribution.UNIFORM:
            return rng.uniform(-1.0, 1.0, n)
        return rng.standard_normal(n)


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: the base scenario (with ``--set`` applied) and what varies."""

    spec: SweepSpec
    base: ClosedLoopScenario
    axes: tuple[Axis, ...]
    spreads: tuple[Spread, ...]
    derived: tuple[str, ...]  # keys that follow others (films c2 = 1 - c0 - c1)
    values: NDArray[np.float64] = field(repr=False)  # (samples, spreads): drawn values

    @property
    def cells(self) -> int:
        """Number of grid cells (1 without a grid)."""
        return math.prod(len(a.values) for a in self.axes)

    @property
    def samples(self) -> int:
        """Monte-Carlo members per cell (1 without Monte-Carlo)."""
        return max(self.spec.samples, 1)

    @property
    def size(self) -> int:
        """Number of members."""
        return self.cells * self.samples

    @property
    def columns(self) -> tuple[str, ...]:
        """The parameter columns of the table: axes, spreads, derived keys."""
        return (*(a.name for a in self.axes), *(s.key for s in self.spreads), *self.derived)

    def cell(self, i: int) -> tuple[int, ...]:
        """Grid index (one per axis) of member i."""
        shape = [len(a.values) for a in self.axes]
        return tuple(int(k) for k in np.unravel_index(i // self.samples, shape)) if shape else ()

    def overrides(self, i: int) -> dict[str, Any]:
        """The dotted-key values that make member i out of the base scenario."""
        out: dict[str, Any] = {}
        for axis, k in zip(self.axes, self.cell(i), strict=True):
            out.update(dict.fromkeys(axis.keys, axis.values[k]))
        if self.spreads:
            row = self.values[i % self.samples]
            out.update((s.key, float(v)) for s, v in zip(self.spreads, row, strict=True))
        for key in self.derived:  # ...films.c2 = 1 - c0 - c1
            parent = key.rsplit(".", 1)[0]
            c0, c1 = (out.get(f"{parent}.{c}", value_of(self.base, f"{parent}.{c}"))
                      for c in ("c0", "c1"))  # fmt: skip
            out[key] = 1.0 - c0 - c1
        return out

    def member(self, i: int) -> ClosedLoopScenario:
        """Member i (validated); a value the parameter declarations refuse raises
        ConfigError naming the key and the member."""
        if not 0 <= i < self.size:
            raise ConfigError(f"member {i}: the sweep has members 0 .. {self.size - 1}")
        overrides = self.overrides(i)
        try:
            return apply_overrides(self.base, overrides)
        except ConfigError as err:
            given = ", ".join(f"{k}={_text(v)}" for k, v in overrides.items())
            raise ConfigError(f"member {i} ({given}): {err}") from err

    @cached_property
    def members(self) -> list[ClosedLoopScenario]:
        """Every member, in table order (built once)."""
        return [self.member(i) for i in range(self.size)]

    def pick(self, indices: Sequence[int]) -> list[ClosedLoopScenario]:
        """Members ``indices``: from :attr:`members` when those are built, else built now."""
        built = self.__dict__.get("members")  # the cached_property's value, if computed
        return [built[i] if built is not None else self.member(i) for i in indices]

    def parameters(self, i: int) -> dict[str, Any]:
        """Member i's values of the parameter columns (non-scalar values as text)."""
        over = self.overrides(i)
        out = {a.name: over[a.keys[0]] for a in self.axes}
        out.update((k, over[k]) for k in (*(s.key for s in self.spreads), *self.derived))
        return {k: _text(v) if isinstance(v, tuple) else v for k, v in out.items()}


def apply_overrides(base: ClosedLoopScenario, overrides: dict[str, Any]) -> ClosedLoopScenario:
    """``config_files.with_overrides`` for keys known to exist (each was checked by it once): the
    same nested ``dataclasses.replace``, every level validated by its own ``__post_init__``
    (equal results, errors prefixed by the key path the same way), without copying the
    whole scenario into a mapping first (about 3x faster: members are built serially)."""
    tree: dict[str, Any] = {}
    for key, value in overrides.items():
        node = tree
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return _replace(base, tree, "")


def _replace(obj: Any, tree: dict[str, Any], prefix: str) -> Any:
    kwargs = {name: _replace(getattr(obj, name), sub, f"{prefix}{name}.")
              if isinstance(sub, dict) else sub for name, sub in tree.items()}  # fmt: skip
    try:
        return dataclasses.replace(obj, **kwargs)
    except ConfigError as err:
        if prefix and not str(err).startswith(prefix):
            raise ConfigError(prefix + str(err)) from err
        raise


def value_of(obj: Any, key: str) -> Any:
    """The value of a dotted key in a parameter set."""
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def _text(value: Any) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    return str(value).lower() if isinstance(value, bool) else str(value)


# --- parsing --------------------------------------------------------------------------------


def split_top_level(text: str) -> list[str]:
    """Split at the commas that are not inside [...] (list values stay whole)."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def _range_values(name: str, text: str) -> list[Any]:
    """START:STOP:STEP -> the values, STOP included when on the step (exact decimals)."""
    parts = [p.strip() for p in text.split(":")]
    if len(parts) != 3:
        raise ConfigError(f"--grid {name}: expected START:STOP:STEP, got {text!r}")
    try:
        start, stop, step = (Decimal(p) for p in parts)
    except InvalidOperation as err:
        raise ConfigError(f"--grid {name}: START:STOP:STEP must be numbers, got {text!r}") from err
    if not all(x.is_finite() for x in (start, stop, step)):
        raise ConfigError(f"--grid {name}: START:STOP:STEP must be finite, got {text!r}")
    if step <= 0 or stop < start:
        raise ConfigError(f"--grid {name}: needs STEP > 0 and STOP >= START, got {text!r}")
    count = int(((stop - start) / step).to_integral_value(rounding=ROUND_FLOOR)) + 1
    if count > MAX_AXIS_VALUES:
        raise ConfigError(f"--grid {name}: {count} values (at most {MAX_AXIS_VALUES})")
    integral = not any(c in p for p in parts for c in ".eE")
    cast = int if integral else float
    return [cast(start + k * step) for k in range(count)]


def parse_axis(text: str, base: ClosedLoopScenario) -> Axis:
    """``KEY[,KEY...]=START:STOP:STEP`` or ``KEY[,KEY...]=V1,V2,...`` -> a validated Axis."""
    name, sep, values_text = text.partition("=")
    name, values_text = name.strip(), values_text.strip()
    keys = tuple(k.strip() for k in name.split(","))
    if not sep or not values_text or not all(keys):
        raise ConfigError(f"--grid {text!r}: expected KEY=START:STOP:STEP or KEY=V1,V2,...")
    if ":" in values_text and not values_text.startswith("["):
        raw = _range_values(name, values_text)
    else:
        texts = split_top_level(values_text)
        if not all(texts):
            raise ConfigError(f"--grid {name}: empty value in {values_text!r}")
        raw = [load_yaml_text(t) for t in texts]
    values = []
    for value in raw:
        try:  # each value alone on the base: errors name the key
            member = with_overrides(base, dict.fromkeys(keys, value))
        except ConfigError as err:
            raise ConfigError(f"--grid {err}") from err
        values.append(value_of(member, keys[0]))
    if len(set(map(repr, values))) != len(values):
        raise ConfigError(f"--grid {name}: a value is given twice")
    return Axis(name, keys, tuple(values))


def parse_spread(text: str, base: ClosedLoopScenario) -> Spread:
    """``KEY=REL[,uniform|normal]`` -> a validated Spread of a real-valued parameter."""
    key, sep, rest = text.partition("=")
    key = key.strip()
    rel_text, _, kind = (p.strip() for p in rest.partition(","))
    if not sep or not key or not rel_text:
        raise ConfigError(f"--spread {text!r}: expected KEY=REL[,uniform|normal]")
    try:
        rel = float(rel_text)
    except ValueError as err:
        raise ConfigError(f"--spread {key}: REL must be a number, got {rel_text!r}") from err
    if not math.isfinite(rel) or rel < 0.0:
        raise ConfigError(f"--spread {key}: REL must be finite and >= 0, got {rel_text}")
    choices = [d.value for d in Distribution]
    if kind and kind not in choices:
        raise ConfigError(f"--spread {key}: {kind!r} is not one of {', '.join(choices)}")
    leaves = {k: v for k, v, _ in iter_specs(base)}
    if key not in leaves:
        raise ConfigError(f"--spread {key}: unknown key")
    nominal = leaves[key]
    if isinstance(nominal, bool) or not isinstance(nominal, float):
        raise ConfigError(f"--spread {key}: a relative spread needs a real-valued parameter, "
                          f"{key} is {_text(nominal)}")  # fmt: skip
    if nominal == 0.0:
        raise ConfigError(f"--spread {key}: is 0 in the scenario; a relative spread changes "
                          "nothing (use --grid)")  # fmt: skip
    return Spread(key, rel, Distribution(kind or "uniform"), nominal)


def _derived(varied: Sequence[str], given: set[str], base: ClosedLoopScenario) -> list[str]:
    """The c2 keys that follow varied c0 / c1 keys (not given themselves)."""
    leaves = {k for k, _, _ in iter_specs(base)}
    out = []
    for key in varied:
        parent, _, leaf = key.rpartition(".")
        c2 = f"{parent}.c2" if parent else "c2"
        if leaf in ("c0", "c1") and c2 in leaves and c2 not in given and c2 not in out:
            out.append(c2)
    return out


def build(
    spec: SweepSpec, base: ClosedLoopScenario | None = None, *, check_members: bool = True
) -> Sweep:
    """Validate a spec and make its Sweep (``base``: the scenario with ``--set`` applied, as
    stored by an earlier run; default: loaded from ``spec.scenario``). With
    ``check_members`` every member is built here, so that any value the declarations refuse
    is refused before any work starts; errors (ConfigError) name the key."""
    if base is None:
        overrides = dict(parse_override(s) for s in spec.sets)
        loaded = load_scenario(spec.scenario, overrides)
        if not isinstance(loaded, ClosedLoopScenario):
            raise ConfigError(f"{spec.scenario}: is a {loaded.kind} scenario; sweep runs "
                              "closed-loop scenarios")  # fmt: skip
        base = loaded
    if spec.samples < 0:
        raise ConfigError(f"--monte-carlo: must be >= 1, got {spec.samples}")
    if spec.record_every < 1:
        raise ConfigError(f"--record-every: must be >= 1, got {spec.record_every}")
    if bool(spec.samples) != bool(spec.spreads):
        raise ConfigError("--monte-carlo N and --spread KEY=REL go together")
    if not spec.grids and not spec.samples:
        raise ConfigError("nothing to sweep: give --grid and/or --monte-carlo with --spread")
    steps = round(base.duration / base.controller.period)
    if steps < 2 * spec.record_every:
        raise ConfigError(f"--record-every: {spec.record_every} leaves fewer than 2 samples of "
                          f"the {steps} control periods of a run")  # fmt: skip
    axes = tuple(parse_axis(g, base) for g in spec.grids)
    spreads = tuple(parse_spread(s, base) for s in spec.spreads)
    set_keys = [parse_override(s)[0] for s in spec.sets]
    varied = [k for a in axes for k in a.keys] + [s.key for s in spreads]
    seen: set[str] = set()
    for key in set_keys + varied:
        if key in seen:
            raise ConfigError(f"{key}: given more than once (--set, --grid, --spread)")
        seen.add(key)
    derived = tuple(_derived(varied, seen, base))
    n = max(spec.samples, 1)
    values = np.column_stack(
        [s.nominal * (1.0 + s.rel * s.draws(spec.seed, n)) for s in spreads]
    ) if spreads else np.empty((n, 0))  # fmt: skip
    sweep = Sweep(spec, base, axes, spreads, derived, values)
    if check_members:
        _ = sweep.members  # refuse any invalid member before any work
    return sweep


# --- grouping into batches ------------------------------------------------------------------


def group_key(member: ClosedLoopScenario) -> tuple[Any, ...]:
    """What the members of one batch share: the scenario's timing and profiles (every field
    but the plant and the controller) and the control and physics rates."""
    shared = tuple(getattr(member, f.name) for f in dataclasses.fields(member)
                   if f.name not in NOT_SHARED)  # fmt: skip
    return (*shared, member.controller.control_rate_hz, member.plant.physics_rate_hz)


def plan_chunks(members: Sequence[ClosedLoopScenario], chunk_size: int) -> list[list[int]]:
    """Member indices per chunk: the members of one group (same :func:`group_key`) in
    pieces of at most ``chunk_size``, groups in the order of their first member."""
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, member in enumerate(members):
        groups.setdefault(group_key(member), []).append(i)
    return [g[k : k + chunk_size] for g in groups.values() for k in range(0, len(g), chunk_size)]


def auto_chunk_size(
    members: Sequence[ClosedLoopScenario], workers: int, record_every: int,
    memory: float = 256e6,
) -> int:  # fmt: skip
    """Members per chunk: the largest group over 2 chunks per worker thread (big batches run
    fastest per member), at most what keeps a chunk's records under ``memory`` bytes."""
    sizes: dict[tuple[Any, ...], int] = {}
    for m in members:
        key = group_key(m)
        sizes[key] = sizes.get(key, 0) + 1
    largest = max(sizes.values())
    first = members[0]
    recorded = math.ceil(round(first.duration / first.controller.period) / record_every)
    per_member = 8.0 * 8 * max(recorded, 1)  # BatchResult: 8 arrays of float64 / bool
    cap = max(1, int(memory // per_member))
    return max(1, min(math.ceil(largest / (2 * max(workers, 1))), cap))


def support_cases(sweep: Sweep) -> list[tuple[str, ClosedLoopScenario]]:
    """What to try on the batch path before any work, each labelled by what the user gave:
    the scenario with its --set values, each grid value alone on it, member 0."""
    spec = sweep.spec
    sets = f" with --set {', '.join(spec.sets)}" if spec.sets else ""
    cases = [(f"scenario {spec.scenario}{sets}", sweep.base)]
    for axis in sweep.axes:
        for value in axis.values:
            scenario = with_overrides(sweep.base, dict.fromkeys(axis.keys, value))
            cases.append((f"--grid {axis.name}={_text(value)}", scenario))
    cases.append(("member 0", sweep.member(0)))
    return cases
