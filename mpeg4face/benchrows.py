"""One benchmark result row, the format every benchmark module returns."""
from __future__ import annotations


def row(name: str, value: float, unit: str, target: str = "", samples: list[float] | None = None) -> dict:
    """``{"metric", "median", "unit", "target", "runs"}``: ``value`` is the median of
    ``samples`` (or the one measurement)."""
    return {"metric": name, "median": value, "unit": unit, "target": target,
            "runs": len(samples) if samples else 1}
