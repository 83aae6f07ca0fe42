"""``sim``: run a scenario offline and write its data and figures into a folder."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from deva_ros.cli import frame
from deva_ros.errors import BagError, ConfigError

if TYPE_CHECKING:
    from deva_ros.scenarios import ClosedLoopScenario, ForcePositionScenario, ImposedMotionScenario


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sim",
        description="Run a deva_ros scenario offline (no ROS). Force-position scenarios (fig5) "
        "write NAME.csv and NAME.png; closed-loop ones (fig6-fig10) also NAME_bag, a rosbag2 "
        "(MCAP) bag with the topics the ROS nodes publish; imposed-motion ones "
        "(identify_excitation) NAME_bag (joint_states, load_cell, voltage_command, "
        "plant_state), NAME.csv and NAME.png.",
    )
    parser.add_argument(
        "--scenario",
        help="a scenario name from config/scenarios (e.g. fig5) or a path to a scenario YAML",
    )
    parser.add_argument("--out", type=Path, help="output folder (created)")
    frame.add_set(
        parser,
        "override a scenario or plant value by dotted key, e.g. amplitude=0.02 "
        "or plant.films.C1=3e4, or a whole group from a parameter file, e.g. "
        "plant=out/id/plant.yaml (repeatable; validated like the file)",
    )
    parser.add_argument(
        "--list", dest="list_scenarios", action="store_true", help="list the shipped scenarios"
    )
    parser.add_argument("--no-csv", action="store_true", help="with a bag: skip NAME.csv")
    parser.add_argument("--no-plots", action="store_true", help="with a bag: skip NAME.png")
    parser.add_argument(
        "--allow-unstable",
        action="store_true",
        help="closed loop: run even where the stability check (deva_ros.control.margins) "
        "predicts the sampled loop diverges (it is refused otherwise, exit 2)",
    )
    return parser


def run_force_position_case(scenario: ForcePositionScenario, out: Path, name: str) -> str:
    """Run a force-position scenario into ``out``; return the metrics table."""
    from deva_ros.plotting import plot_fp_curves
    from deva_ros.sim.force_position import (
        curve_metrics,
        format_table,
        run_force_position,
        write_csv,
    )

    curves = run_force_position(scenario)
    write_csv(curves, out / f"{name}.csv")
    plot_fp_curves(curves, out / f"{name}.png")
    table = format_table([curve_metrics(c) for c in curves])
    return f"{table}\nwrote {out / name}.csv and {name}.png"


def check_margin(scenario: ClosedLoopScenario, *, allow_unstable: bool = False) -> str:
    """The stability check of a closed-loop scenario (deva_ros.control.margins), as a line;
    a loop predicted to diverge is refused (ConfigError) unless ``allow_unstable``; a small
    margin, or one beyond b T / m = 2 that only the supply's lag holds (the slew limit can
    defeat it on large steps), is warned about on stderr."""
    from deva_ros.control.margins import scenario_margin

    margin = scenario_margin(scenario)
    if not margin.stable and not allow_unstable:
        raise ConfigError(f"refused: the loop would diverge, {margin.text}; lower b or raise "
                          "m or the control rate (--allow-unstable runs it anyway)")  # fmt: skip
    if not margin.stable or margin.small or margin.slew_caveat:
        print(f"sim: warning: {margin.text}", file=sys.stderr)
    return f"margin: {margin.text}"


def run_closed_loop_case(
    scenario: ClosedLoopScenario, out: Path, name: str, *, csv: bool = True, png: bool = True,
    allow_unstable: bool = False,
) -> str:  # fmt: skip
    """Run a closed-loop scenario into ``out`` (bag, CSV, PNG); return a summary (with the
    stability margin and the findings)."""
    from deva_ros.analysis.findings import findings, findings_text
    from deva_ros.sim.closed_loop import run_closed_loop, summary
    from deva_ros.sim.loop import run_periods
    from deva_ros.sim.output import write_outputs
    from deva_ros.sim.progress import note_compiling, progress_bar

    period = scenario.controller.period
    if round(scenario.duration / period) < 1:
        raise ConfigError(f"duration: {scenario.duration:g} s is shorter than one control "
                          f"period ({period:g} s): nothing to run")  # fmt: skip
    bag = out / f"{name}_bag"
    if bag.exists():
        raise BagError(f"{bag}: already exists; remove it or choose another --out")
    margin = check_margin(scenario, allow_unstable=allow_unstable)
    note_compiling(run_periods, "sim")
    result = run_closed_loop(scenario, progress_bar(f"sim {name}"))
    paths = write_outputs(result, out, name, csv=csv, png=png)
    p = scenario.controller
    found = findings(result.columns, d=p.films.d, v_max=p.v_max, mass=p.mass)
    notes = [f"note: {note}" for note in result.notes]
    return "\n".join([summary(result), margin, findings_text(found), *notes,
                      "wrote " + ", ".join(str(p) for p in paths)])  # fmt: skip


def run_imposed_motion_case(
    scenario: ImposedMotionScenario, out: Path, name: str, *, csv: bool = True, png: bool = True
) -> str:
    """Run an imposed-motion scenario into ``out`` (bag, CSV, PNG); return a summary."""
    from deva_ros.sim import imposed_motion
    from deva_ros.sim.output import write_columns_csv

    bag = out / f"{name}_bag"
    if bag.exists():
        raise BagError(f"{bag}: already exists; remove it or choose another --out")
    result = imposed_motion.run_imposed_motion(scenario)
    imposed_motion.write_bag(result, bag)
    paths = [bag]
    if csv:
        write_columns_csv(result.columns, out / f"{name}.csv")
        paths.append(out / f"{name}.csv")
    if png:
        from deva_ros.plotting import plot_force_record

        plot_force_record(result.columns, out / f"{name}.png", scenario.description)
        paths.append(out / f"{name}.png")
    return imposed_motion.summary(result) + "\nwrote " + ", ".join(str(p) for p in paths)


@dataclass(frozen=True)
class Args:
    """The command line of ``sim``."""

    scenario: str | None
    out: Path | None
    overrides: list[str]
    list_scenarios: bool
    no_csv: bool
    no_plots: bool
    allow_unstable: bool

    def __post_init__(self) -> None:
        if not self.list_scenarios and (self.scenario is None or self.out is None):
            raise frame.UsageError("--scenario and --out are required")


def run(args: Args) -> int:
    """List the scenarios, or run one into ``args.out`` and print its report."""
    from deva_ros.scenarios import (
        ClosedLoopScenario,
        ImposedMotionScenario,
        load_scenario,
        scenario_names,
        scenario_path,
    )

    if args.list_scenarios:
        print("\n".join(scenario_names()))
        return frame.Exit.OK
    assert args.scenario is not None and args.out is not None  # (Args checked)
    scenario = load_scenario(args.scenario, frame.overrides(args.overrides))
    name = scenario_path(args.scenario).stem
    args.out.mkdir(parents=True, exist_ok=True)
    files = {"csv": not args.no_csv, "png": not args.no_plots}
    if isinstance(scenario, ClosedLoopScenario):
        report = run_closed_loop_case(scenario, args.out, name, **files,
                                      allow_unstable=args.allow_unstable)  # fmt: skip
    elif isinstance(scenario, ImposedMotionScenario):
        report = run_imposed_motion_case(scenario, args.out, name, **files)
    else:
        report = run_force_position_case(scenario, args.out, name)
    print(f"{scenario.description}\n{report}")
    return frame.Exit.OK


def _errors() -> frame.Errors:
    from deva_ros.errors import SimulationError

    return ((SimulationError, frame.Exit.FAILED), *frame.USAGE_ERRORS)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sim``; user mistakes give one line on stderr and exit status 2, a
    simulation that cannot go on (SimulationError) exit status 1."""
    return frame.main(_parser(), Args, run, argv, errors=_errors)


if __name__ == "__main__":
    sys.exit(main())
