"""A2A-MI: one inserted mistake per kind, by rules and by a model, in a linked dataset copy."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from agrivln.cli import app
from agrivln.data import (
    MISTAKE_KEYS,
    check_mistake,
    load_dataset,
    rule_mistake,
    word_places,
)
from agrivln.data._mistakes import COLOURS, LANDMARK_NOUNS
from factory import write_dataset, write_episode, write_video

INSTRUCTION = "Walk along the crop row, then turn left at the shed and stop by the red door."


def _one_place(original: str, changed: str) -> tuple[str, str]:
    places = word_places(original, changed)
    assert len(places) == 1, places
    return " ".join(places[0].before).lower(), " ".join(places[0].after).lower()


def test_each_kind_changes_one_place_of_its_kind() -> None:
    """Adjective: a colour becomes another; noun: a landmark another; verb: left <-> right."""
    adjective = rule_mistake(INSTRUCTION, "adjective", seed=1, episode_id="farm_1")
    noun = rule_mistake(INSTRUCTION, "noun", seed=1, episode_id="farm_1")
    verb = rule_mistake(INSTRUCTION, "verb", seed=1, episode_id="farm_1")
    assert adjective and noun and verb
    before, after = _one_place(INSTRUCTION, adjective.text)
    assert before == "red" and after in COLOURS and after != "red"
    before, after = _one_place(INSTRUCTION, noun.text)
    assert before in ("shed", "door", "row") or before in LANDMARK_NOUNS
    assert after in LANDMARK_NOUNS and after not in ("shed", "door")
    assert _one_place(INSTRUCTION, verb.text) == ("left", "right")
    assert verb.text == INSTRUCTION.replace("turn left", "turn right")
    assert (adjective.key, noun.key, verb.key) == ("MIa", "MIn", "MIv")
    assert adjective.before == "red" and adjective.rule == "colour"


def test_the_rules_fall_back_and_leave_non_directions_alone() -> None:
    """Without a colour a size word flips, then a colour is inserted; 'right there' is not a
    direction; without a turn, forward becomes backward; with nothing to change, no variant."""
    size = rule_mistake("Walk to the big tree.", "adjective")
    assert size and size.text == "Walk to the small tree." and size.rule == "size"
    inserted = rule_mistake("Go to the well and stop.", "adjective")
    assert inserted and inserted.rule == "colour inserted"
    assert re.fullmatch(r"Go to the (\w+) well and stop\.", inserted.text)
    assert inserted.before == "" and inserted.after in COLOURS
    text = "Walk forward to the gate, it's right there, and stop right in front of it."
    verb = rule_mistake(text, "verb")
    assert verb and verb.text == text.replace("forward", "backward") and verb.rule == "forward"
    turn = rule_mistake("Go on and Turn Right at the tank, it's right there.", "verb")
    assert turn and turn.text == "Go on and Turn Left at the tank, it's right there."
    towards = rule_mistake("Okay, walk over towards the blue sign and stop.", "verb")
    assert towards and towards.text == "Okay, walk over away from the blue sign and stop."
    assert towards.rule == "towards"
    assert rule_mistake("Well, just stop here.", "noun") is None
    assert rule_mistake("Stop now.", "verb") is None
    with pytest.raises(ValueError, match="unknown mistake kind"):
        rule_mistake(INSTRUCTION, "adverb")


def test_choices_are_seeded_per_episode() -> None:
    """The same seed and episode give the same mistake; other seeds may differ."""
    text = "Go past the blue barrel and the red cart, then turn left at the yellow flag."
    first = [rule_mistake(text, "adjective", seed=s, episode_id="farm_1").text for s in range(8)]
    again = [rule_mistake(text, "adjective", seed=s, episode_id="farm_1").text for s in range(8)]
    assert first == again and len(set(first)) > 1


_WORDS = st.sampled_from(
    [
        "go",
        "walk",
        "to",
        "the",
        "turn",
        "left",
        "right",
        "and",
        "then",
        "stop",
        "at",
        "a",
        "big",
        "forward",
        "there",
        ",",
        ".",
    ]
    + list(COLOURS[:4])
    + list(LANDMARK_NOUNS[:8])
)


@settings(max_examples=150, deadline=None)
@given(st.lists(_WORDS, min_size=1, max_size=25), st.integers(0, 50))
def test_every_rule_mistake_differs_in_exactly_one_place(words: list[str], seed: int) -> None:
    """Whatever the instruction, a variant passes check_mistake (one place, a few words)."""
    text = " ".join(words)
    for kind in MISTAKE_KEYS:
        mistake = rule_mistake(text, kind, seed=seed, episode_id="e")
        if mistake is not None:
            assert check_mistake(text, mistake.text) is None
            assert len(word_places(text, mistake.text)) == 1


def test_check_mistake_names_what_is_wrong() -> None:
    """Two places, none, a long span, a case change and an empty text are each refused."""
    assert "2 places" in check_mistake("turn left at the red shed", "turn right at the blue shed")
    assert "same" in check_mistake("a b", "a  b")
    assert "spans" in check_mistake("go to the shed", "go to the very big old red barn")
    assert "letter case" in check_mistake("go to the shed", "go to the Shed")
    assert "empty" in check_mistake("go", " ")


def _dataset(tmp_path: Path) -> Path:
    root = write_dataset(
        tmp_path / "a2a",
        {
            "farm_1": {},
            "greenhouse_2": {
                "instruction": "Go ahead to the blue barrel, then turn right and stop at the gate.",
                "info_extra": {"subtask_quantity": 2, "MIa": "stale value"},
            },
            "forest_3": {"instruction": "Stop now."},
        },
    )
    video_only = write_episode(root, "garden_4", frames=False)
    write_video(video_only, n_frames=120)
    (root / "README.txt").write_text("about this dataset", encoding="utf-8")
    return root


def test_data_mistakes_writes_a_linked_copy_that_data_check_accepts(tmp_path: Path) -> None:
    """Offline (rules): info.json gains MIa/MIn/MIv, frames and videos are hard links,
    mistakes.jsonl explains each change, and `agrivln data check` passes on the copy."""
    src, out = _dataset(tmp_path), tmp_path / "a2a_mi"
    runner = CliRunner()
    result = runner.invoke(app, ["data", "mistakes", str(src), "--out", str(out), "--seed", "3"])
    assert result.exit_code == 0, result.output
    assert "4 episode(s)" in result.output and "forest_3" in result.output
    check = runner.invoke(app, ["data", "check", str(out)])
    assert check.exit_code == 0, check.output
    dataset = load_dataset(out)
    assert len(dataset.episodes) == 4
    info = json.loads((out / "greenhouse_2" / "info.json").read_text())
    original = info["instruction"]
    assert list(info)[:4] == ["episode_id", "instruction", "length", "subtask_quantity"]
    assert info["MIa"] != "stale value"
    for kind, key in MISTAKE_KEYS.items():
        assert check_mistake(original, info[key]) is None, kind
    assert _one_place(original, info["MIv"]) == ("right", "left")
    assert _one_place(original, info["MIa"])[0] == "blue"
    assert "MIa" not in json.loads((out / "forest_3" / "info.json").read_text())
    frame = next((src / "farm_1" / "frames").iterdir())
    copy = out / "farm_1" / "frames" / frame.name
    assert os.path.samefile(frame, copy) and not copy.is_symlink()
    assert os.path.samefile(src / "garden_4" / "video.mp4", out / "garden_4" / "video.mp4")
    assert os.path.samefile(src / "farm_1" / "label.json", out / "farm_1" / "label.json")
    assert (out / "README.txt").read_text() == "about this dataset"
    assert json.loads((src / "greenhouse_2" / "info.json").read_text())["MIa"] == "stale value"
    lines = [json.loads(x) for x in (out / "mistakes.jsonl").read_text().splitlines()]
    assert len(lines) == 12
    by = {(x["episode"], x["key"]): x for x in lines}
    assert by[("greenhouse_2", "MIv")]["before"] == "right"
    assert by[("greenhouse_2", "MIv")]["source"] == "rules"
    assert "problem" in by[("forest_3", "MIa")]
    # The episodes carry the variants for eval --instruction.
    episode = dataset.get("greenhouse_2")
    assert episode.extra["MIn"] == info["MIn"]


def test_data_mistakes_refuses_bad_arguments(tmp_path: Path) -> None:
    """An unknown kind, an existing non-empty --out and a missing dataset exit 2 with why."""
    src = _dataset(tmp_path)
    runner = CliRunner()
    bad_kind = runner.invoke(
        app, ["data", "mistakes", str(src), "--out", str(tmp_path / "o"), "--kinds", "adj"]
    )
    assert bad_kind.exit_code == 2 and "adjective, noun, verb" in bad_kind.output
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    exists = runner.invoke(app, ["data", "mistakes", str(src), "--out", str(tmp_path / "full")])
    assert exists.exit_code == 2 and "not empty" in exists.output
    missing = runner.invoke(app, ["data", "mistakes", str(tmp_path / "no"), "--out", "o2"])
    assert missing.exit_code == 2


def test_only_the_named_kinds_are_written(tmp_path: Path) -> None:
    """--kinds verb writes MIv only."""
    src, out = _dataset(tmp_path), tmp_path / "mi"
    result = CliRunner().invoke(
        app, ["data", "mistakes", str(src), "--out", str(out), "--kinds", "verb"]
    )
    assert result.exit_code == 0, result.output
    info = json.loads((out / "farm_1" / "info.json").read_text())
    assert "MIv" in info and "MIn" not in info


def test_data_mistakes_with_a_model_through_the_http_server(
    tmp_path: Path, chat_server, monkeypatch
) -> None:
    """--llm: a two-place answer is asked again and the second answer used; a model that never
    gives a one-place change leaves the rules to make the variant, recorded as such."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    src = write_dataset(tmp_path / "a2a", {"farm_1": {}})
    seen: dict[str, int] = {}

    def responder(request) -> str:
        text = request.text
        kind = re.search(r"Kind of mistake: (\w+)", text).group(1)
        seen[kind] = seen.get(kind, 0) + 1
        if kind == "adjective":
            if "could not be used" not in text:
                return "<mistaken_instruction>" + INSTRUCTION.replace("left", "right").replace(
                    "red", "blue"
                )
            return (
                "<thought>the door</thought><mistaken_instruction>"
                + INSTRUCTION.replace("red", "green")
                + "</mistaken_instruction>"
            )
        if kind == "noun":
            return "<mistaken_instruction>" + INSTRUCTION.replace("shed", "tractor")
        return "I cannot do that."

    chat_server.responder = responder
    out = tmp_path / "mi"
    result = CliRunner().invoke(
        app,
        [
            "data",
            "mistakes",
            str(src),
            "--out",
            str(out),
            "--llm",
            "openai:test-model",
            "--base-url",
            chat_server.url,
        ],
    )
    assert result.exit_code == 0, result.output
    info = json.loads((out / "farm_1" / "info.json").read_text())
    assert info["MIa"] == INSTRUCTION.replace("red", "green")
    assert info["MIn"] == INSTRUCTION.replace("shed", "tractor")
    assert info["MIv"] == INSTRUCTION.replace("turn left", "turn right")  # by the rules
    assert seen == {"adjective": 2, "noun": 1, "verb": 2}
    lines = {
        x["key"]: x for x in map(json.loads, (out / "mistakes.jsonl").read_text().splitlines())
    }
    assert lines["MIa"]["source"] == "openai:test-model" and lines["MIa"]["rule"] == "llm"
    assert "2 places" in lines["MIa"]["attempts"][0]["problem"]
    assert lines["MIa"]["attempts"][1]["problem"] is None
    assert lines["MIv"]["source"].startswith("rules") and lines["MIv"]["rule"] == "turn"
    assert len(lines["MIv"]["attempts"]) == 2
    assert "1 variant(s) made by the rules" in result.output
    assert CliRunner().invoke(app, ["data", "check", str(out)]).exit_code == 0
