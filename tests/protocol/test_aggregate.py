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


def test_rows_may_be_objects_as_well_as_mappings():
    """Score objects (attributes, not keys) aggregate and group like their dict form."""
    from types import SimpleNamespace

    dicts = [row(1, 0.5, 2, 2, q=2), row(0, 3.5, 1, 3, scene="forest", q=3)]
    objects = [SimpleNamespace(**d) for d in dicts]
    assert aggregate(objects) == aggregate(dicts)
    assert aggregate(objects).n == 2 and aggregate(objects).isr_n == 2
    assert {k: len(v) for k, v in group_rows(objects, "scene").items()} == {"farm": 1, "forest": 1}
    # An object without a field reads as missing, as a mapping without the key does.
    assert aggregate([SimpleNamespace(sr=1, ne_m=0.0)]).isr_n == 0


def test_an_empty_set_is_all_none_with_no_episodes_counted():
    """The empty aggregate: nothing counted, every mean None, and its JSON form says so."""
    empty = aggregate([row(None, None)])
    assert empty == aggregate([])
    assert empty.to_dict() == {
        "n": 0, "sr": None, "ne_m": None, "isr_done_mean": None, "isr_total_mean": None,
        "isr_n": 0, "isr_ratio": None,
    }  # fmt: skip


def test_json_form_carries_every_figure():
    """``to_dict`` holds each figure under its documented key, the ISR ratio included."""
    agg = aggregate([row(1, 0.5, 2, 2), row(0, 3.5, 1, 4), row(0, 1.0)])
    assert agg.to_dict() == {
        "n": 3, "sr": 1 / 3, "ne_m": 5 / 3, "isr_done_mean": 1.5, "isr_total_mean": 3.0,
        "isr_n": 2, "isr_ratio": 0.5,
    }  # fmt: skip


def test_isr_text_needs_both_means():
    """A half-filled ISR (done known, N unknown, or the reverse) shows as ``-``."""
    from agrivln.protocol import Aggregate

    assert Aggregate(1, 1.0, 0.0, 2.0, None, 1).isr_text() == "-"
    assert Aggregate(1, 1.0, 0.0, None, 3.0, 1).isr_text() == "-"
    assert Aggregate(1, 1.0, 0.0, 2.0, 3.0, 1).isr_text(1) == "2.0 / 3.0"


def test_one_subtask_is_its_own_group_and_subtasks_is_the_default():
    """Quantity 1 (and 0) is group ``1``; ``group_rows`` groups by ``subtasks`` by default."""
    rows = [row(1, 0, q=1), row(1, 0, q=0), row(0, 1, q=4)]
    assert {k: len(v) for k, v in group_rows(rows).items()} == {"1": 2, "3+": 1}
    assert list(group_rows(rows)) == list(group_rows(rows, "subtasks"))


def test_groups_come_in_display_order_whatever_the_row_order():
    """Groups sort by the paper's order, not by first appearance of a row."""
    rows = [row(0, 1), row(0, 1, q=5), row(0, 1, q=3), row(1, 0, q=2), row(1, 0, q=1)]
    assert list(group_rows(rows, "subtasks")) == ["1", "2", "3+", "unknown"]
    assert list(group_rows(rows, "subtasks4")) == ["1", "2", "3", "4+", "unknown"]


def test_scenes_come_in_the_papers_order_then_others_by_name():
    """A2A's scenes first in the paper's order, then other scene names sorted, a missing
    scene as ``unknown``."""
    from agrivln.data import SCENES

    rows = [row(1, 0, scene=s) for s in ["zoo", *reversed(SCENES), "orchard"]]
    rows.append(row(1, 0, scene=None))
    assert list(group_rows(rows, "scene")) == [*SCENES, "orchard", "unknown", "zoo"]
