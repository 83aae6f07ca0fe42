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
from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any, TypeVar, cast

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
    from numba.core import config as _config

    config: Any = _config  # numba sets its options (CACHE_DIR, ...) on this module at run time
    base = Path(config.CACHE_DIR) if config.CACHE_DIR else PACKAGE / "__pycache__"
    config.CACHE_DIR = str(base / f"numba-{cache_key()}")


try:
    if os.environ.get("DEVA_ROS_JIT", "1") == "0":
        raise ImportError("disabled by DEVA_ROS_JIT=0")
    import numba
    from numba.np.unsafe.ndarray import to_fixed_tuple as _to_fixed_tuple

    # numba's own types (Dispatcher, an intrinsic) are not the Python functions they stand in
    # for; to the callers these names are what the pure-Python fallbacks below are.
    _njit: Callable[..., Any] | None = numba.njit
    prange: Callable[[int], Iterable[int]] = numba.prange
    to_fixed_tuple: Callable[[Any, int], tuple[Any, ...]] = cast(Any, _to_fixed_tuple)

    _use_keyed_cache()
except ImportError:
    _njit = None
    prange = range

    def _python_to_fixed_tuple(array: Any, n: int) -> tuple[Any, ...]:
        return tuple(array[:n])

    to_fixed_tuple = _python_to_fixed_tuple


ENABLED = _njit is not None  # kernels are compiled
__all__ = [
    "ENABLED", "cache_key", "direct", "kernel", "parallel_kernel", "prange", "shared",
    "to_fixed_tuple",
]  # fmt: skip


def kernel(fn: F) -> F:
    """Compile ``fn`` with numba (cached) when available; else return it unchanged."""
    if _njit is None:
        return fn
    return cast(F, _njit(cache=True, nogil=True, error_model="numpy")(fn))


def parallel_kernel(fn: F) -> F:
    """As :func:`kernel`, with its ``prange`` loop spread over every core (numba's threading
    layer); compiled only where it is first called (the ROS nodes never call one)."""
    if _njit is None:
        return fn
    return cast(F, _njit(cache=True, nogil=True, error_model="numpy", parallel=True)(fn))


def shared(n: int) -> AbstractContextManager[object]:
    """Around a parallel kernel's call: its ``prange`` over n items is handed out in chunks of
    at most n / (8 threads), each taken by the next idle thread (numba's default splits the
    range into one fixed part per thread: a thread slowed by other work would hold the
    others up)."""
    if _njit is None:
        return contextlib.nullcontext()
    import numba

    chunks: AbstractContextManager[object] = numba.parallel_chunksize(
        max(1, n // (8 * numba.get_num_threads()))
    )
    return chunks


def direct(fn: F) -> F:
    """A kernel for one hot Python call site whose argument types never change (the classes'
    per-period calls): the first call compiles or loads it as usual, later calls go straight
    to that compiled version, skipping numba's type dispatch (which costs about 1 us per field
    of a named tuple on every call)."""
    if _njit is None:
        return fn
    dispatcher: Any = fn  # a numba Dispatcher (kernel() compiled it): overloads, typeof_pyval
    entry: Callable[..., Any] | None = None

    def call(*args: Any) -> Any:
        nonlocal entry
        if entry is not None:
            return entry(*args)
        result = fn(*args)
        compiled = dispatcher.overloads.get(tuple(dispatcher.typeof_pyval(a) for a in args))
        entry = fn if compiled is None else compiled.entry_point
        return result

    return cast(F, call)
