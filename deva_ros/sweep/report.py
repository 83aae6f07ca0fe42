"""What a finished sweep tells in a few figures: counts, the worst members, one line."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from deva_ros.sweep.columns import FAILURE

RANK_BY = "rms_dev_ideal"  # the Fig 10 question: how far from the ideal Eq 28 response


def column(table: pa.Table, name: str) -> np.ndarray:
    """A table column as a numpy array (nulls: NaN for numbers)."""
    values = table.column(name)
    if pa.types.is_floating(values.type) or pa.types.is_integer(values.type):
        return np.asarray(values.to_numpy(zero_copy_only=False), dtype=float)
    return np.asarray(values.to_pylist(), dtype=object)


def worst(table: pa.Table, n: int = 10) -> list[int]:
    """Row numbers of the ``n`` worst members: diverged first (earliest first), then by
    RMS(delta - delta_ideal), largest first."""
    stable = column(table, "stable").astype(bool)
    diverged_at = np.nan_to_num(column(table, "diverged_at"), nan=np.inf)
    rank = np.nan_to_num(column(table, RANK_BY), nan=np.inf)
    order = np.lexsort((-rank, diverged_at, stable))
    return [int(i) for i in order[:n]]


@dataclass(frozen=True)
class Summary:
    """Counts and extremes of a finished table (sweep.json's summary)."""

    members: int
    diverged: int
    failed: int  # members the batch path could not run (their error: the failure column)
    worst_rank: float | None  # RMS(delta - delta_ideal) of the worst stable member [m]
    worst_member: int | None
    worst_rows: list[dict[str, Any]]  # the table's rows of the worst members (its columns)
    predicted_unstable: int = 0  # members the stability check predicted to diverge
    mispredicted: int = 0  # members whose simulated stability differs from the prediction

    def line(self, seconds: float, where: str, files: str) -> str:
        """The one-line summary printed at the end."""
        stable = self.members - self.diverged
        worst_text = (
            f"; worst stable rms(delta - delta_ideal) {self.worst_rank * 1e3:.4g} mm "
            f"(member {self.worst_member})" if self.worst_rank is not None else ""
        )  # fmt: skip
        failed = f" ({self.failed} could not run: see column {FAILURE})" if self.failed else ""
        check = (f" ({self.predicted_unstable} predicted unstable by the check, "
                 f"{self.mispredicted} simulated otherwise)")  # fmt: skip
        return (f"sweep: {self.members} members in {seconds:.1f} s on {where}: {stable} stable, "
                f"{self.diverged} diverged{check}{failed}{worst_text}; wrote {files}")  # fmt: skip


def summarise(table: pa.Table) -> Summary:
    """The Summary of a finished table."""
    stable = column(table, "stable").astype(bool)
    failed = column(table, FAILURE) if FAILURE in table.column_names else np.array([])
    rank = np.where(stable, column(table, RANK_BY), np.nan)
    top = int(np.nanargmax(rank)) if np.isfinite(rank).any() else None
    rows = table.take(worst(table)).to_pylist()
    predicted = (column(table, "predicted_stable").astype(bool)
                 if "predicted_stable" in table.column_names else stable)  # fmt: skip
    return Summary(
        members=table.num_rows, diverged=int((~stable).sum()),
        failed=int(sum(1 for f in failed if f)),
        worst_rank=float(rank[top]) if top is not None else None,
        worst_member=int(column(table, "member")[top]) if top is not None else None,
        worst_rows=rows, predicted_unstable=int((~predicted).sum()),
        mispredicted=int((predicted != stable).sum()),
    )  # fmt: skip
