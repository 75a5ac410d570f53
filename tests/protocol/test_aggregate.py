"""Aggregates and groups as the paper reports them (§6)."""

from __future__ import annotations

from agrivln.protocol import aggregate, group_rows, subtask_quantity


def row(sr, ne, done=None, total=None, scene="farm", q=None):
    return {
        "sr": sr,
        "ne_m": ne,
        "isr_done": done,
        "isr_total": total,
        "scene": scene,
        "subtask_quantity": q,
    }


def test_means_and_isr_as_mean_done_over_mean_total():
    agg = aggregate([row(1, 0.5, 2, 2), row(0, 3.5, 1, 3), row(0, 2.0, 0, 4)])
    assert agg.n == 3
    assert agg.sr == 1 / 3
    assert agg.ne_m == 2.0
    assert agg.isr_text() == "1.00 / 3.00"
    assert agg.isr_ratio == 3 / 9


def test_errors_are_left_out_and_empty_sets_are_none():
    agg = aggregate([row(None, None), row(1, 1.0)])
    assert agg.n == 1 and agg.sr == 1.0 and agg.isr_text() == "-"
    empty = aggregate([])
    assert empty.n == 0 and empty.sr is None and empty.isr_ratio is None


def test_groups_by_subtask_quantity_and_scene_in_paper_order():
    rows = [
        row(1, 0, q=2, scene="village"),
        row(0, 1, q=3, scene="farm"),
        row(0, 1, q=5, scene="forest"),
    ]
    assert list(group_rows(rows, "subtasks")) == ["2", "3+"]
    assert {k: len(v) for k, v in group_rows(rows, "subtasks4").items()} == {
        "2": 1,
        "3": 1,
        "4+": 1,
    }
    assert list(group_rows(rows, "scene")) == ["farm", "forest", "village"]


def test_quantity_falls_back_to_the_agents_list_and_says_so():
    assert subtask_quantity(row(1, 0, 1, 4)) == (4, "agent")
    assert subtask_quantity(row(1, 0, 1, 4, q=2)) == (2, "dataset")
    assert subtask_quantity(row(1, 0)) == (None, "none")
    assert list(group_rows([row(1, 0)], "subtasks")) == ["unknown"]
