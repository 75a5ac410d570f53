"""Latency figures of a live run (p50, p95, max of each per-step figure)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["LatencySummary", "summarize"]


@dataclass(frozen=True, slots=True)
class LatencySummary:
    """p50, p95 and max of one figure, in milliseconds (``None`` when nothing was measured)."""

    n: int
    p50_ms: float | None
    p95_ms: float | None
    max_ms: float | None

    def to_record(self) -> dict[str, float | int | None]:
        """A JSON-ready dict."""
        return {"n": self.n, "p50_ms": self.p50_ms, "p95_ms": self.p95_ms, "max_ms": self.max_ms}

    def text(self) -> str:
        """``p50 12 ms, p95 30 ms, max 41 ms (n=20)``."""
        if not self.n:
            return "none measured"
        return f"p50 {self.p50_ms:.0f} ms, p95 {self.p95_ms:.0f} ms, max {self.max_ms:.0f} ms (n={self.n})"


def _percentile(ordered: Sequence[float], fraction: float) -> float:
    """The nearest-rank percentile of sorted values (the smallest value with at least
    ``fraction`` of the values at or below it)."""
    rank = max(1, math.ceil(fraction * len(ordered)))
    return ordered[rank - 1]


def summarize(values_s: Sequence[float]) -> LatencySummary:
    """The summary of latencies given in seconds (nearest-rank percentiles)."""
    ordered = sorted(v * 1000 for v in values_s)
    if not ordered:
        return LatencySummary(0, None, None, None)
    return LatencySummary(
        len(ordered),
        round(_percentile(ordered, 0.5), 2),
        round(_percentile(ordered, 0.95), 2),
        round(ordered[-1], 2),
    )
