"""Run every benchmark (``bench/bench_*.py``, in name order) and assemble ``bench/RESULTS.md``.

Usage: ``python bench/run.py [NAME ...]`` (``make bench``); NAME picks benchmarks by the part
after ``bench_``. A benchmark that fails is reported in RESULTS.md and makes the exit status 1.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time

from common import BENCH_DIR, SECTIONS_DIR, machine

RESULTS = BENCH_DIR / "RESULTS.md"
SCRIPT = re.compile(r"`python bench/bench_(\w+)\.py")


def main(argv: list[str]) -> int:
    everything = sorted(BENCH_DIR.glob("bench_*.py"))
    scripts = [s for s in everything if not argv or s.stem.removeprefix("bench_") in argv]
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    header = (
        "# Benchmark results\n\n"
        f"Assembled by `make bench` (`python bench/run.py`) on {started}; {machine()}.\n"
        "Every figure is measured against a baseline run in the same session (see each "
        "section, with its own date: `make bench BENCH=name` refreshes only some); the machine "
        "is shared, so absolute times vary from run to run.\n"
    )
    failed = []
    for script in scripts:
        print(f"== {script.name}", flush=True)
        (SECTIONS_DIR / f"{script.stem.removeprefix('bench_')}.md").unlink(missing_ok=True)
        if subprocess.run([sys.executable, str(script)], cwd=BENCH_DIR.parent).returncode:
            failed.append(script.name)
    kept = previous_sections()
    body = []
    for script in everything:
        name = script.stem.removeprefix("bench_")
        fresh = SECTIONS_DIR / f"{name}.md"
        if script in scripts and fresh.exists():
            body.append(fresh.read_text(encoding="utf-8"))
        elif name in kept:
            body.append(kept[name])
    if failed:
        body.append("## Failed\n\n" + "\n".join(f"- {name}" for name in failed) + "\n")
    RESULTS.write_text("\n".join([header, *body]), encoding="utf-8")
    print(f"wrote {RESULTS}")
    return 1 if failed else 0


def previous_sections() -> dict[str, str]:
    """The sections of the committed RESULTS.md by benchmark name (from their command line)."""
    if not RESULTS.exists():
        return {}
    text = RESULTS.read_text(encoding="utf-8")
    sections = {}
    for chunk in re.split(r"^(?=## )", text, flags=re.MULTILINE)[1:]:
        found = SCRIPT.search(chunk)
        if found and not chunk.startswith("## Failed"):
            sections[found.group(1)] = chunk.rstrip("\n") + "\n"
    return sections


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
