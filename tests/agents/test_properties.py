"""Properties: the readers never raise, and no sequence of proposals breaks the state rules."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from agrivln.actions import AGENT_ACTIONS
from agrivln.agents import (
    StateChange,
    Subtask,
    SubtaskList,
    check_state_sequence,
    read_decision,
    read_plain_list,
)
from agrivln.agents._read_subtasks import read_subtask_list
from agrivln.protocol import SUBTASK_STATES as STATES

PIECES = [
    "<thought>",
    "</thought>",
    "<action>",
    "</action>",
    "<state>",
    "</state>",
    "[FORWARD]",
    "[LEFT ROTATE]",
    "turn right",
    "STOP",
    "Subtask NO.2 changes from pending to doing",
    "keeps state of doing",
    "<subtask_list>",
    "</subtask_list>",
    "[",
    "]",
    "{",
    "}",
    '"step": 1',
    '"subtask": "go"',
    ",",
    "'",
    "```json",
    "\n",
    "<think>",
    "</think>",
    "done",
    "->",
]
replies = st.lists(st.one_of(st.sampled_from(PIECES), st.text(max_size=20)), max_size=40).map(
    "".join
)


@settings(max_examples=150, deadline=None)
@given(replies)
def test_readers_never_raise(text: str) -> None:
    read = read_decision(text)
    assert read.action is None or read.action in AGENT_ACTIONS
    assert all(c.new in STATES for c in read.changes)
    stl = read_subtask_list(text)
    assert (stl.problem is None) == bool(stl.subtasks)
    assert isinstance(read_plain_list(text), list)


changes = st.builds(
    StateChange,
    subtask_no=st.integers(min_value=-1, max_value=6),
    new=st.sampled_from(STATES),
    old=st.one_of(st.none(), st.sampled_from(STATES)),
    keep=st.booleans(),
)


@settings(max_examples=150, deadline=None)
@given(st.integers(min_value=1, max_value=5), st.lists(st.lists(changes, max_size=3), max_size=25))
def test_no_proposals_break_the_state_rules(n: int, steps: list[list[StateChange]]) -> None:
    stl = SubtaskList(tuple(Subtask(i + 1, f"s{i}") for i in range(n)))
    history = [stl.states]
    for proposals in steps:
        stl.step(proposals)
        history.append(stl.states)
    assert check_state_sequence(history) is None
    # The states are always: some done, at most one doing right after, then pending.
    names = list(stl.states)
    k = 0
    while k < n and names[k] == "done":
        k += 1
    if k < n and names[k] == "doing":
        k += 1
    assert all(x == "pending" for x in names[k:]), names
