"""Files of an identification: plant.yaml, identify.json, identify.png, and the table."""

from __future__ import annotations

import math
from pathlib import Path

from deva_ros.config_files import to_ros_yaml
from deva_ros.control.params import ControllerParams
from deva_ros.identify.model import ForceModel, with_values
from deva_ros.identify.result import IdentifyResult
from deva_ros.physics.params import PlantParams

HEADER = (
    "Identified by `identify` from {bag}: the films and the moving mass of that device.\n"
    "Fitted: {fitted}; the other values are those the fit started from.\n"
    "Accepted as it is by `sim --set plant=THIS --set controller=THIS`, the plant node\n"
    "(--ros-args --params-file THIS: its /**/plant section) and the controller node (its\n"
    "/**/controller section: the controller's model).\n"
)
MODEL_KEYS = ("mass", "films")  # what the file sets: the identified model, nothing else


def identified_plant(result: IdentifyResult, base: PlantParams) -> PlantParams:
    """``base`` with the estimates (a ConfigError if they leave the model's valid range)."""
    return with_values(base, {e.name: e.value for e in result.estimates})


def plant_yaml(result: IdentifyResult, plant: PlantParams) -> str:
    """The parameter file: a /**/plant and a /**/controller section with mass and films."""
    header = HEADER.format(bag=result.data.bag, fitted=", ".join(e.name for e in result.estimates))
    model = ControllerParams(mass=plant.mass, films=plant.films)
    return (to_ros_yaml(plant, "plant", header, only=MODEL_KEYS)
            + to_ros_yaml(model, "controller", only=MODEL_KEYS))  # fmt: skip


def write_files(
    result: IdentifyResult, plant: PlantParams, model: ForceModel, out: Path
) -> list[Path]:
    """plant.yaml, identify.json and identify.png into ``out``; the paths written."""
    from deva_ros.plotting import plot_force_record

    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "plant.yaml", out / "identify.json", out / "identify.png"]
    paths[0].write_text(plant_yaml(result, plant), encoding="utf-8")
    paths[1].write_text(result.to_json() + "\n", encoding="utf-8")
    rec = model.recording
    values = model.values({e.name: e.value for e in result.estimates})
    fitted = model.force_full(values)
    columns = {"t": rec.t, "delta_measured": rec.delta, "force_measured": rec.force,
               "V1_command": model.voltages[:, 0], "V2_command": model.voltages[:, 1]}  # fmt: skip
    title = (f"identify {rec.bag.name}: smoothed load-cell force and the fitted model, "
             f"residual rms {result.residual_rms * 1e3:.3g} mN")  # fmt: skip
    series = {"t": rec.t, "force": fitted, "residual_t": rec.t[model.at],
              "residual": fitted[model.at] - model.measured}  # fmt: skip
    plot_force_record(columns, paths[2], title, series)
    return paths


def table(result: IdentifyResult) -> str:
    """Estimates, their standard errors and what the data cannot tell, as text."""
    head = f"{'parameter':<10} {'start':>12} {'estimate':>14} {'std error':>12} {'rel':>9}"
    lines = [head, "-" * len(head)]
    for e in result.estimates:
        rel = f"{e.relative_error * 100:.3g} %" if math.isfinite(e.relative_error) else "inf"
        unit = f" {e.unit}" if e.unit != "1" else ""
        lines.append(f"{e.name + unit:<10} {e.initial:>12.6g} {e.value:>14.8g} "
                     f"{e.standard_error:>12.3g} {rel:>9}")  # fmt: skip
    d = result.data
    lines.append(
        f"residual rms {result.residual_rms * 1e3:.4g} mN (smoothed force, {d.residuals} "
        f"samples of {d.samples}; as white load-cell noise: {result.force_noise * 1e3:.4g} mN)"
    )
    if not result.success:
        lines.append(f"WARNING: the fit did not converge: {result.message}")
    for f in result.not_identifiable:
        lines.append(f"NOT IDENTIFIABLE {', '.join(f.parameters)}: {f.reason}; would show "
                     f"with: {f.suggestion}")  # fmt: skip
    return "\n".join(lines)
