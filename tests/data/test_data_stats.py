"""Dataset statistics and fingerprint, checked against numbers worked out by hand."""

from __future__ import annotations

import json

import pytest

from agrivln.data import dataset_fingerprint, dataset_stats, load_dataset
from agrivln.data._stats import word_histogram


def _dataset(episode_factory):
    # farm_1: 4 words, FORWARD 0-3, LEFT 3-4, STOP 4-5 -> T_stop 4.0; 2 subtasks; 10 m.
    episode_factory(
        "farm_1",
        instruction="go to the barn",
        labels=[("[FORWARD]", 0, 3), ("[LEFT ROTATE]", 3, 4), ("[STOP]", 4, 5)],
        length=10.0,
        info_extra={"subtask_quantity": 2},
    )
    # farm_2: 6 words, FORWARD 0-2, WAIT 2-3, RIGHT 3-4, STOP 4-6 -> T_stop 4.0; 3 subtasks; 4 m.
    episode_factory(
        "farm_2",
        instruction="walk on then turn right now",
        labels=[("[FORWARD]", 0, 2), ("[WAIT]", 2, 3), ("[RIGHT ROTATE]", 3, 4), ("[STOP]", 4, 6)],
        length=4.0,
        info_extra={"subtask_quantity": 3},
    )
    # forest_1: 11 words, FORWARD 0-7, STOP 7-8 -> T_stop 7.0; no quantity; no length.
    episode_factory(
        "forest_1",
        instruction="one two three four five six seven eight nine ten eleven",
        labels=[("[FORWARD]", 0, 7), ("[STOP]", 7, 8)],
        length=None,
    )
    return load_dataset(episode_factory.root)


def test_stats_by_hand(episode_factory):
    stats = dataset_stats(_dataset(episode_factory), bin_words=5)
    assert stats.episodes == 3
    assert stats.episodes_per_scene == {"farm": 2, "forest": 1}
    assert (stats.instruction_words.min, stats.instruction_words.max) == (4, 11)
    assert stats.instruction_words.mean == pytest.approx(7.0)
    assert [(b.low, b.high, b.count) for b in stats.instruction_histogram] == [
        (0, 4, 1),
        (5, 9, 1),
        (10, 14, 1),
    ]
    assert stats.subtask_quantity == {"2": 1, "3": 1} and stats.subtask_quantity_missing == 1
    assert (stats.length_m.n, stats.length_m.min, stats.length_m.mean, stats.length_m.max) == (
        2,
        4.0,
        7.0,
        10.0,
    )
    assert stats.length_missing == 1
    assert (stats.duration_s.min, stats.duration_s.max) == (4.0, 7.0)
    assert stats.duration_s.mean == pytest.approx(5.0)
    # Labelled time: 5 + 6 + 8 = 19 s. FORWARD 3+2+7 = 12, LEFT 1, RIGHT 1, STOP 1+2+1 = 4, WAIT 1.
    assert stats.action_time_s == {
        "[FORWARD]": 12.0,
        "[LEFT ROTATE]": 1.0,
        "[RIGHT ROTATE]": 1.0,
        "[STOP]": 4.0,
        "[WAIT]": 1.0,
    }
    assert stats.action_share["[FORWARD]"] == pytest.approx(12 / 19)
    assert sum(stats.action_share.values()) == pytest.approx(1.0)
    json.loads(stats.model_dump_json())  # JSON-able


def test_stats_without_quantity_and_empty():
    stats = dataset_stats([])
    assert stats.episodes == 0 and stats.subtask_quantity is None
    assert stats.instruction_words.n == 0 and stats.instruction_histogram == []


def test_histogram_auto_width_and_gaps():
    bins = word_histogram([3, 3, 25], bins=10)  # span 23 -> width 5 (round up of 2.3 -> 5)
    assert [(b.low, b.count) for b in bins] == [(0, 2), (5, 0), (10, 0), (15, 0), (20, 0), (25, 1)]
    assert sum(b.count for b in word_histogram(list(range(30, 80)))) == 50


def test_fingerprint(episode_factory, tmp_path):
    dataset = _dataset(episode_factory)
    first = dataset_fingerprint(dataset)
    assert len(first) == 64 and first == dataset_fingerprint(list(reversed(dataset.episodes)))
    # Frames do not count.
    (episode_factory.root / "farm_1" / "frames" / "frame_0'0.jpg").write_bytes(b"other")
    assert dataset_fingerprint(load_dataset(episode_factory.root)) == first
    episode_factory(
        "farm_1",
        instruction="go to the barn now",
        labels=[("[FORWARD]", 0, 3), ("[LEFT ROTATE]", 3, 4), ("[STOP]", 4, 5)],
        length=10.0,
    )
    assert dataset_fingerprint(load_dataset(episode_factory.root)) != first


@pytest.mark.parametrize(
    "change",
    [
        {"instruction": "go to the shed"},
        {"labels": [("[FORWARD]", 0, 3), ("[LEFT ROTATE]", 3, 4.2), ("[STOP]", 4.2, 5)]},
        {"length": 10.5},
        {"length": None},
    ],
    ids=["instruction", "labels", "length", "no-length"],
)
def test_the_fingerprint_changes_with_each_field_a_score_depends_on(episode_factory, change):
    """Each of the instruction, the labels and the length alone changes the fingerprint (a
    run folder made on the old dataset is then refused on resume: NE depends on the length)."""
    first = dataset_fingerprint(_dataset(episode_factory))
    fields = dict(
        instruction="go to the barn",
        labels=[("[FORWARD]", 0, 3), ("[LEFT ROTATE]", 3, 4), ("[STOP]", 4, 5)],
        length=10.0,
        info_extra={"subtask_quantity": 2},
    )
    episode_factory("farm_1", **fields)
    assert dataset_fingerprint(load_dataset(episode_factory.root)) == first  # rewritten alike
    episode_factory("farm_1", **{**fields, **change})
    assert dataset_fingerprint(load_dataset(episode_factory.root)) != first
