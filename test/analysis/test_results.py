"""The JSON of analyze's result types (deva_ros.analysis.results.json_ready): keys in field
order, FLAT fields merged into their parent, OPTIONAL ones left out when None, NaN as null."""

from __future__ import annotations

import json
import math

import numpy as np

from deva_ros.analysis.results import (
    ErrorStats,
    LossFigures,
    Range,
    RateFigures,
    StampLoss,
    TopicRate,
    TrackingResult,
    VoltageInput,
    json_ready,
)


def test_flat_fields_merge_into_their_parent_and_vanish_when_none() -> None:
    """A topic with one message has no rate figures: only its count (as before the types)."""
    assert json_ready(TopicRate(1)) == {"messages": 1}
    rate = TopicRate(3, RateFigures(None, 1e-3, 2e-3, 0.5, 1, 1))
    assert list(json_ready(rate)) == ["messages", "rate_hz", "median_period", "max_interval",
                                      "max_interval_at", "gaps", "missing_estimate"]  # fmt: skip
    assert json_ready(rate)["rate_hz"] is None  # a None inside the figures stays a key
    assert json_ready(StampLoss(2, None)) == {"received": 2, "nominal_period": None}
    loss = json_ready(StampLoss(9, 1e-3, LossFigures(1, 10, 1, 0)))
    assert loss == {"received": 9, "nominal_period": 1e-3, "missing": 1, "expected": 10,
                    "gaps": 1, "out_of_order": 0}  # fmt: skip
    tracking = json_ready(TrackingResult("plant_delta", ErrorStats(1e-4, 2e-4, 5)))
    assert tracking == {"source": "plant_delta", "rms": 1e-4, "max_abs": 2e-4, "samples": 5}


def test_optional_fields_are_left_out_when_none_and_non_finite_floats_are_null() -> None:
    v = VoltageInput(1.0, math.nan, 0.5, 0.0, np.float64(0.25))  # (a numpy float)
    assert json_ready(v) == {"min": 1.0, "max": None, "at_u_min_fraction": 0.5,
                             "at_v_max_fraction": 0.0, "at_zero_fraction": 0.25}  # fmt: skip
    with_supply = json_ready(VoltageInput(1.0, 2.0, 0.0, 0.0, 0.0, Range(0.5, math.inf)))
    assert with_supply["supply"] == {"min": 0.5, "max": None}
    json.dumps(with_supply, allow_nan=False)  # valid JSON
