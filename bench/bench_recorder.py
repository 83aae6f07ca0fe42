"""The recorder node against a bare rclpy subscriber, same run: the highest flood rate (all 8
contract topics, test/ros_flood.py) written with zero loss, and received with zero loss.

Each subject (the recorder writing an MCAP bag; a bare EventsExecutor process counting raw
messages) runs alone against the flood (test/ros_flood.py), both one after the other at each rate
so that they see the same load; the rate steps up by RATE_STEP from START_RATE until a subject
loses something twice in a row. One ROS domain (claimed) for all the runs.
``python bench/bench_recorder.py [--quick] [--seconds S]``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from common import machine, table, write_section
from ros_procs import BENCH_DIR, Procs, claimed_domain

FLOOD = str(BENCH_DIR.parent / "test" / "ros_flood.py")
PROBE = str(BENCH_DIR / "dds_probe.py")
START_RATE = 1250.0  # per topic [Hz]: 10 000 msg/s
RATE_STEP = 1.25
RETRIES = 1  # a lossy step is run again once (a burst of the machine's other load)
MAX_RATE = 12000.0  # per topic [Hz]: beyond what one flood process offers here (~50 k msg/s)
SUMMARY = re.compile(r"(\d+) messages written on \d+ topics, (\d+) received, (\d+) dropped")


def flood(procs: Procs, rate: float, seconds: float) -> dict[str, Any]:
    """Run the flood to its end; what it published and how long it took."""
    proc = procs.python("flood", FLOOD, "--rate", str(rate), "--duration", str(seconds))
    deadline = time.monotonic() + seconds * 4 + 60
    while proc.poll() is None:
        if time.monotonic() > deadline:
            raise TimeoutError("the flood did not finish")
        time.sleep(0.1)
    result = procs.result("flood")
    if "published" not in result:
        raise RuntimeError(f"flood failed: {result}")
    return result


def recorder_step(domain: int, rate: float, seconds: float, logs: Path) -> dict[str, Any]:
    """The recorder node against one flood: published, written, dropped."""
    bag = logs / "bag"
    shutil.rmtree(bag, ignore_errors=True)
    with _procs(domain, logs) as procs:
        procs.python("recorder", "-m", "deva_ros.nodes.recorder_node", "-o", str(bag),
                     "--ros-args", "-p", "diagnostics:=false")  # fmt: skip
        sent = flood(procs, rate, seconds)
        procs.stop(["recorder"])
        found = SUMMARY.search((logs / "recorder.err").read_text())
        if not found:
            raise RuntimeError(f"no recorder summary: {procs.log_tail('recorder')}")
    shutil.rmtree(bag, ignore_errors=True)
    written, received, dropped = map(int, found.groups())
    return _figures(sent, written) | {"dropped": dropped, "received": received}


def bare_step(domain: int, rate: float, seconds: float, logs: Path) -> dict[str, Any]:
    """The bare counting subscriber against one flood."""
    with _procs(domain, logs) as procs:
        procs.python("count", PROBE, "count", "--executor", "events")
        sent = flood(procs, rate, seconds)
        procs.stop(["count"])
        got = sum(procs.result("count")["received"].values())
    return _figures(sent, got)


@contextlib.contextmanager
def _procs(domain: int, logs: Path) -> Iterator[Procs]:
    procs = Procs(domain, logs)
    try:
        yield procs
    finally:
        procs.close()


def _figures(sent: dict[str, Any], got: int) -> dict[str, Any]:
    published = sum(sent["published"].values())
    return {
        "published": published,
        "got": got,
        "lost": published - got,
        "offered": published / sent["seconds"],  # msg/s the flood really achieved
    }


def ladder(domain: int, seconds: float, logs: Path) -> list[dict[str, Any]]:
    """Both subjects, one after the other at each rate (so that they see the same load), the
    rate stepped up by RATE_STEP from START_RATE; a subject stops at its first loss."""
    steps: list[dict[str, Any]] = []
    running = {"bare": bare_step, "recorder": recorder_step}
    rate = START_RATE
    while running and rate <= MAX_RATE:
        for who, step in list(running.items()):
            for _ in range(1 + RETRIES):
                r = step(domain, rate, seconds, logs / who) | {"rate": rate, "who": who}
                steps.append(r)
                if not _lossy(r):
                    break
            if _lossy(r):
                del running[who]
        rate *= RATE_STEP
    return steps


def _lossy(r: dict[str, Any]) -> bool:
    return bool(r["lost"] or r.get("dropped"))


def cap_note(steps: list[dict[str, Any]]) -> str:
    """A note when a subject lost nothing even at the highest step (its figure is a bound)."""
    last = max(s["rate"] for s in steps)
    clean = [s["who"] for s in steps if s["rate"] == last and not _lossy(s)]
    if not clean:
        return ""
    return (
        f"\n{' and '.join(dict.fromkeys(clean))} lost nothing at the highest step "
        f"({last:g} Hz per topic): a lower bound (the flood process's own limit)."
    )


def best(steps: list[dict[str, Any]], who: str) -> float:
    """The highest msg/s a subject took with nothing lost."""
    return max((s["offered"] for s in steps if s["who"] == who and not _lossy(s)), default=0.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 s per step")
    parser.add_argument("--seconds", type=float, help="flood length per step [s] (default 1.5)")
    args = parser.parse_args()
    seconds = args.seconds or (1.0 if args.quick else 1.5)
    logs = BENCH_DIR / "out" / "recorder"
    load0 = os.getloadavg()[0]
    with claimed_domain() as domain:
        steps = ladder(domain, seconds, logs)
    bare, rec = best(steps, "bare"), best(steps, "recorder")
    rows = [
        ["bare rclpy subscriber (EventsExecutor, raw): the baseline", bare, 1.0],
        ["recorder node (MCAP bag)", rec, rec / bare if bare else float("nan")],
    ]
    detail = [
        [s["who"], f"{s['rate']:g}", s["offered"], s["published"], s["lost"],
         s.get("dropped", "")]
        for s in steps
    ]  # fmt: skip
    met = rec >= 10000 and bare and rec >= 0.7 * bare
    verdict = "met" if met else "not met"
    body = f"""
{table(["subject", "max msg/s with 0 lost", "/ bare receive"], rows)}

Steps (8 topics; per-topic rate asked, msg/s the flood achieved, lost = published - written or
counted, dropped = the recorder's queue overflows):

{table(["subject", "rate/topic [Hz]", "msg/s", "published", "lost", "dropped"], detail)}

{seconds:g} s of flood per step, each subject alone with the flood, in a ROS domain of the
benchmark's own.
Load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end; {machine()}.
Target (>= 10000 msg/s, 0 lost, >= 70 % of the bare receive): **{verdict}**.{cap_note(steps)}
"""
    write_section("recorder", "Recorder: sustained messages per second with zero loss", body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
