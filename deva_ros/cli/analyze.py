"""``analyze BAG``: metrics, aligned CSV and figures of a recorded or simulated run."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from deva_ros.cli import frame
from deva_ros.errors import ConfigError

if TYPE_CHECKING:
    from deva_ros.analysis.metrics import Model
    from deva_ros.analysis.report import Analysis

EPILOG = """\
metrics: tracking error; steady-state error against F_int/S_d per segment of constant
reference, impedance and force (after 10 time constants of Eq 28); stiffness raises and S_c;
voltage range and time at u_min / V_max / 0 V; observer and DOB errors against the plant's
ground truth (plant_state); FP hysteresis loop areas of periodic motion; faults and
/diagnostics events; message rates and gaps per topic; losses: per topic the messages missing
by gaps in the header stamps against its nominal (median) rate.

files (with --out DIR, NAME = the bag's name): NAME.csv (the topics aligned to plant_state, or
joint_states, with the latest value of every other topic; SI units), NAME.png (layout of the
paper's Figs 6-10), NAME_fp.png (Fig 5 layout, periodic motion only), NAME_metrics.json.
The bag is read once, in bounded memory: figures, FP loops and S_c percentiles of runs over
262 144 samples use every 2nd, 4th, ... sample (noted); all other metrics use every sample.

exit status: 0 done; 1 the bag is damaged (corrupt, or truncated by a crash: `repair BAG` may
help); 2 usage error, no such path, not a bag, no such namespace, or no topic to analyse.
"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="analyze",
        description="Analyse a deva_ros bag (from the recorder, bringup or sim): print a "
        "metrics table, optionally write the aligned series and figures.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("bag", type=Path, help="rosbag2 folder (MCAP or sqlite3) or .mcap file")
    parser.add_argument(
        "--namespace",
        help="the actuator's namespace (default: the only one in the bag, else /deva)",
    )
    parser.add_argument(
        "--scenario",
        help="scenario name or YAML the run used: its controller model (m, alpha, u_min, "
        "V_max) is what the metrics compare against (default: the package defaults)",
    )
    parser.add_argument("--out", type=Path, help="folder for the CSV, PNG and JSON (created)")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    parser.add_argument("--no-csv", action="store_true", help="with --out: skip the CSV")
    parser.add_argument("--no-plots", action="store_true", help="with --out: skip the PNGs")
    parser.add_argument(
        "--csv-every", type=int, default=1, metavar="N", help="keep every N-th row in the CSV"
    )
    return parser


def _model(scenario: str | None) -> Model:
    from deva_ros.analysis.metrics import Model
    from deva_ros.control.params import ControllerParams
    from deva_ros.scenarios import ClosedLoopScenario, load_scenario

    if scenario is None:
        return Model.of(ControllerParams())
    loaded = load_scenario(scenario)
    if not isinstance(loaded, ClosedLoopScenario):
        return Model.of(ControllerParams())
    return Model.of(loaded.controller)


@dataclass(frozen=True)
class Args:
    """The command line of ``analyze``."""

    bag: Path
    namespace: str | None
    scenario: str | None
    out: Path | None
    json: bool
    no_csv: bool
    no_plots: bool
    csv_every: int

    def __post_init__(self) -> None:
        if self.csv_every < 1:
            raise frame.UsageError("--csv-every: must be >= 1")
        if not self.bag.exists():  # before the analysis is imported (seconds): as the reader says
            raise ConfigError(f"{self.bag}: no such file or directory")

    @property
    def name(self) -> str:
        """NAME of the files: the bag's."""
        return self.bag.name.removesuffix(".mcap") or "bag"


def _csv_path(args: Args) -> Path | None:
    """Where the aligned CSV goes (None: not asked for)."""
    if args.out is None or args.no_csv:
        return None
    args.out.mkdir(parents=True, exist_ok=True)
    return args.out / f"{args.name}.csv"


def _write_files(analysis: Analysis, args: Args, out: Path) -> list[Path]:
    from deva_ros.analysis.output import metrics_json, write_plots

    out.mkdir(parents=True, exist_ok=True)
    written = [] if args.no_csv else [out / f"{args.name}.csv"]
    if not args.no_plots:
        written += write_plots(analysis, out, args.name)
    metrics = out / f"{args.name}_metrics.json"
    metrics.write_text(metrics_json(analysis) + "\n", encoding="utf-8")
    return [*written, metrics]


def run(args: Args) -> int:
    """Analyse the bag and print the table (or the JSON)."""
    from deva_ros.analysis.output import metrics_json
    from deva_ros.analysis.report import analyse_bag, format_table

    model = _model(args.scenario)
    csv = _csv_path(args)
    analysis = analyse_bag(args.bag, args.namespace, model, csv=csv, csv_every=args.csv_every)
    written = _write_files(analysis, args, args.out) if args.out is not None else []
    if args.json:
        print(metrics_json(analysis))
        return frame.Exit.OK
    text = format_table(analysis.metrics)
    print(text + ("\nwrote " + ", ".join(map(str, written)) if written else ""))
    return frame.Exit.OK


def _errors() -> frame.Errors:
    """A damaged bag (1) and the usage errors (2). The reader is not imported for this (a
    second): if it was never imported, its BagDamagedError cannot have been raised."""
    reader = sys.modules.get("deva_ros.bag.reader")
    damaged = ((reader.BagDamagedError, frame.Exit.FAILED),) if reader is not None else ()
    return (*damaged, *frame.USAGE_ERRORS)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``analyze``; a user mistake or bad bag is one line on stderr."""
    return frame.main(_parser(), Args, run, argv, errors=_errors)


if __name__ == "__main__":
    sys.exit(main())
