"""LoopStats: the real-time loop's latency percentiles, late ticks and period jitter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.timing import LoopStats


def feed_latencies(stats: LoopStats, latencies_s: np.ndarray) -> None:
    for k, lat in enumerate(latencies_s):
        stats.sent(k, 10.0 + k * 1e-3)
        stats.answered(k, 10.0 + k * 1e-3 + lat)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_percentiles_are_within_one_percent_above_the_exact_ones(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # a body around 300 µs and a heavy tail to 50 ms, as a loaded machine gives
    lat = np.concatenate([rng.lognormal(math.log(300e-6), 0.3, 5000), rng.uniform(1e-3, 50e-3, 60)])
    rng.shuffle(lat)
    stats = LoopStats(1e-3)
    feed_latencies(stats, lat)
    s = stats.summary()
    assert s["answered"] == len(lat)
    assert s["latency_max_us"] == pytest.approx(lat.max() * 1e6, rel=1e-9)
    for q, key in ((50, "latency_p50_us"), (99, "latency_p99_us")):
        exact = np.percentile(lat, q, method="inverted_cdf") * 1e6
        assert exact <= s[key] <= exact * 1.01 + 1e-9, (q, exact, s[key])


def test_answers_to_unknown_or_repeated_states_are_not_latencies() -> None:
    stats = LoopStats(1e-3)
    stats.sent(5, 1.0)
    stats.answered(4, 1.0005)      # never sent
    stats.answered(5, 1.0004)
    stats.answered(5, 1.0009)      # a repeat of the same answer
    s = stats.summary()
    assert s["answered"] == 1
    assert 400 - 1e-6 <= s["latency_p50_us"] <= 404


def test_late_ticks_and_period_jitter() -> None:
    rng = np.random.default_rng(3)
    period = 1e-3
    delays = np.abs(rng.normal(0, 100e-6, 2000))
    delays[::100] = 2e-3               # 20 ticks far behind their slot
    stats = LoopStats(period)
    starts = np.arange(2000) * period + delays
    for k, t in enumerate(starts):
        stats.tick(k * period, t)
    s = stats.summary()
    assert s["ticks"] == 2000
    assert s["late_ticks"] == int(np.sum(delays > 0.5 * period)) >= 20
    periods = np.diff(starts)
    assert s["period_mean_us"] == pytest.approx(periods.mean() * 1e6, rel=1e-9)
    assert s["period_jitter_us"] == pytest.approx(periods.std() * 1e6, rel=1e-6)
    assert s["period_max_us"] == pytest.approx(periods.max() * 1e6, rel=1e-12)


def test_empty_summary_has_no_made_up_figures() -> None:
    s = LoopStats(1e-3).summary()
    assert s == {"ticks": 0.0, "late_ticks": 0.0, "late_fraction": 0.0}
