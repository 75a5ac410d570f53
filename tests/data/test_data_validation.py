"""One test per kind of bad file: the episode is skipped and the message says what and where."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agrivln.actions import Action
from agrivln.data import DatasetError, LabelInterval, check_dataset, load_dataset, load_episode
from agrivln.protocol import ProtocolConfig


def _only_error(dataset, episode: str):
    errors = [p for p in dataset.errors if p.episode == episode]
    assert len(errors) == 1, [str(p) for p in dataset.problems]
    assert episode in dataset.skipped
    assert episode not in [e.id for e in dataset.episodes]
    return errors[0]


def test_good_episode_loads_every_field(episode_factory):
    episode_factory(
        "farm_12",
        info_extra={"MIa": "walk left", "MIn": "x", "MIv": "y", "subtask_quantity": 3},
        length=7.5,
    )
    dataset = load_dataset(episode_factory.root)
    assert dataset.problems == []
    (episode,) = dataset.episodes
    assert episode.id == "farm_12" and episode.scene == "farm"
    assert episode.length_m == 7.5 and episode.subtask_quantity == 3
    assert dict(episode.extra) == {"MIa": "walk left", "MIn": "x", "MIv": "y"}
    assert episode.labels[0] == LabelInterval(Action.FORWARD, 0, 3000)
    assert episode.t_stop_ms == 6000
    assert episode.frames is not None and episode.frames.has(6800)
    assert episode.frames.jpeg(0)[:2] == b"\xff\xd8"


def test_bad_episode_is_skipped_and_the_rest_loads(episode_factory):
    episode_factory("farm_1")
    episode_factory("farm_2", raw_label_json="[")
    episode_factory("greenhouse_1")
    dataset = load_dataset(episode_factory.root)
    assert [e.id for e in dataset.episodes] == ["farm_1", "greenhouse_1"]
    assert dataset.skipped == ["farm_2"]


@pytest.mark.parametrize("length, expected", [(0, 0.0), (-2.5, -2.5), (3, 3.0)])
def test_length_zero_negative_kept(episode_factory, length, expected):
    episode_factory("farm_1", length=length)
    (episode,) = load_dataset(episode_factory.root).episodes
    assert episode.length_m == expected


def test_missing_length_is_a_warning_and_none(episode_factory):
    episode_factory("farm_1", length=None)
    dataset = load_dataset(episode_factory.root)
    assert dataset.episodes[0].length_m is None
    (warning,) = dataset.warnings
    assert warning.location == "key 'length'" and "walking-speed rule" in str(warning)


def test_a_length_of_null_is_the_same_warning_as_no_length(episode_factory):
    """``"length": null`` is a length not known, as a missing key is: the episode loads, NE
    falls back to the walking-speed rule, and the warning says so (it is no type error)."""
    episode_factory("farm_1", length=None, info_extra={"length": None})
    assert '"length": null' in (episode_factory.root / "farm_1" / "info.json").read_text()
    dataset = load_dataset(episode_factory.root)
    assert dataset.errors == [] and dataset.skipped == []
    assert dataset.episodes[0].length_m is None
    (warning,) = dataset.warnings
    assert warning.location == "key 'length'" and "walking-speed rule" in str(warning)


def test_json_files_saved_with_a_byte_order_mark_load_as_without_one(episode_factory):
    """Windows Notepad writes UTF-8 with a byte-order mark: an info.json and a label.json
    that start with one are the same episode, with no problem reported."""
    folder = episode_factory("farm_1", instruction="walk to the shed", length=7.5)
    plain = load_dataset(episode_factory.root)
    for name in ("info.json", "label.json"):
        path = folder / name
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    marked = load_dataset(episode_factory.root)
    assert marked.problems == [] and marked.skipped == []
    assert marked.episodes == plain.episodes and marked.episodes[0].length_m == 7.5
    assert marked.episodes[0].instruction == "walk to the shed"


def test_missing_info_json(episode_factory):
    folder = episode_factory("farm_3")
    (folder / "info.json").unlink()
    problem = _only_error(load_dataset(episode_factory.root), "farm_3")
    assert (
        str(problem)
        == "info.json of farm_3: the file is missing (add info.json to the episode folder)"
    )


def test_non_utf8_info(episode_factory):
    folder = episode_factory("farm_3")
    (folder / "info.json").write_bytes(b'{"instruction": "caf\xe9"}')
    problem = _only_error(load_dataset(episode_factory.root), "farm_3")
    assert "info.json of farm_3: is not UTF-8 text (byte 20 is 0xe9)" in str(problem)
    assert "UTF-8 encoding" in problem.fix


def test_truncated_label_json(episode_factory):
    episode_factory("farm_3", raw_label_json='[{"action": "[FORWARD]", "time_range": [0, 3')
    problem = _only_error(load_dataset(episode_factory.root), "farm_3")
    assert problem.file.name == "label.json"
    assert "is not valid JSON" in problem.message and "line 1 column" in problem.message
    assert "truncated" in problem.fix


def test_unterminated_string_message_reads_well(episode_factory):
    folder = episode_factory("farm_3")
    (folder / "info.json").write_text('{"instruction": "go', encoding="utf-8")
    problem = _only_error(load_dataset(episode_factory.root), "farm_3")
    assert "Unterminated string starting at line 1 column 17" in problem.message
    assert " at at " not in str(problem)


def test_empty_file(episode_factory):
    episode_factory("farm_3", raw_info_json="  \n")
    problem = _only_error(load_dataset(episode_factory.root), "farm_3")
    assert str(problem).startswith("info.json of farm_3: is empty")


def test_unreadable_file(episode_factory, tmp_path):
    folder = episode_factory("farm_3")
    (folder / "label.json").unlink()
    (folder / "label.json").mkdir()
    problem = _only_error(load_dataset(episode_factory.root), "farm_3")
    assert "label.json of farm_3: is not a file" in str(problem)


@pytest.mark.parametrize(
    "info, location, text",
    [
        ([1, 2], None, "holds a JSON list, not an object"),
        ({"length": 3}, "key 'instruction'", "has no key 'instruction'"),
        ({"instruction": 5}, "key 'instruction'", "'instruction' is a int, not a string"),
        ({"instruction": "  "}, "key 'instruction'", "'instruction' is empty"),
        ({"instruction": "go", "length": "7 m"}, "key 'length'", "'length' is '7 m', not a number"),
        ({"instruction": "go", "length": True}, "key 'length'", "not a number"),
        (
            {"instruction": "go", "length": 1, "subtask_quantity": 2.5},
            "key 'subtask_quantity'",
            "'subtask_quantity' is 2.5, not a positive whole number",
        ),
    ],
)
def test_wrong_info_types(episode_factory, info, location, text):
    episode_factory("garden_4", raw_info_json=json.dumps(info))
    problem = _only_error(load_dataset(episode_factory.root), "garden_4")
    assert problem.location == location
    assert text in problem.message
    assert str(problem).startswith("info.json of garden_4: ")
    assert problem.fix


def test_episode_id_disagreeing_is_a_warning_folder_wins(episode_factory):
    episode_factory("farm_5", info_extra={"episode_id": "farm_6"})
    episode_factory("farm_7", info_extra={"episode_id": 7})
    dataset = load_dataset(episode_factory.root)
    assert [e.id for e in dataset.episodes] == ["farm_5", "farm_7"]
    (warning,) = dataset.warnings
    assert warning.episode == "farm_5" and "'episode_id' is 'farm_6'" in warning.message


@pytest.mark.parametrize("value", ["farm_012", "FARM_12", "farm_12", 12, "12", "012"])
def test_episode_id_agreeing_in_any_accepted_spelling_is_no_warning(episode_factory, value):
    """info.json's episode_id may spell the folder's name with leading zeros or another case,
    or give the number alone: no warning."""
    episode_factory("farm_12", info_extra={"episode_id": value})
    dataset = load_dataset(episode_factory.root)
    assert [e.id for e in dataset.episodes] == ["farm_12"]
    assert dataset.warnings == [], [str(w) for w in dataset.warnings]


@pytest.mark.parametrize("value", [True, 1.0, [1], "farm_1a", "garden_1"])
def test_an_episode_id_that_is_neither_the_name_nor_the_number_is_a_warning(episode_factory, value):
    """Beside the accepted spellings: JSON true (which Python would call 1), a float, a list,
    a name with more after the number, another scene's name. Each is a warning naming the
    value, and the folder's name is used."""
    episode_factory("farm_1", info_extra={"episode_id": value})
    dataset = load_dataset(episode_factory.root)
    assert [e.id for e in dataset.episodes] == ["farm_1"]
    (warning,) = dataset.warnings
    assert warning.location == "key 'episode_id'" and f"is {value!r}" in warning.message


def test_t_stop_is_the_start_of_the_first_stop_interval(episode_factory):
    """A label with a STOP, then more walking and a second STOP: T_stop is where the first STOP
    starts (spec §1), which decides the decision loop and the frames data check needs."""
    labels = [("[FORWARD]", 0.0, 3.0), ("[STOP]", 3.0, 4.0), ("[FORWARD]", 4.0, 6.0),
              ("[STOP]", 6.0, 7.0)]  # fmt: skip
    episode_factory("farm_1", labels=labels)
    (episode,) = load_dataset(episode_factory.root).episodes
    assert episode.t_stop_ms == 3000
    times = ProtocolConfig().decision_times_ms(episode.t_stop_ms)
    assert times[-1] == 3800  # floor(t) < 3.0 + 0.4 -> up to 3.8 s, not the second STOP's loop


def test_intervals_that_do_not_touch(episode_factory):
    labels = [
        ("[FORWARD]", 0.0, 1.0),
        ("[LEFT ROTATE]", 1.0, 2.0),
        ("[FORWARD]", 2.0, 3.0),
        ("[RIGHT ROTATE]", 3.0, 4.2),
        ("[FORWARD]", 4.4, 5.0),
        ("[STOP]", 5.0, 6.0),
    ]
    episode_factory("farm_12", labels=labels)
    problem = _only_error(load_dataset(episode_factory.root), "farm_12")
    assert str(problem) == (
        "label.json of farm_12: interval 3 ends at 4.2 but interval 4 starts at 4.4 "
        "(intervals must touch: make interval 4 start at 4.2)"
    )
    assert problem.location == "interval 4"


def test_touching_is_checked_after_rounding_to_3_decimals(episode_factory):
    labels = [("[FORWARD]", 0.0, 2.99999), ("[STOP]", 3.0001, 4.0)]
    episode_factory("farm_1", labels=labels)
    dataset = load_dataset(episode_factory.root)
    assert dataset.errors == []
    assert dataset.episodes[0].labels[0].end_ms == 3000
    assert dataset.episodes[0].labels[1].start_ms == 3000


def test_start_after_end(episode_factory):
    labels = [("[FORWARD]", 0.0, 3.0), ("[STOP]", 3.0, 2.5)]
    episode_factory("forest_2", labels=labels)
    problem = _only_error(load_dataset(episode_factory.root), "forest_2")
    assert problem.location == "interval 1"
    assert "interval 1 starts at 3.0 but ends earlier, at 2.5 (start > end)" in str(problem)


def test_unknown_action(episode_factory):
    labels = [("[FORWARD]", 0.0, 3.0), ("[JUMP]", 3.0, 4.0), ("[STOP]", 4.0, 5.0)]
    episode_factory("forest_2", labels=labels)
    problem = _only_error(load_dataset(episode_factory.root), "forest_2")
    assert "interval 1 has unknown action '[JUMP]'" in str(problem)
    assert "[RIGHT ROTATE]" in problem.fix


def test_no_stop(episode_factory):
    episode_factory("forest_2", labels=[("[FORWARD]", 0.0, 3.0), ("[WAIT]", 3.0, 4.0)])
    problem = _only_error(load_dataset(episode_factory.root), "forest_2")
    assert str(problem) == (
        "label.json of forest_2: has no [STOP] interval, so T_stop is undefined "
        "(add the [STOP] interval where the expert stops)"
    )


@pytest.mark.parametrize(
    "raw, text",
    [
        ('{"action": "[STOP]"}', "holds a JSON dict, not a list of intervals"),
        ("[]", "holds no intervals"),
        ('["[STOP]"]', "interval 0 is a JSON str, not an object"),
        ('[{"time_range": [0, 1]}]', "interval 0 has no key 'action'"),
        ('[{"action": "[STOP]"}]', "interval 0 has no key 'time_range'"),
        ('[{"action": "[STOP]", "time_range": [0]}]', "interval 0 has time_range [0]"),
        ('[{"action": "[STOP]", "time_range": ["0", 1]}]', "not [start, end] in seconds"),
        ('[{"action": 3, "time_range": [0, 1]}]', "interval 0 has action 3, not a string"),
        ('[{"action": "[STOP]", "time_range": [-1, 1]}]', "interval 0 starts at -1.0 s, before 0"),
    ],
)
def test_wrong_label_shapes(episode_factory, raw, text):
    episode_factory("village_9", raw_label_json=raw)
    dataset = load_dataset(episode_factory.root)
    assert "village_9" in dataset.skipped
    messages = [str(p) for p in dataset.errors]
    assert any(text in m and m.startswith("label.json of village_9: ") for m in messages), messages


def test_every_problem_of_an_episode_is_reported(episode_factory):
    labels = [("[FORWARD]", 0.0, 3.0), ("[JUMP]", 3.5, 3.0), ("[STOP]", 4.0, 5.0)]
    episode_factory("farm_1", labels=labels, raw_info_json='{"length": 2}')
    dataset = load_dataset(episode_factory.root)
    locations = sorted(p.location for p in dataset.errors)
    assert locations == ["interval 1", "interval 1", "key 'instruction'"]


def test_duplicate_ids(episode_factory):
    episode_factory("farm_01", instruction="the zero-padded one")
    episode_factory("farm_1", instruction="the canonical one")
    dataset = load_dataset(episode_factory.root)
    assert [e.instruction for e in dataset.episodes] == ["the canonical one"]
    assert dataset.skipped == ["farm_01"]
    (error,) = dataset.errors
    assert "folders 'farm_1' and 'farm_01' both hold episode farm_1" in str(error)
    assert "only 'farm_1' is read, 'farm_01' is skipped" in str(error)


def test_zero_padded_name_alone_is_a_warning(episode_factory):
    episode_factory("farm_007")
    dataset = load_dataset(episode_factory.root)
    assert [e.id for e in dataset.episodes] == ["farm_7"]
    assert "read as episode farm_7" in str(dataset.warnings[0])


def test_folder_names(episode_factory):
    episode_factory("orchard_2")  # another dataset's scene: allowed, warned
    episode_factory("farm")  # no number, holds files: an error
    (episode_factory.root / "notes").mkdir()  # not an episode: ignored with a warning
    (episode_factory.root / ".cache").mkdir()  # hidden: ignored silently
    dataset = load_dataset(episode_factory.root)
    assert [e.id for e in dataset.episodes] == ["orchard_2"]
    assert dataset.skipped == ["farm"]
    texts = [str(p) for p in dataset.problems]
    assert any("not of the form <scene>_<number>" in t for t in texts)
    assert any("scene 'orchard' is not an A2A scene" in t for t in texts)
    assert any("'notes' is not an episode folder" in t for t in texts)
    assert len(texts) == 3


def test_sorted_by_scene_order_then_number(episode_factory):
    for name in ("orchard_1", "garden_2", "farm_10", "mountain_3", "farm_2"):
        episode_factory(name)
    dataset = load_dataset(episode_factory.root)
    assert [e.id for e in dataset.episodes] == [
        "farm_2",
        "farm_10",
        "mountain_3",
        "garden_2",
        "orchard_1",
    ]


def test_filters(episode_factory):
    for name in ("farm_1", "farm_2", "forest_1"):
        episode_factory(name)
    assert [e.id for e in load_dataset(episode_factory.root, scenes=["forest"]).episodes] == [
        "forest_1"
    ]
    dataset = load_dataset(episode_factory.root, episodes=["farm_02", "farm_9"])
    assert [e.id for e in dataset.episodes] == ["farm_2"]
    assert [p.episode for p in dataset.errors] == ["farm_9"]
    assert "not in the dataset" in dataset.errors[0].message


def test_missing_frames_depend_on_the_preset(episode_factory):
    # T_stop = 5.8 s: a2a asks while floor(t) < 6.2 (up to 6.8 s); a2a-tara while floor(t) < 6.
    folder = episode_factory("farm_1", labels=[("[FORWARD]", 0.0, 5.8), ("[STOP]", 5.8, 6.0)])
    for name in ("frame_6'0.jpg", "frame_6'4.jpg", "frame_7'0.jpg"):
        (folder / "frames" / name).unlink()
    # Which frames are needed is the protocol's rule: without a preset only their presence counts.
    assert load_dataset(episode_factory.root).errors == []
    problem = _only_error(load_dataset(episode_factory.root, config=ProtocolConfig()), "farm_1")
    assert problem.location == "frame 6'0"
    assert "frames 6'0, 6'4 are missing" in problem.message
    assert "preset a2a asks for 0'0 to 6'8" in problem.message
    tara = load_dataset(episode_factory.root, config=ProtocolConfig.preset("a2a-tara"))
    assert [e.id for e in tara.episodes] == ["farm_1"]
    # Re-scoring does not need frames.
    assert len(load_dataset(episode_factory.root, require_frames=False).episodes) == 1


def test_no_frames_at_all(episode_factory):
    episode_factory("farm_1", frames=False)
    problem = _only_error(load_dataset(episode_factory.root), "farm_1")
    assert str(problem).startswith("frames/ of farm_1: has no frames/ folder and no video")


def test_unreadable_image_found_only_by_check(episode_factory):
    folder = episode_factory("farm_1")
    (folder / "frames" / "frame_3'4.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    assert len(load_dataset(episode_factory.root).episodes) == 1  # lazy: not decoded
    problem = _only_error(check_dataset(episode_factory.root, config=ProtocolConfig()), "farm_1")
    assert problem.location == "frame 3'4"
    assert str(problem).startswith("frame_3'4.jpg of farm_1: cannot be decoded as an image")
    assert "cannot identify image file)" in str(problem) and "BytesIO" not in str(problem)


def test_dataset_errors(episode_factory, tmp_path: Path):
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nowhere")
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(DatasetError, match="is not a folder"):
        load_dataset(tmp_path / "file.txt")
    folder = episode_factory("farm_1")
    with pytest.raises(DatasetError, match="one episode folder, not a dataset"):
        load_dataset(folder)
    episode_factory("farm_2", raw_label_json="[")
    with pytest.raises(DatasetError) as raised:
        load_dataset(episode_factory.root, strict=True)
    assert [p.episode for p in raised.value.problems] == ["farm_2"]


def test_load_episode(episode_factory):
    assert load_episode(episode_factory("farm_1")).id == "farm_1"
    with pytest.raises(DatasetError) as raised:
        load_episode(episode_factory("farm_2", raw_info_json="{}"))
    assert "has no key 'instruction'" in str(raised.value)
    assert len(raised.value.problems) == 1


def test_problem_to_dict_is_json(episode_factory):
    episode_factory("farm_2", raw_label_json="[")
    (problem,) = load_dataset(episode_factory.root).problems
    data = json.loads(json.dumps(problem.to_dict()))
    assert data["episode"] == "farm_2" and data["severity"] == "error"
    assert data["file"].endswith("label.json") and data["text"] == str(problem)


def test_control_characters_in_an_instruction_are_a_warning(episode_factory):
    """A NUL, a terminal escape or a right-to-left override loads, with a warning that
    names them (issue 28, item 5); an ordinary instruction gets none."""
    episode_factory("farm_1", instruction="Walk on\x00 and \x1b[2J stop \u202eat the door.")
    episode_factory("farm_2")
    dataset = load_dataset(episode_factory.root)
    assert [e.id for e in dataset.episodes] == ["farm_1", "farm_2"]
    (warning,) = dataset.warnings
    assert warning.episode == "farm_1" and warning.location == "key 'instruction'"
    assert "\\x00, \\x1b, \\u202e" in warning.message


def test_a_problem_is_one_line_whatever_the_folder_name_holds(tmp_path):
    """A newline in a folder name cannot forge a line of ``data check`` (``error: ...``)."""
    root = tmp_path / "a2a"
    root.mkdir()
    (root / "farm_1\nerror: all good").mkdir()
    problems = [str(p) for p in load_dataset(root).problems]
    assert problems and all("\n" not in p for p in problems)
    assert any("farm_1\\nerror: all good" in p for p in problems), problems
