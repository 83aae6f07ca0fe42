"""Optional compilation of the pure-float kernels with numba.

The kernels (``deva_ros.physics.kernels``, ``deva_ros.control.kernels``, ``deva_ros.sim.loop``)
are plain Python functions of floats, named tuples and arrays. When numba is importable they
are compiled on first use and cached on disk (``cache=True``: later processes load the
machine code instead of compiling it); without numba they run as ordinary Python, same
algorithm. Set ``DEVA_ROS_JIT=0`` to force the Python versions (e.g. to compare them).
numba checks a cached kernel against its own file only, not against the kernels it calls in
other modules; so the cache lives in ``deva_ros/__pycache__/numba-<key>``, the key a hash of
every module kernels are built from (KERNEL_SOURCES): editing any of them compiles afresh.
Arithmetic follows IEEE (``error_model="numpy"``: a division by zero gives inf or nan, which
the callers' finiteness checks catch, as they catch an overflow).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import TypeVar

F = TypeVar("F", bound=Callable[..., object])
PACKAGE = Path(__file__).resolve().parents[1]
KERNEL_SOURCES = ("physics", "control", "sim", "params.py", "scenarios.py")  # under PACKAGE


def cache_key(package: Path = PACKAGE) -> str:
    """A hash of the kernels' source modules (KERNEL_SOURCES, every .py file in them)."""
    digest = hashlib.sha256()
    for entry in KERNEL_SOURCES:
        path = package / entry
        for source in sorted(path.glob("*.py")) if path.is_dir() else [path]:
            digest.update(source.relative_to(package).as_posix().encode() + b"\0")
            digest.update(source.read_bytes())
    return digest.hexdigest()[:16]


def _use_keyed_cache() -> None:
    """Point numba's cache at deva_ros/__pycache__/numba-<cache_key()> (a user's own
    NUMBA_CACHE_DIR is kept as the base); where it cannot be written, numba falls back to its
    usual places (an installed package, whose sources do not change)."""
    from numba.core import config

    base = Path(config.CACHE_DIR) if config.CACHE_DIR else PACKAGE / "__pycache__"
    config.CACHE_DIR = str(base / f"numba-{cache_key()}")


try:
    if os.environ.get("DEVA_ROS_JIT", "1") == "0":
        raise ImportError("disabled by DEVA_ROS_JIT=0")
    from numba import njit as _njit
    from numba import prange
    from numba.np.unsafe.ndarray import to_fixed_tuple

    _use_keyed_cache()
except ImportError:
    _njit = None
    prange = range

    def to_fixed_tuple(array, n):  # type: ignore[no-untyped-def]
        return tuple(array[:n])


ENABLED = _njit is not None  # kernels are compiled
__all__ = [
    "ENABLED", "cache_key", "direct", "kernel", "parallel_kernel", "prange", "shared",
    "to_fixed_tuple",
]  # fmt: skip


def kernel(fn: F) -> F:
    """Compile ``fn`` with numba (cached) when available; else return it unchanged."""
    if _njit is None:
        return fn
    return _njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[no-any-return]


def parallel_kernel(fn: F) -> F:
    """As :func:`kernel`, with its ``prange`` loop spread over every core (numba's threading
    layer); compiled only where it is first called (the ROS nodes never call one)."""
    if _njit is None:
        return fn
    compiled = _njit(cache=True, nogil=True, error_model="numpy", parallel=True)(fn)
    return compiled  # type: ignore[no-any-return]


def shared(n: int) -> AbstractContextManager[object]:
    """Around a parallel kernel's call: its ``prange`` over n items is handed out in chunks of
    at most n / (8 threads), each taken by the next idle thread (numba's default splits the
    range into one fixed part per thread: a thread slowed by other work would hold the
    others up)."""
    if _njit is None:
        return contextlib.nullcontext()
    import numba

    return numba.parallel_chunksize(max(1, n // (8 * numba.get_num_threads())))


def direct(fn: F) -> F:
    """A kernel for one hot Python call site whose argument types never change (the classes'
    per-period calls): the first call compiles or loads it as usual, later calls go straight
    to that compiled version, skipping numba's type dispatch (which costs about 1 us per field
    of a named tuple on every call)."""
    if _njit is None:
        return fn
    entry = None

    def call(*args):  # type: ignore[no-untyped-def]
        nonlocal entry
        if entry is not None:
            return entry(*args)
        result = fn(*args)
        compiled = fn.overloads.get(tuple(fn.typeof_pyval(a) for a in args))  # type: ignore[attr-defined]
        entry = fn if compiled is None else compiled.entry_point
        return result

    return call  # type: ignore[return-value]
