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
