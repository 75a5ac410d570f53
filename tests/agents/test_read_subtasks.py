"""The decomposition readers, case by case."""

from __future__ import annotations

import pytest

from agrivln.agents import Subtask, read_plain_list
from agrivln.agents._read_subtasks import read_subtask_list, wording_warnings

GOOD = (
    '[{"step": 1, "subtask": "Walk along the crop row", "start_condition": "always", '
    '"end_condition": "The shed is reached"}, '
    '{"step": 2, "subtask": "Turn left at the shed and stop by the red door", '
    '"start_condition": "The shed is reached", "end_condition": "The robot is at the red door"}]'
)
SQUOTE = GOOD.replace('"', "'")
TRAILING = GOOD[:-1] + ",]"

# (reply, number of subtasks read, or None when the reply must be unusable)
CASES = [
    (f"<thought>Two parts.</thought>\n<subtask_list>{GOOD}</subtask_list>", 2),
    (f"<thought>Two parts.</thought><subtask_list>\n{GOOD}\n", 2),  # missing closing tag
    (f"<subtask_list>```json\n{GOOD}\n```</subtask_list>", 2),  # fence inside the tag
    (f"Here is the list:\n```json\n{GOOD}\n```\nLet me know!", 2),  # fence, no tag
    (f"<subtask_list>{TRAILING}</subtask_list>", 2),  # trailing comma
    (f"<subtask_list>{SQUOTE}</subtask_list>", 2),  # single quotes
    (f"Sure. {GOOD} That is all.", 2),  # prose around, no tag
    (f'<subtask_list>{{"subtask_list": {GOOD}}}</subtask_list>', 2),  # wrapped in an object
    (
        '<subtask_list>[{"Step": "1", "Description": "Go", "Start Condition": "always", '
        '"End": "at the tree"}, {"no": 2, "task": "Stop", "start": "at the tree", '
        '"endCondition": "stopped"}]</subtask_list>',
        2,
    ),  # keys with other spellings
    ('<subtask_list>["Walk to the tree", "Stop there"]</subtask_list>', 2),  # plain strings
    (
        '<subtask_list>[\n  // first\n  {"step": 1, "subtask": "Go", "start_condition": "always", '
        '"end_condition": "x"}\n]</subtask_list>',
        1,
    ),  # comments
    (
        '<subtask_list>[{"step": 1, "subtask": "Go", "done": true, "start_condition": null}]'
        "</subtask_list>",
        1,
    ),  # JSON literals and an unknown key
    (
        "<think>Let me plan [carefully].</think><thought>ok</thought><subtask_list>"
        + GOOD
        + "</subtask_list>",
        2,
    ),
    (
        "<thought>I will write [ ... ] below.</thought>\n<subtask_list>" + GOOD + "</subtask_list>",
        2,
    ),
    (
        '<subtask_list>[{"step": 1, "subtask": "Go"} {"step": 2, "subtask": "Stop"}]</subtask_list>',
        2,
    ),
    # Unusable.
    ("", None),
    ("<html><body><h1>502 Bad Gateway</h1></body></html>", None),
    ('<subtask_list>[{"step": 1, "subtask": "Walk along', None),  # truncated
    ("<subtask_list></subtask_list>", None),
    ("<subtask_list>[]</subtask_list>", None),
    ('<subtask_list>[{"step": 1}]</subtask_list>', None),  # no description
    ('<subtask_list>{"answer": 42}</subtask_list>', None),
    ("I cannot help with that.", None),
    ("<subtask_list>[[[[</subtask_list>", None),
    ('<subtask_list>[{"step": 1, "subtask": , }}]]</subtask_list>', None),
    # Reasoning models: drafts inside <think> are not the answer.
    (f"<think>First draft: {GOOD}</think>\n<subtask_list>{GOOD}</subtask_list>", 2),
    (f"<think>A draft: {GOOD} but maybe three parts", None),  # cut inside the reasoning
    (f"draft {GOOD[:30]}</think>\n<subtask_list>{GOOD}</subtask_list>", 2),  # no <think>
]


@pytest.mark.parametrize(("reply", "count"), CASES)
def test_read_subtask_list_table(reply: str, count: int | None) -> None:
    read = read_subtask_list(reply)
    if count is None:
        assert read.problem is not None
        assert read.subtasks == ()
    else:
        assert read.problem is None, read.problem
        assert len(read.subtasks) == count
        assert [s.step for s in read.subtasks] == list(range(1, count + 1))
        assert all(s.description for s in read.subtasks)


def test_fields_and_thought_are_read_as_given() -> None:
    read = read_subtask_list(f"<thought> Two parts. </thought><subtask_list>{GOOD}</subtask_list>")
    assert read.thought == "Two parts."
    assert read.subtasks[0] == Subtask(
        1, "Walk along the crop row", "always", "The shed is reached"
    )
    assert read.warnings == ()


def test_other_key_spellings_are_mapped_and_warned() -> None:
    read = read_subtask_list(CASES[8][0])
    assert read.subtasks[0] == Subtask(1, "Go", "always", "at the tree")
    assert read.subtasks[1] == Subtask(2, "Stop", "at the tree", "stopped")
    assert any("'Description' read as 'subtask'" in w for w in read.warnings)


def test_format_problems_are_warnings() -> None:
    read = read_subtask_list(f"<subtask_list>{GOOD}")
    assert any("closing" in w for w in read.warnings)
    read = read_subtask_list(f"Sure. {GOOD}")
    assert any("no <subtask_list> tag" in w for w in read.warnings)


def test_steps_are_renumbered_with_a_warning() -> None:
    read = read_subtask_list(
        '<subtask_list>[{"step": 3, "subtask": "A"}, {"step": 3, "subtask": "B"}]</subtask_list>'
    )
    assert [s.step for s in read.subtasks] == [1, 2]
    assert any("renumbered" in w for w in read.warnings)


def test_subtasks_after_a_skipped_item_are_numbered_on_without_a_gap() -> None:
    """A malformed item (not an object, no description, an empty string) is skipped, and the
    subtasks after it are numbered on from the last one kept: 1, 2, 3, never 1, 3 (the agent's
    prompts and every state record name subtasks by these numbers)."""
    read = read_subtask_list(
        '<subtask_list>[{"step": 1, "subtask": "A"}, 42, {"step": 2, "subtask": "B"}, '
        '{"step": 3}, "", {"step": 3, "subtask": "C"}]</subtask_list>'
    )
    assert [(s.step, s.description) for s in read.subtasks] == [(1, "A"), (2, "B"), (3, "C")]
    assert not any("renumbered" in w for w in read.warnings)  # the model's numbers were right
    assert any("item 2 is not an object" in w for w in read.warnings)
    assert any("item 4 has no subtask description" in w for w in read.warnings)


def test_wording_warnings_cover_the_three_principles() -> None:
    subtasks = [
        Subtask(1, "Walk to the tree and then turn left", "when ready", "at the tree"),
        Subtask(2, "Stop by the gate", "near the tree", "at the gate"),
        Subtask(3, "Stop by the gate", "at the gate", ""),
    ]
    warnings = wording_warnings(subtasks)
    text = "\n".join(warnings)
    assert "particle: subtask 1" in text
    assert "not 'always'" in text
    assert "start condition of subtask 2 does not repeat" in text
    assert "subtask 2 stops the robot but is not the last" in text
    assert "synonymity: subtask 3 repeats subtask 2" in text
    assert "subtask 3 has no end condition" in text
    good = [
        Subtask(1, "Walk to the tree", "always", "At the tree"),
        Subtask(2, "Stop by the gate", "at the tree.", "At the gate"),
    ]
    assert wording_warnings(good) == []


PLAIN = [
    ("1. Walk along the row\n2. Turn left at the shed\n3. Stop by the door", 3),
    ("Here are the sub-instructions:\n1) Walk along the row\n2) Stop", 2),
    ("- Walk along the row\n- Stop", 2),
    ("* Walk\n* Turn\n* Stop", 3),
    ("Step 1: Walk\nStep 2: Stop", 2),
    ('["Walk along the row", "Stop"]', 2),
    ("Walk along the row\nStop by the door", 2),
    ("```\n1. Walk\n2. Stop\n```", 2),
    ("", 0),
    ("<html></html>\n", 0),
    ("<html><head><title>502 Bad Gateway</title></head><body></body></html>", 0),
    ("<thought>Three parts.</thought>\n1. Walk\n2. <b>Stop</b>", 2),
    ("1.\n2.\n", 0),
    # Error pages and runaway text are no list.
    ("<html>oops</html>", 0),
    (
        "<!DOCTYPE html><html><head><title>502 Bad Gateway</title></head><body><center>"
        "<h1>502 Bad Gateway</h1></center><hr><center>nginx</center></body></html>",
        0,
    ),
    ("x" * 5000, 0),
    ("<think>Maybe:\n1. Walk\n2. Stop", 0),  # cut inside the reasoning: a draft, not the answer
    ("1. Walk</think>\n1. Walk along the row\n2. Turn left\n3. Stop", 3),
    ("1. Walk along the row\n2. " + "a" * 300, 1),
    # Lists of objects, with the keys models pick.
    ('[{"step": 1, "description": "Walk along the row"}, {"step": 2, "description": "Stop"}]', 2),
    ('```json\n[{"subtask": "Walk"}, {"sub_instruction": "Turn left"}, {"text": "Stop"}]\n```', 3),
    ('{"sub_instructions": [{"instruction": "Walk"}, {"instruction": "Stop"}]}', 2),
]


@pytest.mark.parametrize(("reply", "count"), PLAIN)
def test_read_plain_list_table(reply: str, count: int) -> None:
    assert len(read_plain_list(reply)) == count


def test_plain_list_items_lose_their_markers() -> None:
    assert read_plain_list("1. Walk along the row\n2) Stop.") == ["Walk along the row", "Stop."]


def test_plain_list_of_objects_gives_their_descriptions() -> None:
    reply = 'Sure: [{"step": 1, "description": "Walk along the row"}, {"step": 2, "description": "Stop"}]'
    assert read_plain_list(reply) == ["Walk along the row", "Stop"]
