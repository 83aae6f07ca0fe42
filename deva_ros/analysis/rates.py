"""Per topic: message rate and gaps in the log (record) times, and the messages lost, from the
gaps in the header stamps against the topic's nominal rate. Accumulated batch by batch.

The nominal period is the median interval. Intervals are kept as a histogram in microseconds
(a few thousand distinct values at most for a 1 kHz topic), so memory does not grow with the
bag; the longest interval is kept exactly. An interval beyond GAP_FACTOR nominal periods is a
gap, worth (interval / period - 1) messages, rounded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from deva_ros.analysis.results import LossFigures, RateFigures, StampLoss, TopicRate

GAP_FACTOR = 1.5  # an interval longer than this many nominal periods is a gap
QUANTUM = 1000  # ns: intervals are counted to the microsecond


@dataclass
class Intervals:
    """The intervals between a topic's successive times [ns], as they come."""

    count: int = 0
    first: int | None = None
    last: int | None = None
    low: int | None = None
    high: int | None = None
    longest: int = -1  # ns
    longest_at: int = 0  # ns, the time before the longest interval
    backwards: int = 0  # times earlier than the one before
    histogram: dict[int, int] = field(default_factory=dict)  # interval [us] -> how many

    def add(self, times: NDArray[np.int64]) -> None:
        if not len(times):
            return
        previous = np.array([] if self.last is None else [self.last], dtype=np.int64)
        both = np.concatenate((previous, times))
        dt = np.diff(both)
        self.backwards += int(np.count_nonzero(dt < 0))
        if len(dt):
            k = int(np.argmax(dt))
            if dt[k] > self.longest:
                self.longest, self.longest_at = int(dt[k]), int(both[k])
            bins, counts = np.unique(np.rint(dt / QUANTUM).astype(np.int64), return_counts=True)
            for b, n in zip(bins.tolist(), counts.tolist(), strict=True):
                self.histogram[b] = self.histogram.get(b, 0) + n
        self.count += len(times)
        self.first = int(times[0]) if self.first is None else self.first
        self.last = int(times[-1])
        self.low = int(times.min()) if self.low is None else min(self.low, int(times.min()))
        self.high = int(times.max()) if self.high is None else max(self.high, int(times.max()))

    def median(self) -> float | None:
        """The median interval [s] (to the microsecond)."""
        if not self.histogram:
            return None
        bins = np.array(sorted(self.histogram), dtype=np.int64)
        counts = np.array([self.histogram[b] for b in bins.tolist()])
        cumulative = np.cumsum(counts)
        total = int(cumulative[-1])
        lo = bins[np.searchsorted(cumulative, (total - 1) // 2 + 1)]
        hi = bins[np.searchsorted(cumulative, total // 2 + 1)]
        median: float = 0.5 * (lo + hi) * QUANTUM * 1e-9
        return median

    def gaps(self, period: float) -> tuple[int, int]:
        """(gaps, messages they are worth) against the nominal ``period`` [s]."""
        if period <= 0.0:
            return 0, 0
        gaps = missing = 0
        for b, n in self.histogram.items():
            dt = b * QUANTUM * 1e-9
            if dt > GAP_FACTOR * period:
                gaps += n
                missing += n * int(np.rint(dt / period) - 1)
        return gaps, missing


@dataclass
class TopicRates:
    """Log times (rates, gaps) and stamps (losses) of every contract topic."""

    logs: dict[str, Intervals] = field(default_factory=dict)
    stamps: dict[str, Intervals] = field(default_factory=dict)

    def add(self, topic: str, log_ns: NDArray[np.int64], t: NDArray[np.float64]) -> None:
        """A batch of one topic's messages: log times [ns] (in reading order), stamps [s] (in
        any order: sorted here, as messages of one topic may be logged out of stamp order)."""
        self.logs.setdefault(topic, Intervals()).add(log_ns)
        stamps = np.sort(np.rint(t * 1e9).astype(np.int64))
        self.stamps.setdefault(topic, Intervals()).add(stamps)

    def rates(self) -> dict[str, TopicRate]:
        """Per topic, from the log times: messages, mean rate [Hz], median period [s], the
        longest interval [s] and when, gaps (intervals > 1.5 median periods) and the
        messages they are worth (interval / median period - 1, rounded)."""
        start = min((i.low for i in self.logs.values() if i.low is not None), default=0)
        out = {}
        for topic, i in self.logs.items():
            figures = None
            median = i.median()
            if i.count > 1 and median is not None:
                span = (i.high - i.low) * 1e-9  # type: ignore[operator]  # count > 1: low and high are set
                gaps, missing = i.gaps(median)
                figures = RateFigures(
                    rate_hz=(i.count - 1) / span if span > 0 else None,
                    median_period=median,
                    max_interval=i.longest * 1e-9,
                    max_interval_at=(i.longest_at - start) * 1e-9,
                    gaps=gaps,
                    missing_estimate=missing,
                )
            out[topic] = TopicRate(i.count, figures)
        return out

    def losses(self) -> dict[str, StampLoss]:
        """Per topic, from the header stamps (the log time for unstamped types): messages
        received, the nominal period [s] (median interval), messages missing in stamp gaps
        against it, and the periods the run spans (received + missing)."""
        out = {}
        for topic, i in self.stamps.items():
            period = i.median()
            figures = None
            if i.count > 2 and period:
                gaps, missing = i.gaps(period)
                figures = LossFigures(missing, i.count + missing, gaps, i.backwards)
            out[topic] = StampLoss(i.count, period, figures)
        return out
