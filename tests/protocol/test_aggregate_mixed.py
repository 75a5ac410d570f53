"""Aggregates over mixed rows: with and without a subtask list, scored and errored (§6).

These close two gaps a mutation run found: ISR averaged over every row (rows without a list
counted as 0 of 0) and NE averaged with errored rows counted as 0 m both passed the suite.
The per-scene chart of the viewer aggregates such rows too, so it is checked as well.
"""

from __future__ import annotations

import pytest

from agrivln.protocol import aggregate, group_rows


def _row(sr, ne, done=None, total=None, scene="farm", error=None):
    return {"sr": sr, "ne_m": ne, "isr_done": done, "isr_total": total, "scene": scene,
            "subtask_quantity": None, "error": error}  # fmt: skip


def test_isr_counts_only_rows_with_a_subtask_list():
    """Two rows with lists (2 of 3 and 1 of 3 done) and two without: ISR is 1.5 / 3 over the
    two, not 0.75 / 1.5 over all four; SR and NE still count all four."""
    rows = [_row(1, 0.0, 2, 3), _row(0, 2.0, 1, 3), _row(1, 1.0), _row(0, 3.0)]
    agg = aggregate(rows)
    assert agg.n == 4 and agg.isr_n == 2
    assert agg.isr_done_mean == pytest.approx(1.5) and agg.isr_total_mean == pytest.approx(3.0)
    assert agg.isr_text() == "1.50 / 3.00" and agg.isr_ratio == pytest.approx(0.5)
    assert agg.sr == pytest.approx(0.5) and agg.ne_m == pytest.approx(1.5)


def test_a_list_with_nothing_done_still_counts():
    """isr_done 0 (or missing) with a list counts as 0 done of N, not as no list."""
    agg = aggregate([_row(1, 0.0, 0, 4), _row(1, 0.0, None, 2), _row(1, 0.0)])
    assert agg.isr_n == 2 and agg.isr_done_mean == 0.0 and agg.isr_total_mean == 3.0


def test_ne_leaves_errored_rows_out():
    """NE 4 m and 2 m over two scored rows, plus two errored rows: mean 3 m (not 1.5 m)."""
    rows = [_row(1, 4.0), _row(0, 2.0), _row(None, None, error="E"), _row(None, 0.0, error="E")]
    agg = aggregate(rows)
    assert agg.n == 2 and agg.ne_m == pytest.approx(3.0) and agg.sr == pytest.approx(0.5)


def test_the_per_scene_chart_aggregates_mixed_rows_the_same_way():
    """The viewer's NE-by-scene bars are the aggregates of each scene's scored rows."""
    from agrivln.report._run_page import charts_html

    class _Run:
        label = "run"

    rows = [
        _row(1, 4.0, scene="farm"),
        _row(None, None, scene="farm", error="E"),
        _row(0, 2.0, 1, 2, scene="forest"),
        _row(1, 6.0, scene="forest"),
    ]
    html = charts_html([_Run()], {0: rows})
    # NE bars: farm 4.00 (the errored row left out), forest 4.00 (both scored rows).
    ne_chart = html[html.index("NE (m) by scene") :]
    assert ne_chart.count(">4.00<") == 2 and ">2.00<" not in ne_chart
    groups = group_rows(rows, "scene")
    assert aggregate(groups["farm"]).ne_m == pytest.approx(4.0)
    assert aggregate(groups["forest"]).isr_n == 1
