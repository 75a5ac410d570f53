"""live.json's latency figures are nearest-rank percentiles: the smallest value with at least
that fraction of the values at or below it."""

from __future__ import annotations

import pytest

from agrivln.live import summarize


@pytest.mark.parametrize(
    ("values_ms", "p50", "p95"),
    [
        ([30, 10, 20], 20, 30),  # three: the middle one, then the largest
        ([10, 20, 30, 40], 20, 40),  # four: rank 2 (2 of 4 at or below), rank 4
        ([5], 5, 5),
        (list(range(1, 21)), 10, 19),  # twenty: ranks 10 and 19
        (list(range(1, 101)), 50, 95),
    ],
)
def test_p50_and_p95_are_nearest_rank(values_ms, p50, p95):
    summary = summarize([v / 1000 for v in values_ms])
    assert summary.n == len(values_ms)
    assert summary.p50_ms == pytest.approx(p50)
    assert summary.p95_ms == pytest.approx(p95)
    assert summary.max_ms == pytest.approx(max(values_ms))


def test_nothing_measured_is_none():
    summary = summarize([])
    assert (summary.n, summary.p50_ms, summary.p95_ms, summary.max_ms) == (0, None, None, None)
    assert summary.text() == "none measured"
