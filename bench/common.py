"""Shared plumbing of the benchmarks: each ``bench/bench_<name>.py`` measures one thing against
a baseline measured in the same run and writes its section of ``bench/RESULTS.md``.

A benchmark script calls :func:`write_section` with its table; ``bench/run.py`` (``make bench``)
runs every script and assembles the sections into ``bench/RESULTS.md``. Figures are ratios
against the same-run baseline: the machine is shared and noisy, absolute times are not kept.
"""

from __future__ import annotations

import os
import platform
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
SECTIONS_DIR = BENCH_DIR / "results"  # one markdown file per benchmark (git-ignored)


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    """The shortest wall time [s] of ``repeat`` calls of ``fn`` (the least disturbed one)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A markdown table; floats with 3 significant digits."""

    def cell(value: object) -> str:
        return f"{value:.3g}" if isinstance(value, float) else str(value)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def write_section(name: str, title: str, body: str) -> Path:
    """Write (and print) the section ``name`` of RESULTS.md: a title, the command that
    produced it, and ``body`` (tables and notes in markdown)."""
    script = os.path.relpath(sys.argv[0], BENCH_DIR.parent)
    command = "python " + shlex.join([script, *sys.argv[1:]])
    measured = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    text = f"## {title}\n\n`{command}` (measured {measured})\n\n{body.strip()}\n"
    SECTIONS_DIR.mkdir(exist_ok=True)
    path = SECTIONS_DIR / f"{name}.md"
    path.write_text(text, encoding="utf-8")
    print(text)
    return path


def machine() -> str:
    """One line about where the figures were measured."""
    return (
        f"{platform.python_implementation()} {platform.python_version()}, "
        f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start"
    )
