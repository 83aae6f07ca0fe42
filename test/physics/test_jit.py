"""numba's kernel cache is keyed by every kernel source (deva_ros.physics.jit): numba itself
checks a cached kernel against its own file only, so a change to a kernel it calls in another
module (e.g. the DOB in control/kernels.py, inlined into the fused loop of sim/loop.py) would
otherwise run the old machine code."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from numba.core import config

from deva_ros.physics import jit


def test_the_cache_key_follows_every_kernel_source_and_only_those(tmp_path: Path) -> None:
    package = tmp_path / "deva_ros"
    shutil.copytree(jit.PACKAGE, package, ignore=shutil.ignore_patterns("__pycache__"))
    key = jit.cache_key(package)
    assert key == jit.cache_key(jit.PACKAGE)  # the sources' bytes, not where they are
    for name in ("control/kernels.py", "sim/loop.py", "physics/kernels.py", "params.py"):
        source = package / name
        original = source.read_bytes()
        source.write_bytes(original + b"\n# edited\n")
        assert jit.cache_key(package) != key, f"an edit of {name} keeps the cache"
        source.write_bytes(original)
    (package / "cli" / "sim.py").write_bytes(b"# edited\n")  # no kernel in it
    assert jit.cache_key(package) == key


def test_numba_caches_the_kernels_under_the_key() -> None:
    assert jit.ENABLED, "numba is a pinned dependency: the kernels must be compiled"
    assert Path(config.CACHE_DIR).name == f"numba-{jit.cache_key()}"


# In a fresh interpreter: the real-time plant's warm-up (Plant.load_kernels, what the plant
# node runs on configure), then what its periods call. It prints the compiled versions
# (overloads) of every deva_ros kernel after each; numba loads a version on its first call
# (milliseconds from its cache, far more compiling), so a period that adds one stalls.
WARM_THEN_LOOP = """
import sys
from numba.core.registry import CPUDispatcher
from deva_ros.node_params import PlantNodeParams
from deva_ros.physics.plant import Plant

def loaded():
    return sum(len(value.overloads) for name, module in list(sys.modules.items())
               if name.startswith("deva_ros.") for value in list(vars(module).values())
               if isinstance(value, CPUDispatcher))

params = PlantNodeParams()
plant = Plant(params)
plant.load_kernels(1.0 / params.sensor_rate_hz)
warm = loaded()
for k in range(3):
    plant.measure()
    plant.command(1000.0 + k, 250.0)
    plant.set_inputs(external_force=0.01 * k)
    plant.step(1.0 / params.sensor_rate_hz)
    plant.state
print(warm, loaded())
"""


def test_the_plants_warm_up_loads_every_kernel_its_periods_call() -> None:
    """After Plant.load_kernels, commands, forces, steps and states load no kernel: the
    real-time loop's first periods do not stall (the first command used to load one: about
    4 ms from numba's cache, 140 ms when it compiled, 70 missed periods in a bringup)."""
    assert jit.ENABLED, "numba is a pinned dependency: the kernels must be compiled"
    run = subprocess.run([sys.executable, "-c", WARM_THEN_LOOP], capture_output=True,
                         text=True, timeout=300, check=True)  # fmt: skip
    warm, after = map(int, run.stdout.split())
    assert warm > 0 and after == warm, run.stdout
