"""A one-line progress bar for long runs, shown only when the stream is a terminal."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


def progress_bar(label: str, stream: TextIO | None = None) -> Callable[[float], None] | None:
    """A callback taking the fraction done (0..1), or None when not on a terminal."""
    out = stream or sys.stdout
    if not out.isatty():
        return None
    start = time.monotonic()

    def show(fraction: float) -> None:
        filled = int(30 * fraction)
        elapsed = time.monotonic() - start
        eta = elapsed * (1.0 - fraction) / fraction if fraction > 0.0 else 0.0
        bar = "#" * filled + "-" * (30 - filled)
        out.write(f"\r{label} [{bar}] {100 * fraction:5.1f}%  eta {eta:5.1f} s")
        if fraction >= 1.0:
            out.write("\n")
        out.flush()

    return show


COMPILE_SECONDS = "10-20"  # s to compile the kernels on the 2-core machine (bench/RESULTS.md)


def note_compiling(kernel: object, prog: str, stream: TextIO | None = None) -> bool:
    """Say on one line (stderr) that ``kernel`` is about to be compiled, when numba has no
    machine code cached for it yet (the first run after an install or a change of the
    source); whether it said so."""
    from deva_ros.physics import jit

    try:  # numba's cache index: empty when nothing (valid) is cached for this function
        cached = bool(kernel._cache._cache_file._load_index())  # type: ignore[attr-defined]  # numba Dispatcher internals, untyped
    except (AttributeError, OSError, ValueError, TypeError):
        return False
    if not jit.ENABLED or cached:
        return False
    print(f"{prog}: compiling the kernels once (about {COMPILE_SECONDS} s; later runs load them "
          "from numba's cache)", file=stream or sys.stderr, flush=True)  # fmt: skip
    return True
