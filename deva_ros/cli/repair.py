"""``repair BAG``: make a bag left by a crashed recorder readable again (rebuilt MCAP summary and
metadata.yaml); see deva_ros/bag/repair.py. Exit status 0 when repaired, 2 on a bad path or a
file that is not a bag."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from deva_ros.cli import frame


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="repair",
        description="Rebuild what a crashed recorder did not write (MCAP summary, "
        "metadata.yaml) so that rosbags and `ros2 bag` open the bag again. Every complete "
        "message is kept; the bag is changed in place.",
    )
    parser.add_argument("bag", type=Path, help="bag folder")
    return parser


@dataclass(frozen=True)
class Args:
    """The command line of ``repair``."""

    bag: Path


def run(args: Args) -> int:
    """Repair the bag; print a line per file and the total."""
    from deva_ros.bag.repair import repair

    reports = repair(args.bag)
    for r in reports:
        state = "intact" if r.complete else f"rebuilt ({r.dropped_bytes} trailing bytes dropped)"
        print(f"{r.path.name}: {r.messages} messages, {state}")
    print(f"{args.bag}: metadata.yaml rebuilt, {sum(r.messages for r in reports)} messages")
    return frame.Exit.OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``repair``; a bad path or a file that is no bag is one line (exit 2)."""
    return frame.main(_parser(), Args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
