"""``rerun BAG --set S_d=80 ... --out DIR``: an open-loop what-if. The recorded measurements
(joint_states, load_cell), references and impedances go through the offline Controller with
changed parameters; the report says how its commands would have differed from the recorded
voltage_command, and DIR/rerun_bag holds the inputs with the new commands and controller state
(see deva_ros/analysis/rerun.py).

Keys of ``--set`` are ControllerParams keys (``S_d``, ``b``, ``dob_enabled``, ``observer``,
``films.C1``, ...; a ``controller.`` prefix is accepted). Setting ``S_d`` or ``b`` also
replaces the recorded impedance commands by that value.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from deva_ros.cli import frame


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rerun",
        description="Feed a bag's measurements and references through the offline controller "
        "with changed parameters (open loop) and report how the commands would differ.",
    )
    parser.add_argument("bag", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="folder for rerun_bag, csv")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--scenario", help="the run's controller parameters from a scenario")
    source.add_argument("--params", type=Path, help="... or from a controller params file")
    frame.add_set(parser, "change a controller parameter")
    parser.add_argument("--namespace", help="the actuator's namespace (default: /deva)")
    parser.add_argument(
        "--json", dest="as_json", action="store_true", help="print the report as JSON"
    )
    return parser  # fmt: skip


@dataclass(frozen=True)
class Args:
    """The command line of ``rerun``."""

    bag: Path
    out: Path
    scenario: str | None
    params: Path | None
    overrides: list[str]
    namespace: str | None
    as_json: bool


def run(args: Args) -> int:
    """Rerun the bag with the changed parameters; print the report."""
    from deva_ros import contract
    from deva_ros.analysis.rerun import NEEDED, base_params, rerun, write_outputs
    from deva_ros.analysis.results import json_ready
    from deva_ros.bag.reader import read_topics
    from deva_ros.config_files import with_overrides
    from deva_ros.errors import DevaError

    changes = frame.overrides(args.overrides)
    changes = {k.removeprefix("controller."): v for k, v in changes.items()}
    params = with_overrides(base_params(args.scenario, args.params), changes)
    fixed: dict[str, float] = {k: float(changes[k]) for k in ("S_d", "b") if k in changes}
    if (args.out / "rerun_bag").exists():  # (before the work, not after)
        raise DevaError(f"{args.out / 'rerun_bag'}: already exists; choose another --out")
    topics = read_topics(args.bag, args.namespace or contract.NAMESPACE, NEEDED)
    result = rerun(topics, params, fixed)
    write_outputs(result, topics, args.out)
    report = result.report(changes, args.out)
    print(json.dumps(json_ready(report), indent=2) if args.as_json else "\n".join(report.lines()))
    return frame.Exit.OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rerun``; a user mistake or bad bag is one line on stderr (exit 2)."""
    return frame.main(_parser(), Args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
