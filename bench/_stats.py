"""Small helpers the benchmark modules share: medians, spreads and row construction."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def row(name: str, value: float, unit: str, spread: float | None = None, baseline: str | None = None,
        ratio: float | None = None, note: str = "") -> dict:
    return {"name": name, "value": float(value), "unit": unit, "spread": None if spread is None else float(spread),
            "baseline": baseline, "ratio": None if ratio is None else float(ratio), "note": note}


def median_iqr(values: list[float] | np.ndarray) -> tuple[float, float]:
    a = np.asarray(values, float)
    q1, q2, q3 = np.percentile(a, [25, 50, 75])
    return float(q2), float(q3 - q1)


def time_per_call_us(fn: Callable[[], object], number: int, repeats: int) -> tuple[float, float]:
    """Median and IQR over `repeats` of the mean time of one call, in microseconds."""
    fn()
    per = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        per.append((time.perf_counter() - t0) / number * 1e6)
    return median_iqr(per)
