"""identify.json from the typed result: every field, nested values as plain JSON types, the
numbers a fit could not determine (inf, NaN) as null."""

from __future__ import annotations

import json
import math

import numpy as np

from deva_ros.identify.result import DataUsed, Estimate, Finding, IdentifyResult, Start


def _result() -> IdentifyResult:
    c1 = Estimate("C1", "films.C1", "Pa", 1.0e5, 1.1e5, 2.0e3, 1.0e4, 1.0e6)
    c3 = Estimate("C3", "films.C3", "Pa", 10.0, 12.0, math.inf, 0.0, 1.0e3)  # not determined
    data = DataUsed("bag", "/deva", {"joint_states": 10}, 10, 0.001, 0.01, 0, 8, 2.0, 1, "order")
    return IdentifyResult(
        success=True, message="ok", estimates=(c1, c3),
        correlation=((1.0, float("nan")), (float("nan"), 1.0)), residual_rms=np.float64(0.01),
        force_noise=0.02, not_identifiable=(Finding(("C3",), "flat", "a larger stretch"),),
        starts=(Start({"C1": 1.0e5}, 0.5, 12, 1),), data=data,
    )  # fmt: skip


def test_non_finite_numbers_are_null_and_the_rest_is_kept() -> None:
    plain = _result().to_dict()
    assert plain["estimates"][1]["standard_error"] is None and plain["correlation"][0][1] is None
    assert type(plain["residual_rms"]) is float
    doc = json.loads(_result().to_json())
    assert doc == json.loads(json.dumps(plain, allow_nan=False))
    assert [e["standard_error"] for e in doc["estimates"]] == [2.0e3, None]
    assert doc["correlation"] == [[1.0, None], [None, 1.0]]
    assert doc["residual_rms"] == 0.01 and doc["force_noise"] == 0.02
    assert doc["not_identifiable"] == [
        {"parameters": ["C3"], "reason": "flat", "suggestion": "a larger stretch"}
    ]
    assert doc["starts"] == [{"initial": {"C1": 1.0e5}, "cost": 0.5, "evaluations": 12,
                              "status": 1}]  # fmt: skip
    assert (
        doc["data"]["topics"] == {"joint_states": 10} and doc["data"]["command_timing"] == "order"
    )
    assert list(doc) == [f for f in IdentifyResult.__dataclass_fields__]
