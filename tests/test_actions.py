"""Action spellings and ``parse_action``."""

from __future__ import annotations

import json

import pytest

from agrivln.actions import AGENT_ACTIONS, Action, parse_action

F, L, R, S = Action.FORWARD, Action.LEFT_ROTATE, Action.RIGHT_ROTATE, Action.STOP


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[FORWARD]", F),
        ("[LEFT ROTATE]", L),
        ("[RIGHT ROTATE]", R),
        ("[STOP]", S),
        ("forward", F),
        ("Forward.", F),
        ("  [ forward ] ", F),
        ("[[FORWARD]]", F),
        ("FORWARD]", F),
        ("Left Rotate", L),
        ("left_rotate", L),
        ("LEFT-ROTATE", L),
        ("[turn_right]", R),
        ("turn left", L),
        ("rotate right", R),
        ("Rotate to the left", L),
        ("turning right", R),
        ("counterclockwise", L),
        ("clockwise", R),
        ("move forward", F),
        ("go straight", F),
        ("keep going", F),
        ("halt", S),
        ("Stop!", S),
        ("stopping", S),
        ("I choose [FORWARD] now", F),
        ("**[STOP]**", S),
        ("[FOR\u200bWARD]", F),
        ("\x00[STOP]\x07", S),
        ("left", L),
        ("right", R),
        # No single agent action.
        ("", None),
        (None, None),
        ("   ", None),
        ("[WAIT]", None),
        ("wait", None),
        ("backward", None),
        ("turn around", None),
        ("turn left or go forward", None),
        ("[FORWARD] [STOP]", None),
        ("???", None),
        ("<html></html>", None),
        # A negated action is no action.
        ("do not stop", None),
        ("Do not move forward.", None),
        ("don't turn left", None),
        ("never stop", None),
        ("not yet stop", None),
        ("no obstacles, go forward", F),
        ("I cannot see the shed, turn left", L),
    ],
)
def test_parse_action(text: str | None, expected: Action | None) -> None:
    assert parse_action(text) is expected


def test_agent_actions_are_the_four_in_the_papers_order() -> None:
    assert AGENT_ACTIONS == (F, L, R, S)
    assert Action.WAIT not in AGENT_ACTIONS


def test_labels_round_trip_and_unknown_labels_say_what_is_known() -> None:
    for action in Action:
        assert Action.from_label(action.value) is action
        assert str(action) == action.value
    assert json.dumps(F) == '"[FORWARD]"'
    with pytest.raises(ValueError, match=r"expected one of \[FORWARD\]"):
        Action.from_label("FORWARD")


def test_long_texts_are_read_in_linear_time() -> None:
    import time

    start = time.perf_counter()
    assert parse_action("go forward " * 20_000) is Action.FORWARD
    assert parse_action("do not stop " * 20_000) is None
    assert time.perf_counter() - start < 2.0
