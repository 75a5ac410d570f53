"""The decision reader, case by case: real-looking replies, good and bad."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agrivln.actions import Action
from agrivln.agents import StateChange, read_decision
from agrivln.agents._read_decision import (
    ReadDecision,
    _read_any,
    _read_changes_any,
    _read_plain,
    read_state_changes,
)

F, L, R, S = Action.FORWARD, Action.LEFT_ROTATE, Action.RIGHT_ROTATE, Action.STOP

# (reply, expected action, expected (subtask_no, old, new, keep) of the first change or None)
CASES = [
    # The paper's format, exactly.
    (
        "<thought>The crop row runs straight ahead.</thought> <action>[FORWARD]</action> "
        "<state>Subtask NO.1 keeps state of doing</state>",
        F,
        (1, None, "doing", True),
    ),
    (
        "<thought>The shed is right beside me now.</thought>\n<action>[LEFT ROTATE]</action>\n"
        "<state>Subtask NO.2 changes from pending to doing</state>",
        L,
        (2, "pending", "doing", False),
    ),
    (
        "<thought>I am at the door.</thought><action>[STOP]</action>"
        "<state>Subtask NO.3 changes from doing to done</state>",
        S,
        (3, "doing", "done", False),
    ),
    # Case and spacing.
    (
        "<THOUGHT>ok</THOUGHT><ACTION> [right rotate] </ACTION><STATE>subtask no.1 keeps state of doing</STATE>",
        R,
        (1, None, "doing", True),
    ),
    ("< action >forward</ action >", F, None),
    ("<action>[ Forward ]</action>", F, None),
    ("<action>LEFT_ROTATE</action>", L, None),
    ("<action>[RIGHT-ROTATE]</action>", R, None),
    # Missing brackets and synonyms.
    ("<action>turn left</action>", L, None),
    ("<action>rotate right</action>", R, None),
    ("<action>move forward</action>", F, None),
    ("<action>halt</action>", S, None),
    ("<action>Stop.</action>", S, None),
    ("<action>[[FORWARD]]</action>", F, None),
    ("<action>I choose [FORWARD]</action>", F, None),
    # The tag beats words in the thought.
    (
        "<thought>I could turn left or stop, but the path continues.</thought><action>[FORWARD]</action>",
        F,
        None,
    ),
    (
        "<thought>Not yet at the tree, so no [STOP]; [RIGHT ROTATE] later.</thought>"
        "<action>[FORWARD]</action>",
        F,
        None,
    ),
    # A second action tag: the first readable one wins.
    ("<action>[LEFT ROTATE]</action><action>[FORWARD]</action>", L, None),
    ("<action>[WAIT]</action><action>[FORWARD]</action>", F, None),
    ("<action>[FORWARD]</action> Next step: <action>[STOP]</action>", F, None),
    # Prose outside the tags.
    (
        "Sure! Here is my answer.\n<thought>Path ahead.</thought>\n<action>[FORWARD]</action>\nHope this helps.",
        F,
        None,
    ),
    ("<thought>Path ahead.</thought>\nAction: [FORWARD]", F, None),
    ("<thought>Path ahead.</thought>\nAction: turn right", R, None),
    ("<thought>Path ahead.</thought> So the answer is [LEFT ROTATE].", L, None),
    ("[FORWARD]", F, None),
    ("forward", F, None),
    ("STOP", S, None),
    # A lost opening tag: the text before </thought> is the thought.
    ("I should turn left soon. </thought><action>[FORWARD]</action>", F, None),
    ("turn left </thought> hmm", None, None),
    # Missing closing tags.
    ("<thought>Path ahead.<action>[FORWARD]", F, None),
    (
        "<thought>Path ahead.</thought><action>[FORWARD]\n<state>Subtask NO.1 keeps state of doing",
        F,
        (1, None, "doing", True),
    ),
    (
        "<action>[STOP]<state>Subtask NO.2 changes from doing to done</state>",
        S,
        (2, "doing", "done", False),
    ),
    # Code fences and markdown.
    ("```\n<thought>x</thought>\n<action>[RIGHT ROTATE]</action>\n```", R, None),
    ("**Action:** <action>**[FORWARD]**</action>", F, None),
    # Reasoning-model think blocks are removed.
    (
        "<think>Maybe <action>[STOP]</action>? no.</think><thought>go</thought><action>[FORWARD]</action>",
        F,
        None,
    ),
    # Unreadable: no action.
    ("", None, None),
    ("   \n ", None, None),
    ("<html><body><h1>502 Bad Gateway</h1></body></html>", None, None),
    ("<thought>The row continues and the shed is still far away, so I will", None, None),
    ("<thought>I should turn left now.</thought>", None, None),
    ("<action>[WAIT]</action>", None, None),
    ("<action>[BACKWARD]</action>", None, None),
    ("<action></action>", None, None),
    ("<action>turn left or forward</action>", None, None),
    ("I am a language model and cannot see images.", None, None),
    ("<answer>maybe</answer>", None, None),
    # Wrong tag names still say the action.
    ("<answer>FORWARD</answer><status>Subtask 1 is now doing</status>", F, None),
    ("<thought>x</thought><decision>[LEFT ROTATE]</decision>", L, None),
    ("<next_action>rotate right</next_action>", R, None),
    # Prose about a subtask around a bracketed action.
    ("<thought>x</thought> For subtask 1 I pick [RIGHT ROTATE].", R, None),
    # State sentences in other spellings.
    (
        "<action>[FORWARD]</action><state>Subtask 2 changes from pending to doing</state>",
        F,
        (2, "pending", "doing", False),
    ),
    (
        "<action>[FORWARD]</action><state>Subtask NO. 2: pending -> doing</state>",
        F,
        (2, "pending", "doing", False),
    ),
    (
        "<action>[FORWARD]</action><state>subtask #1 changed from in progress to completed</state>",
        F,
        (1, "doing", "done", False),
    ),
    (
        "<action>[FORWARD]</action><state>Subtask NO.1 changes to done</state>",
        F,
        (1, None, "done", False),
    ),
    (
        "<action>[FORWARD]</action><state>Subtask number 3 remains pending</state>",
        F,
        (3, None, "pending", True),
    ),
    (
        "<action>[FORWARD]</action><state>Subtask NO.1 is still in progress</state>",
        F,
        (1, None, "doing", True),
    ),
    (
        "<action>[FORWARD]</action>\nSubtask NO.1 changes from pending to doing",
        F,
        (1, "pending", "doing", False),
    ),
    ("<action>[FORWARD]</action><state>unchanged</state>", F, None),
    # Audit cases: real-looking deviations.
    ("<action>FORWARD</action>", F, None),
    ("Action: turn left", L, None),
    ("**[STOP]**", S, None),
    (
        '{"action": "[LEFT ROTATE]", "state": "Subtask NO.1 keeps state of doing"}',
        L,
        (1, None, "doing", True),
    ),
    ('```json\n{"thought": "row ahead", "action": "RIGHT ROTATE"}\n```', R, None),
    ("<action>[FORWARD]</action>\n<action>[STOP]</action>", F, None),
    (
        "<action>[FORWARD]</action><state>Subtask NO.7 changes from pending to doing</state>",
        F,
        (7, "pending", "doing", False),
    ),
    (
        "<action>[FORWARD]</action><state>Subtask 2 changes from pending to doing</state>",
        F,
        (2, "pending", "doing", False),
    ),
    ('{"thought": "not at the [STOP] sign yet", "action": "[FORWARD]"}', F, None),
    ("**Action**: turn left\nbecause the shed is on the left side of the robot now.", L, None),
    ("Next action - rotate right. The fence is to the right of the robot and far away.", R, None),
    (
        "Thought: the row continues.\nAction: move forward\nState: Subtask NO.1 keeps state of doing",
        F,
        (1, None, "doing", True),
    ),
    ("Action: it is hard to say whether to go forward or to stop here, honestly.", None, None),
    # Reasoning models: what is weighed inside <think> is never the answer.
    ("<think>The door is far. Should I [STOP]? No, keep going", None, None),
    ("<think>Let me think. Action: [STOP] would be prema", None, None),
    ("Okay, [STOP] would be wrong.</think><action>[FORWARD]</action>", F, None),
    ("The tree is close, maybe [STOP].</think>\n[LEFT ROTATE]", L, None),
    ("<thinking>stop?</thinking>\nturn left", L, None),
    ("<action>[FORWARD] or [STOP]</action>", None, None),
    ("Options: [FORWARD], [LEFT ROTATE]. Hard to say.", None, None),
    ("<action>do not stop</action>", None, None),
    ("Do not move forward.", None, None),
    ("I think we should go forward toward the tree.", F, None),
    ("<action>[WAIT]</action>", None, None),
    ("<thought>Should I turn left? Maybe [STOP].</thought>", None, None),
    ("<thought>x</thought>Options [FORWARD] [STOP]\nAction: [STOP]", S, None),
]


@pytest.mark.parametrize(("reply", "action", "change"), CASES)
def test_read_decision_table(reply: str, action: Action | None, change: tuple | None) -> None:
    read = read_decision(reply)
    assert read.action is action
    if change is None:
        assert read.changes == ()
    else:
        k, old, new, keep = change
        assert read.changes[0] == StateChange(k, new, old, keep)


def test_thought_is_kept_and_notes_explain_problems() -> None:
    read = read_decision("<thought> Path ahead. </thought><action>[FORWARD]</action>")
    assert read.thought == "Path ahead."
    assert read.action_source == "tag"
    assert read_decision("").notes == ("empty reply",)
    two = read_decision("<action>[LEFT ROTATE]</action><action>[FORWARD]</action>")
    assert any("first readable" in n for n in two.notes)
    bad = read_decision("<action>[BACKWARD]</action>")
    assert any("could be read" in n for n in bad.notes)


def test_unreadable_state_tag_is_noted() -> None:
    read = read_decision("<action>[FORWARD]</action><state>unchanged</state>")
    assert read.changes == ()
    assert any("state tag could not be read" in n for n in read.notes)


def test_without_states_nothing_is_proposed() -> None:
    read = read_decision(
        "<action>[FORWARD]</action><state>Subtask NO.1 changes from pending to doing</state>",
        with_states=False,
    )
    assert read.action is F and read.changes == ()


def test_several_state_tags_keep_their_order() -> None:
    read = read_decision(
        "<action>[FORWARD]</action><state>Subtask NO.1 changes from doing to done</state>"
        "<state>Subtask NO.2 changes from pending to doing</state>"
    )
    assert [c.subtask_no for c in read.changes] == [1, 2]


def test_state_in_the_thought_is_not_a_proposal() -> None:
    read = read_decision(
        "<thought>Subtask NO.3 changes from pending to doing would be wrong.</thought>"
        "<action>[FORWARD]</action><state>Subtask NO.1 keeps state of doing</state>"
    )
    assert read.changes == (StateChange(1, "doing", keep=True),)


def test_a_100_kb_reply_is_read_quickly() -> None:
    # CPU time, not wall time: other jobs on a shared machine cannot fail this guard.
    import time

    reply = "<thought>" + "the row goes on " * 6500 + "</thought><action>[FORWARD]</action>"
    assert len(reply) > 100_000
    t0 = time.process_time()
    assert read_decision(reply).action is F
    garbage = "<" * 50_000 + "[" * 50_000 + "subtask " * 2000
    assert read_decision(garbage).action is None
    assert time.process_time() - t0 < 2.0


@pytest.mark.parametrize(
    "reply",
    [
        "<action>" * 20_000,  # thousands of unclosed tags (was quadratic: 5 s)
        "<action>[FORWARD]</action>" + "<state>" * 20_000,
        "<action>[FORWARD]</action>" + "Subtask NO.1 keeps state of doing. " * 5000,  # was 1.3 s
    ],
    ids=["unclosed actions", "unclosed states", "repeated states"],
)
def test_runaway_replies_are_read_in_linear_time(reply: str) -> None:
    # CPU time, not wall time: other jobs on a shared machine cannot fail this guard.
    import time

    t0 = time.process_time()
    read = read_decision(reply)
    assert time.process_time() - t0 < 0.8
    assert len(read.changes) <= 64


def test_read_state_changes_in_plain_text() -> None:
    text = "First subtask 1 changes from doing to done, then Subtask NO.2 keeps state of pending."
    assert read_state_changes(text) == (
        StateChange(1, "done", "doing"),
        StateChange(2, "pending", keep=True),
    )


# ---------------------------------------------------------------- the paper's form, at once
_STATES = ("pending", "doing", "done", "in progress", "Done", "completed")
_TEXT = st.text(st.characters(blacklist_characters="<", blacklist_categories=("Cs",)), max_size=40)
_SPACE = st.sampled_from(["", " ", "\n", "  \t", "\r\n"])
_ACTIONS = st.sampled_from(
    ["[FORWARD]", "[STOP]", "[LEFT ROTATE]", "[RIGHT ROTATE]", "forward", "[WAIT]", "", " x ",
     "[FORWARD] [STOP]", "do not stop", "[STOP]\n"]
)  # fmt: skip
_SENTENCES = st.one_of(
    st.builds(
        lambda k, a, b, pad: f"{pad}Subtask NO.{k} changes from {a} to {b}{pad}",
        st.sampled_from(["1", "2", "12", "0", "0007", "12345", "x"]),
        st.sampled_from(_STATES),
        st.sampled_from(_STATES),
        _SPACE,
    ),
    st.sampled_from(["Subtask NO.1 keeps state of doing", "subtask 2 -> done", "", "nothing"]),
    _TEXT,
)


@settings(max_examples=400, deadline=None)
@given(_TEXT, _ACTIONS, st.one_of(st.none(), _SENTENCES), st.lists(_SPACE, min_size=4, max_size=4),
       st.booleans())  # fmt: skip
def test_a_reply_in_the_papers_form_is_read_at_once_as_the_rules_read_it(
    thought, action, state, spaces, with_states
):
    """The quick reading of the paper's form (``_read_plain``) gives what the general rules
    give for the same reply, whatever the thought, the action's words and the state's
    sentence; a reply it does not take (an action or a state it cannot read) goes to them."""
    a, b, c, d = spaces
    reply = f"{a}<thought>{thought}</thought>{b}<action>{action}</action>{c}"
    if state is not None:
        reply += f"<state>{state}</state>{d}"
    quick = _read_plain(reply, with_states)
    assert read_decision(reply, with_states=with_states) == (quick or _read_any(reply, with_states))
    if quick is not None:
        assert quick == _read_any(reply, with_states)


@settings(max_examples=300, deadline=None)
@given(_SENTENCES)
def test_the_papers_state_sentence_is_read_at_once_as_the_rules_read_it(sentence):
    """``read_state_changes`` reads the paper's sentence alone at once: the same changes as
    the general rules find in it, and anything else by those rules."""
    assert read_state_changes(sentence) == _read_changes_any(sentence)


def test_the_papers_form_is_taken_at_once_and_only_it():
    """The bench server's reply, the paper's form, is read quickly; a reply with anything
    more (a reasoning block, a second action tag, a tag in capitals) is read by the rules."""
    plain = (
        "<thought>the row goes on ahead</thought> <action>[FORWARD]</action> "
        "<state>Subtask NO.1 changes from pending to doing</state>"
    )
    read = _read_plain(plain, True)
    changes = (StateChange(1, "doing", "pending"),)
    assert read == ReadDecision(F, "the row goes on ahead", changes, (), "tag")
    for other in (
        "<think>stop?</think>" + plain,
        plain + " <action>[STOP]</action>",
        plain.replace("<action>", "<ACTION>"),
        plain.replace("pending to doing", "pending to <b>doing</b>"),
    ):
        assert _read_plain(other, True) is None
        assert read_decision(other, with_states=True) == _read_any(other, True)
    assert read_state_changes(" Subtask NO.3 changes from doing to done\n") == (
        StateChange(3, "done", "doing"),
    )


def test_an_empty_action_tag_before_the_real_one_is_passed_over() -> None:
    """``tag_text`` takes the first tag with text in it: an empty ``<action></action>``
    ahead of the answer does not hide it."""
    from agrivln.agents._tags import tag_text

    assert tag_text("<action></action> <action>[LEFT_ROTATE]</action>", "action") == (
        "[LEFT_ROTATE]"
    )
    assert tag_text("<action> </action>", "action") is None
    reply = "<thought>x</thought><action></action><action>[LEFT_ROTATE]</action>"
    assert read_decision(reply).action is L
