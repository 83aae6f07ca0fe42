"""Figures: the time axis runs from the start, lines break at holes in the data, the title says
how much is missing, and long lines are reduced to what their pixels show (every extreme kept)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deva_ros.plotting import PLOT_BUCKETS, Timeline, plot_closed_loop
from deva_ros.sim.closed_loop import COLUMN_NAMES

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _epoch_times(n: int, lost: slice) -> np.ndarray:
    """1 kHz stamps in epoch seconds with the periods in ``lost`` missing."""
    k = np.delete(np.arange(n), np.arange(n)[lost])
    return 1.7e9 + k * 1e-3


def test_time_from_the_start_and_holes_as_nan() -> None:
    """Epoch stamps become seconds from the first sample; a 40-period hole gives one NaN
    point in the drawn line and is counted as 40 missing periods."""
    t = _epoch_times(1000, slice(300, 340))
    time = Timeline.of(t)
    assert time.t[0] == 0.0 and time.t[-1] == pytest.approx(0.999, abs=1e-6)
    assert time.period == pytest.approx(1e-3, abs=1e-6) and time.missing == 40  # float epochs
    assert time.note == "40 of 1000 periods missing (lines broken at the holes)"
    x, y = time.line(np.arange(len(t), dtype=float))
    (at,) = np.flatnonzero(np.isnan(x))
    assert (
        np.isnan(y[at]) and x[at - 1] == pytest.approx(0.299) and x[at + 1] == pytest.approx(0.34)
    )
    assert len(x) == len(t) + 1


def test_complete_run_has_no_hole_and_no_note() -> None:
    time = Timeline.of(np.arange(500) * 1e-3)
    assert time.missing == 0 and time.note == ""
    x, y = time.line(np.ones(500))
    assert not np.isnan(x).any() and not np.isnan(y).any() and len(x) == 500


def test_long_line_keeps_every_extreme_and_breaks_at_holes() -> None:
    """600 000 samples with one-sample spikes and a 2 s hole: a few thousand points are drawn,
    the spikes' values are among them, and the hole is still a break."""
    t = _epoch_times(600_000, slice(200_000, 202_000))
    rng = np.random.default_rng(0)
    y = rng.standard_normal(len(t))
    y[[1234, 456_789]] = (50.0, -70.0)  # spikes of one sample
    time = Timeline.of(t)
    x, drawn = time.line(y)
    assert len(x) <= 2 * (PLOT_BUCKETS + 2) + 2
    assert np.nanmax(drawn) == 50.0 and np.nanmin(drawn) == -70.0
    holes = np.flatnonzero(np.isnan(x))
    assert len(holes) == 1
    assert x[holes[0] - 1] < 200.0 < 202.0 <= x[holes[0] + 1]
    assert time.missing == 2000


def _columns(t: np.ndarray) -> dict[str, np.ndarray]:
    n = len(t)
    out = {name: np.sin(np.arange(n) * 1e-3 + i) for i, name in enumerate(COLUMN_NAMES)}
    out["t"] = t
    out["S_d_command"] = np.full(n, 50.0)
    return out


def test_plot_of_a_run_with_holes_is_written(tmp_path: Path) -> None:
    """A bringup-like run (epoch stamps, a hole, NaN in a column) plots without error."""
    columns = _columns(_epoch_times(3000, slice(1000, 1400)))
    columns["controller_S_c"][2000:2100] = np.nan
    plot_closed_loop(columns, tmp_path / "a.png", "holes", note="controller_state: 100 missing")
    assert (tmp_path / "a.png").read_bytes()[:8] == PNG_MAGIC
