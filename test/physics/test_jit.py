"""numba's kernel cache is keyed by every kernel source (deva_ros.physics.jit): numba itself
checks a cached kernel against its own file only, so a change to a kernel it calls in another
module (e.g. the DOB in control/kernels.py, inlined into the fused loop of sim/loop.py) would
otherwise run the old machine code."""

from __future__ import annotations

import shutil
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
