"""``identify BAG --out DIR``: fit the films (and the moving mass) to what a bag recorded."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from deva_ros.cli import frame
from deva_ros.errors import DevaError, IdentificationError

if TYPE_CHECKING:
    from deva_ros.physics.params import PlantParams

EPILOG = """\
The model: along the measured position delta(t), with the supplies driven by the recorded
voltage commands, Eq 21 gives the force the load cell must have measured,
F_int = m delta'' + F_ve(delta, gamma) + F_em(delta, V1, V2) (gamma from Eq 14, the films
relaxed at the first sample). Both sides are smoothed alike (a Gaussian of 10 samples) and
compared every 40 samples; least squares (scipy, bounded, scaled, several starts for the
relaxation rates) fits the chosen parameters; the others keep the --scenario's plant values.
plant_state is not used (a real device has none).

files: DIR/plant.yaml (mass and films, as /**/plant and /**/controller sections: for
`sim --set plant=...`, the plant node's --params-file, the controller's model), DIR/identify.json
(estimates, standard errors, correlation matrix, residual rms, starts, the data used),
DIR/identify.png (measured and fitted force in time and against position, residuals).
Parameters whose standard error exceeds their value, or pairs correlated beyond 0.99, are
reported as NOT IDENTIFIABLE with the experiment that would show them (e.g. the scenario
identify_excitation).

exit status: 0 done (also with NOT IDENTIFIABLE lines); 1 the bag is damaged or the fit fails
(no convergence, or estimates outside the model's valid range); 2 usage error, no such bag,
or a bag without joint_states, load_cell or voltage_command.
"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="identify",
        description="Identify the films' parameters (Yeoh C1-C3, relaxation c1, c2, v1, v2, "
        "Maxwell correction chi) and the moving mass m from a bag of sim, bringup or the "
        "recorder (measured position, load-cell force, voltage commands).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("bag", type=Path, help="rosbag2 folder (MCAP or sqlite3) or .mcap file")
    parser.add_argument("--out", type=Path, required=True, help="folder for the files (created)")
    parser.add_argument(
        "--scenario",
        help="scenario name or YAML the run used: its plant gives the starting point, the "
        "values not fitted and the supplies' settings (default: the package defaults)",
    )
    parser.add_argument(
        "--params",
        metavar="LIST",
        help="comma-separated parameters to fit, from C1,C2,C3,c1,c2,v1,v2,chi,m (default: "
        "C1,C3,c1,c2,v1,v2,chi,m; the three Yeoh terms together are not told apart within "
        "the films' stroke)",
    )
    parser.add_argument(
        "--namespace", help="the actuator's namespace (default: the only one in the bag, else "
        "/deva)"
    )  # fmt: skip
    return parser


def base_plant(scenario: str | None) -> PlantParams:
    """The plant parameters of a scenario (any kind), or the defaults."""
    from deva_ros.physics.params import PlantParams
    from deva_ros.scenarios import load_scenario

    return PlantParams() if scenario is None else load_scenario(scenario).plant


@dataclass(frozen=True)
class Args:
    """The command line of ``identify``."""

    bag: Path
    out: Path
    scenario: str | None
    params: str | None
    namespace: str | None


def run(args: Args) -> int:
    """Identify and print the table. DevaError / BagError for what exits non-zero."""
    # the fit's matrices are small: BLAS threads only contend (60x slower here when busy)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from deva_ros.identify.fit import fit, parse_names
    from deva_ros.identify.model import ForceModel
    from deva_ros.identify.output import identified_plant, table, write_files
    from deva_ros.identify.recording import read_recording

    names = parse_names(args.params)
    base = base_plant(args.scenario)
    model = ForceModel(read_recording(args.bag, args.namespace), base)
    result = fit(model, names)
    if not result.success:
        raise IdentificationError(f"the fit did not converge: {result.message}")
    try:
        plant = identified_plant(result, base)
    except DevaError as err:
        raise IdentificationError(f"the estimates leave the model's valid range: {err}") from err
    paths = write_files(result, plant, model, args.out)
    print(table(result) + "\nwrote " + ", ".join(map(str, paths)))
    return frame.Exit.OK


def _errors() -> frame.Errors:
    from deva_ros.bag.reader import BagDamagedError

    return (((BagDamagedError, IdentificationError), frame.Exit.FAILED), *frame.USAGE_ERRORS)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``identify``; a user mistake or bad bag is one line on stderr."""
    return frame.main(_parser(), Args, run, argv, errors=_errors)


if __name__ == "__main__":
    sys.exit(main())
