"""``replay BAG``: publish a bag's messages again on their topics, so that other nodes consume a
recording like a live run.

``replay BAG [--rate R | --fast] [--clock [HZ]] [--remap FROM:=TO ...] [--topics T ...]
[--wait-subscribers N] [--delay S]``

- Pace: at the recorded pace (log times), ``--rate`` times faster, or as fast as possible. Each
  message is published at its absolute deadline t0 + (log time - first log time) / rate.
- The CDR bytes are published as recorded (no deserialisation), with the QoS profile the
  original publishers offered (reliability, durability; history depth 1000 when unknown; a
  reliable volatile topic keeps at least 10 000, so a busy reader is not overrun). At the end
  it waits (<= 10 s) until the readers acknowledged every reliable message (a reader that
  missed some asks again) and names the topics whose readers did not, in a WARNING.
- ``--remap /deva:=/deva2`` renames a topic or a namespace prefix; ``--topics`` picks topics.
- ``--clock`` publishes /clock (rosgraph_msgs/Clock) with the log time, at most HZ times per
  second of bag time (default 1000), so nodes with use_sim_time follow the recording.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from deva_ros.cli import frame
from deva_ros.errors import ConfigError


@dataclass(frozen=True)
class Remap:
    """``FROM:=TO``: a whole topic name or a namespace prefix."""

    old: str
    new: str

    def apply(self, topic: str) -> str:
        if topic == self.old:
            return self.new
        if topic.startswith(self.old.rstrip("/") + "/"):
            return self.new.rstrip("/") + topic[len(self.old.rstrip("/")) :]
        return topic


def parse_remap(text: str) -> Remap:
    old, sep, new = text.partition(":=")
    if not sep or not old.startswith("/") or not new.startswith("/"):
        raise argparse.ArgumentTypeError(f"expected /FROM:=/TO, got {text!r}")
    return Remap(old, new)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="replay", description="Publish a bag's messages again on their topics."
    )
    parser.add_argument("bag", type=Path)
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=1.0, help="pace factor (2: twice as fast)")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    parser.add_argument(
        "--clock",
        type=float,
        nargs="?",
        const=1000.0,
        default=0.0,
        metavar="HZ",
        help="publish /clock (default 1000 per bag second)",
    )
    parser.add_argument(
        "--remap",
        type=parse_remap,
        action="append",
        default=[],
        metavar="FROM:=TO",
        help="rename a topic or namespace prefix",
    )
    parser.add_argument("--topics", nargs="+", metavar="T", help="only these topics")
    parser.add_argument(
        "--wait-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="start once every topic has N subscribers",
    )
    parser.add_argument("--delay", type=float, default=0.5, help="s before the first message")
    return parser  # fmt: skip


@dataclass(frozen=True)
class Args:
    """The command line of ``replay``."""

    bag: Path
    rate: float
    fast: bool
    clock: float
    remap: list[Remap]
    topics: list[str] | None
    wait_subscribers: int
    delay: float

    def __post_init__(self) -> None:
        if self.rate <= 0:
            raise ConfigError("--rate must be > 0")


def run(args: Args) -> int:
    """Publish the bag; the exit status."""
    from deva_ros.cli.player import replay  # (rclpy and rosbags: after parsing)

    return replay(args)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``replay``: one line on stderr for a mistake (exit 2); 130 on Ctrl-C."""
    return frame.main(_parser(), Args, run, argv, interrupted="")


if __name__ == "__main__":
    sys.exit(main())
