"""Run every benchmark (``bench/bench_*.py``, in name order) and assemble ``bench/RESULTS.md``.

Usage: ``python bench/run.py [NAME ...]`` (``make bench``); NAME picks benchmarks by the part
after ``bench_``. A benchmark that fails is reported in RESULTS.md and makes the exit status 1.
"""

from __future__ import annotations

import subprocess
import sys
import time

from common import BENCH_DIR, SECTIONS_DIR, machine


def main(argv: list[str]) -> int:
    scripts = sorted(BENCH_DIR.glob("bench_*.py"))
    if argv:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in argv]
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    header = (
        "# Benchmark results\n\n"
        f"Produced by `make bench` (`python bench/run.py`) on {started}; {machine()}.\n"
        "Every figure is measured against a baseline run in the same session (see each "
        "section); the machine is shared, so absolute times vary from run to run.\n"
    )
    failed = []
    for script in scripts:
        print(f"== {script.name}", flush=True)
        if subprocess.run([sys.executable, str(script)], cwd=BENCH_DIR.parent).returncode:
            failed.append(script.name)
    sections = [(SECTIONS_DIR / f"{s.stem.removeprefix('bench_')}.md") for s in sorted(scripts)]
    body = [p.read_text(encoding="utf-8") for p in sections if p.exists()]
    if failed:
        body.append("## Failed\n\n" + "\n".join(f"- {name}" for name in failed) + "\n")
    (BENCH_DIR / "RESULTS.md").write_text("\n".join([header, *body]), encoding="utf-8")
    print(f"wrote {BENCH_DIR / 'RESULTS.md'}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
