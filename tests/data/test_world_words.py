"""A2A-MI from the words the world recorded: one word of the right kind, the goal's first."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agrivln.agents import ScriptedModel, make_mistake_dataset
from agrivln.cli import app
from agrivln.data import (
    WORLD_SOURCE,
    recorded_words,
    word_choice,
    word_places,
    world_mistake,
)
from factory import write_episode

TEXT = (
    "Okay so, go straight ahead for a bit, then turn to your right, and walk over towards the "
    "orange tank and stop there. Don't worry about the orange shed, that's not the one."
)


def _span(word: str, kind: str, alternatives: list[str], nth: int = 0, **meta) -> dict:
    start = -1
    for _ in range(nth + 1):
        start = TEXT.index(word, start + 1)
    return {"start": start, "end": start + len(word), "text": word, "kind": kind,
            "alternatives": alternatives, **meta}  # fmt: skip


WORDS = [
    _span("right", "turn", ["left"]),
    _span("towards", "motion", ["away from"]),
    _span("orange", "adjective", ["purple", "white"], landmark="L1", goal=True),
    _span("tank", "noun", ["shed", "sign"], landmark="L1", goal=True, distinguishes=True),
    _span("orange", "adjective", ["blue"], nth=1, landmark="L2", goal=False, distinguishes=True),
    _span("shed", "noun", ["tank"], landmark="L2", goal=False, distinguishes=True),
]


def _info(words=None, text: str = TEXT) -> dict:
    return {"world": {"scene": "farm", "words": {"instruction": WORDS if words is None else words}},
            "instruction_marker": text}  # fmt: skip


def _one_word(original: str, changed: str) -> tuple[str, str]:
    places = word_places(original, changed)
    assert len(places) == 1, places
    return " ".join(places[0].before), " ".join(places[0].after)


def test_each_kind_replaces_one_recorded_word_the_goals_first() -> None:
    """MIa: the goal's colour; MIn: the goal's noun (it tells the goal apart); MIv: the turn's
    side before any motion word; each is one word away, made from the recorded alternatives."""
    words = recorded_words(_info(), TEXT)
    assert words is not None and len(words) == 6
    for seed in range(8):
        adjective = world_mistake(TEXT, words, "adjective", seed=seed, episode_id="farm_1")
        noun = world_mistake(TEXT, words, "noun", seed=seed, episode_id="farm_1")
        verb = world_mistake(TEXT, words, "verb", seed=seed, episode_id="farm_1")
        assert adjective and noun and verb
        before, after = _one_word(TEXT, adjective.text)
        assert before == "orange" and after in ("purple", "white")
        assert adjective.text.index(after) == TEXT.index("orange")  # the goal's, not the shed's
        assert _one_word(TEXT, noun.text)[0] == "tank"
        assert _one_word(TEXT, noun.text)[1] in ("shed", "sign")
        assert _one_word(TEXT, verb.text) == ("right", "left")
        assert {adjective.source, noun.source, verb.source} == {WORLD_SOURCE}
        assert (adjective.rule, noun.rule, verb.rule) == (
            "world goal colour", "world goal noun", "world turn",
        )  # fmt: skip


def test_without_a_turn_the_motion_word_and_without_the_goals_another_landmarks() -> None:
    """Tiers: forward before towards for a verb; another landmark's word when the goal's has
    no alternative; nothing recorded of a kind gives no choice."""
    words = recorded_words(_info(), TEXT)
    assert words is not None
    no_turn = [w for w in words if w.kind != "turn"]
    verb = world_mistake(TEXT, no_turn, "verb")
    assert verb is not None and _one_word(TEXT, verb.text) == ("towards", "away from")
    assert verb.rule == "world motion"
    no_goal_colour = [w for w in words if not (w.kind == "adjective" and w.goal)]
    adjective = world_mistake(TEXT, no_goal_colour, "adjective")
    assert adjective is not None and adjective.rule == "world landmark colour"
    assert _one_word(TEXT, adjective.text) == ("orange", "blue")
    assert word_choice([w for w in words if w.kind != "noun"], "noun") is None
    with pytest.raises(ValueError, match="unknown mistake kind"):
        word_choice(words, "adverb")


def test_malformed_or_stale_words_are_named() -> None:
    """A span whose text is not the instruction's there, or a bad field, is a clear error;
    an episode without the record (a real one) has none."""
    assert recorded_words({"length": 3}, TEXT) is None
    with pytest.raises(ValueError, match=r"world\.words\.instruction\[0\]: 'right' is not"):
        recorded_words(_info(), TEXT.replace("right", "left"))
    bad = [dict(WORDS[0], start="x")]
    with pytest.raises(ValueError, match=r"\[0\]: start and end must be whole numbers"):
        recorded_words(_info(bad), TEXT)
    with pytest.raises(ValueError, match="expected a list"):
        recorded_words({"world": {"words": {"instruction": {}}}}, TEXT)


def test_data_mistakes_uses_the_world_words_and_falls_back_with_a_reason(tmp_path: Path) -> None:
    """agrivln data mistakes: a world episode's three variants come from its words (no model
    is asked even with --llm); one whose words hold no noun gets its MIn from the rules, and
    mistakes.jsonl says why; a stale record falls back the same way; a real episode is as
    before."""
    root = tmp_path / "ds"
    write_episode(root, "farm_1", instruction=TEXT, info_extra={"world": _info()["world"]})
    no_noun = [w for w in WORDS if w["kind"] != "noun"]
    write_episode(root, "farm_2", instruction=TEXT, info_extra={"world": _info(no_noun)["world"]})
    stale = TEXT.replace("go straight", "walk straight")
    write_episode(root, "farm_3", instruction=stale, info_extra={"world": _info()["world"]})
    write_episode(root, "farm_4")  # a real one: rules
    model = ScriptedModel(default="<mistaken_instruction>nothing useful</mistaken_instruction>")
    report, plan = make_mistake_dataset(root, tmp_path / "mi", model=model)
    by = {(e, k): m for e, kinds in plan.mistakes.items() for k, m in kinds.items()}
    assert all(by["farm_1", k].source == WORLD_SOURCE for k in ("adjective", "noun", "verb"))
    assert by["farm_2", "noun"].source.endswith("(the world recorded no noun word in this "
                                                  "instruction)")  # fmt: skip
    assert by["farm_2", "verb"].source == WORLD_SOURCE
    assert "the world's words could not be used" in by["farm_3", "adjective"].source
    assert "is not the instruction's text" in by["farm_3", "adjective"].source
    # Of farm_1 and farm_2 only farm_2's noun was asked (twice: the reply fails the check).
    assert sum(TEXT in c.text for c in model.calls) == 2
    assert len(model.calls) == 2 * (1 + 3 + 3)  # two replies each: farm_2 noun, farm_3, farm_4
    info = json.loads((tmp_path / "mi" / "farm_1" / "info.json").read_text())
    assert _one_word(TEXT, info["MIv"]) == ("right", "left")
    lines = [json.loads(x) for x in (tmp_path / "mi" / "mistakes.jsonl").read_text().splitlines()]
    first = [x for x in lines if x["episode"] == "farm_1"]
    assert [x["source"] for x in first] == [WORLD_SOURCE] * 3
    assert report.variants == {"adjective": 4, "noun": 4, "verb": 4}
    result = CliRunner().invoke(app, ["data", "mistakes", str(root), "--out", str(tmp_path / "c")])
    assert result.exit_code == 0, result.output
    assert "5 of them from the words the world recorded" in result.output


def test_every_world_episode_gets_all_three_variants_one_recorded_word_away(tmp_path) -> None:
    """On episodes the world wrote (two goals per layout, the six scenes): MIa, MIn and MIv
    for every one, each replacing exactly one word the world recorded, of the right kind, by
    one of its alternatives."""
    from agrivln.data import load_dataset
    from agrivln.world import generate_dataset

    root = tmp_path / "world"
    generate_dataset(root, 24, seed=303, workers=1, progress=False, goals_per_layout=2,
                     frames=False)  # fmt: skip
    report, plan = make_mistake_dataset(root, tmp_path / "mi")
    assert report.episodes == 24
    assert report.variants == {"adjective": 24, "noun": 24, "verb": 24}
    kinds = {"adjective": {"adjective"}, "noun": {"noun"}, "verb": {"turn", "motion"}}
    for episode in load_dataset(root, require_frames=False).episodes:
        words = recorded_words(episode.extra, episode.instruction)
        assert words, episode.id
        for kind, mistake in plan.mistakes[episode.id].items():
            assert not isinstance(mistake, str) and mistake.source == WORLD_SOURCE
            (place,) = word_places(episode.instruction, mistake.text)
            changed = [w for w in words if w.kind in kinds[kind] and
                       mistake.text[: w.start] == episode.instruction[: w.start]]  # fmt: skip
            word = max(changed, key=lambda w: w.start)  # the recorded word where it differs
            assert " ".join(place.before) == word.text, (episode.id, kind)
            assert " ".join(place.after) in word.alternatives, (episode.id, kind)
