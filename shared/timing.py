"""Loop timing statistics for the real-time loops: latency percentiles, late ticks, period jitter.

Pure: the caller passes the times (time.perf_counter() seconds), so the numbers are testable.
Recording a tick or a latency costs a few operations and no allocation, and a summary costs the
same at the end of a ten-hour run as after a second: latencies go into a histogram with
logarithmic bins 1 % wide (a percentile is reported as the upper edge of its bin, so it is never
below the true value and at most 1 % above it), the period into running sums; maxima are exact.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

BIN_MIN_S = 1e-6       # latencies below 1 µs share the first bin
BIN_MAX_S = 100.0      # and above 100 s the last
BIN_RATIO = 1.01       # each bin's upper edge is 1 % above its lower edge
_LOG_RATIO = math.log(BIN_RATIO)
N_BINS = math.ceil(math.log(BIN_MAX_S / BIN_MIN_S) / _LOG_RATIO) + 1
UPPER_EDGES_S = BIN_MIN_S * BIN_RATIO ** np.arange(N_BINS)


def latency_bin(latency_s: float) -> int:
    if latency_s <= BIN_MIN_S:
        return 0
    return min(N_BINS - 1, math.ceil(math.log(latency_s / BIN_MIN_S) / _LOG_RATIO))


@dataclass
class LoopStats:
    period_s: float
    late_after_s: float = 0.0              # a tick is late when it starts this long after its slot
    ticks: int = 0
    late_ticks: int = 0
    answered_count: int = 0
    latency_max_s: float = 0.0
    _latency_counts: list[int] = field(default_factory=lambda: [0] * N_BINS)
    # period statistics by Welford's running mean and sum of squared deviations
    _periods: int = 0
    _period_mean_s: float = 0.0
    _period_m2: float = 0.0
    period_max_s: float = 0.0
    _sent: OrderedDict[int, float] = field(default_factory=OrderedDict)
    _last_tick_s: float | None = None

    def __post_init__(self) -> None:
        if not self.late_after_s:
            self.late_after_s = 0.5 * self.period_s

    def tick(self, scheduled_s: float, started_s: float) -> None:
        self.ticks += 1
        if started_s - scheduled_s > self.late_after_s:
            self.late_ticks += 1
        if self._last_tick_s is not None:
            p = started_s - self._last_tick_s
            self._periods += 1
            d = p - self._period_mean_s
            self._period_mean_s += d / self._periods
            self._period_m2 += d * (p - self._period_mean_s)
            if p > self.period_max_s:
                self.period_max_s = p
        self._last_tick_s = started_s

    def sent(self, stamp_ns: int, t_s: float) -> None:
        """A state stamped `stamp_ns` went out at `t_s`."""
        self._sent[stamp_ns] = t_s
        if len(self._sent) > 1024:
            self._sent.popitem(last=False)

    def answered(self, stamp_ns: int, t_s: float) -> None:
        """The command answering the state stamped `stamp_ns` arrived at `t_s`."""
        t0 = self._sent.pop(stamp_ns, None)
        if t0 is None:
            return
        latency = t_s - t0
        self._latency_counts[latency_bin(latency)] += 1
        self.answered_count += 1
        if latency > self.latency_max_s:
            self.latency_max_s = latency

    def latency_percentile_s(self, q: float) -> float:
        """The upper edge of the bin holding the q-th percentile (0 < q <= 100) of the latencies."""
        counts = np.array(self._latency_counts)
        total = int(counts.sum())
        if total == 0:
            return math.nan
        rank = max(1, math.ceil(q / 100.0 * total))   # the rank-th smallest latency
        k = int(np.searchsorted(np.cumsum(counts), rank))
        return min(float(UPPER_EDGES_S[k]), self.latency_max_s)

    def summary(self) -> dict[str, float]:
        out = {"ticks": float(self.ticks), "late_ticks": float(self.late_ticks),
               "late_fraction": self.late_ticks / self.ticks if self.ticks else 0.0}
        if self.answered_count:
            out |= {"latency_p50_us": self.latency_percentile_s(50) * 1e6,
                    "latency_p99_us": self.latency_percentile_s(99) * 1e6,
                    "latency_max_us": self.latency_max_s * 1e6, "answered": float(self.answered_count)}
        if self._periods:
            out |= {"period_mean_us": self._period_mean_s * 1e6,
                    "period_jitter_us": math.sqrt(self._period_m2 / self._periods) * 1e6,
                    "period_max_us": self.period_max_s * 1e6}
        return out
