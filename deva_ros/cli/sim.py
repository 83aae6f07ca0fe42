"""``sim``: run a scenario offline and write its data and figures into a folder."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from deva_ros.errors import DevaError
from deva_ros.params import parse_override
from deva_ros.scenarios import ForcePositionScenario, load_scenario, scenario_names


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sim",
        description="Run a deva_ros scenario offline (no ROS) and write CSV and PNG files.",
    )
    parser.add_argument(
        "--scenario",
        help="a scenario name from config/scenarios (e.g. fig5) or a path to a scenario YAML",
    )
    parser.add_argument("--out", type=Path, help="output folder (created)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario or plant value by dotted key, e.g. amplitude=0.02 "
        "or plant.films.C1=3e4 (repeatable; validated like the file)",
    )
    parser.add_argument("--list", action="store_true", help="list the shipped scenarios")
    return parser


def run_force_position_case(scenario: ForcePositionScenario, out: Path) -> str:
    """Run a force-position scenario into ``out``; return the metrics table."""
    from deva_ros.plotting import plot_fp_curves
    from deva_ros.sim.force_position import (
        curve_metrics,
        format_table,
        run_force_position,
        write_csv,
    )

    curves = run_force_position(scenario)
    write_csv(curves, out / "fig5.csv")
    plot_fp_curves(curves, out / "fig5.png")
    return format_table([curve_metrics(c) for c in curves])


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sim``; user mistakes give one line on stderr and exit status 2."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(scenario_names()))
        return 0
    if args.scenario is None or args.out is None:
        parser.error("--scenario and --out are required")
    try:
        scenario = load_scenario(args.scenario, dict(map(parse_override, args.overrides)))
        args.out.mkdir(parents=True, exist_ok=True)
        table = run_force_position_case(scenario, args.out)
    except (DevaError, OSError) as err:
        print(f"sim: error: {err}", file=sys.stderr)
        return 2
    print(f"{scenario.description}\n{table}\nwrote {args.out}/fig5.csv and fig5.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
