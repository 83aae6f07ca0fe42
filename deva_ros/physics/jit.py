"""Optional compilation of the pure-float kernels with numba.

The kernels (``deva_ros.physics.kernels``, ``deva_ros.control.kernels``) are plain Python
functions of floats and tuples of floats. When numba is importable they are compiled on first
use and cached on disk (``cache=True``: later processes load the machine code instead of
compiling it); without numba they run as ordinary Python, same algorithm. Set
``DEVA_ROS_JIT=0`` to force the Python versions (e.g. to compare them).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeVar

F = TypeVar("F", bound=Callable[..., object])

try:
    if os.environ.get("DEVA_ROS_JIT", "1") == "0":
        raise ImportError("disabled by DEVA_ROS_JIT=0")
    from numba import njit as _njit
except ImportError:
    _njit = None

ENABLED = _njit is not None  # kernels are compiled


def kernel(fn: F) -> F:
    """Compile ``fn`` with numba (cached) when available; else return it unchanged."""
    if _njit is None:
        return fn
    return _njit(cache=True, nogil=True)(fn)  # type: ignore[no-any-return]
