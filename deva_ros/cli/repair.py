"""``repair BAG``: make a bag left by a crashed recorder readable again (rebuilt MCAP summary and
metadata.yaml); see deva_ros/bag/repair.py. Exit status 0 when repaired, 2 on a bad path or a
file that is not a bag."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from deva_ros.errors import BagError


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="repair",
        description="Rebuild what a crashed recorder did not write (MCAP summary, "
        "metadata.yaml) so that rosbags and `ros2 bag` open the bag again. Every complete "
        "message is kept; the bag is changed in place.",
    )
    parser.add_argument("bag", type=Path, help="bag folder")
    args = parser.parse_args(argv)
    from deva_ros.bag.repair import repair  # (after parsing: --help stays quick)

    try:
        reports = repair(args.bag)
    except BagError as err:
        print(f"repair: error: {err}", file=sys.stderr)
        return 2
    for r in reports:
        state = "intact" if r.complete else f"rebuilt ({r.dropped_bytes} trailing bytes dropped)"
        print(f"{r.path.name}: {r.messages} messages, {state}")
    print(f"{args.bag}: metadata.yaml rebuilt, {sum(r.messages for r in reports)} messages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
