"""One benchmark result row, the format every benchmark module returns."""
from __future__ import annotations

import statistics
import time


def row(name: str, value: float, unit: str, target: str = "", samples: list[float] | None = None) -> dict:
    """``{"metric", "median", "unit", "target", "runs"}``: ``value`` is the median of
    ``samples`` (or the one measurement)."""
    return {"metric": name, "median": value, "unit": unit, "target": target,
            "runs": len(samples) if samples else 1}


def median_time(fn, repeat: int) -> tuple[float, list[float]]:
    """``fn()`` run ``repeat`` times: the median and every time (seconds)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times
