"""The Subtask List's state rules, case by case."""

from __future__ import annotations

import pytest

from agrivln.agents import (
    StateChange,
    Subtask,
    SubtaskList,
    apply_changes,
    check_state_sequence,
    check_transition,
)

P, D, X = "pending", "doing", "done"

LEGAL = [
    ((P, P, P), StateChange(1, D, P)),
    ((P, P, P), StateChange(1, D)),  # no "from"
    ((D, P, P), StateChange(1, X, D)),
    ((X, P, P), StateChange(2, D, P)),
    ((X, X, D), StateChange(3, X, D)),
    ((P,), StateChange(1, D, P)),
    ((D, P), StateChange(1, D, keep=True)),
    ((X, P), StateChange(2, P, keep=True)),
]
ILLEGAL = [
    ((P, P, P), StateChange(2, D, P), "previous subtask must be done"),
    ((D, P, P), StateChange(2, D, P), "previous subtask must be done"),
    ((P, P, P), StateChange(1, X, P), "doing is never skipped"),
    ((P, P, P), StateChange(1, X), "doing is never skipped"),
    ((X, P, P), StateChange(1, P, X), "cannot go back"),
    ((D, P, P), StateChange(1, P, D), "cannot go back"),
    ((P, P, P), StateChange(4, D, P), "there is no subtask NO.4"),
    ((P, P, P), StateChange(0, D, P), "there is no subtask NO.0"),
    ((D, P, P), StateChange(1, D, P), "is doing, not pending"),
    ((P, P, P), StateChange(1, X, D), "is pending, not doing"),
    ((D, P, P), StateChange(1, D), "already doing"),
    ((D, P), StateChange(1, P, keep=True), "is doing, not pending"),
]


@pytest.mark.parametrize(("states", "change"), LEGAL)
def test_legal_changes(states, change) -> None:
    assert check_transition(states, change) is None


@pytest.mark.parametrize(("states", "change", "reason"), ILLEGAL)
def test_illegal_changes_say_why(states, change, reason) -> None:
    got = check_transition(states, change)
    assert got is not None and reason in got


def test_at_most_one_subtask_moves_per_step() -> None:
    result = apply_changes((D, P, P), [StateChange(1, X, D), StateChange(2, D, P)])
    assert result.states == (X, P, P)
    assert result.applied == StateChange(1, X, D)
    assert len(result.rejected) == 1
    assert "at most one" in str(result.rejected[0].reason)


def test_first_legal_change_wins_after_an_illegal_one() -> None:
    result = apply_changes((P, P), [StateChange(2, D, P), StateChange(1, D, P)])
    assert result.states == (D, P)
    assert [r.applied for r in result.results] == [False, True]


def test_keep_claims_change_nothing() -> None:
    result = apply_changes((D, P), [StateChange(2, D, keep=True)])
    assert result.states == (D, P)
    assert result.applied is None
    assert len(result.rejected) == 1  # the false claim is recorded
    result = apply_changes((D, P), [StateChange(1, D, keep=True), StateChange(1, X, D)])
    assert result.states == (X, P)


def test_no_change_keeps_states() -> None:
    assert apply_changes((X, D), []).states == (X, D)


def test_subtask_list_runs_a_whole_episode() -> None:
    stl = SubtaskList(tuple(Subtask(i, f"s{i}", "", "") for i in (1, 2)))
    assert stl.states == (P, P) and stl.current_index == 0
    stl.step([StateChange(2, D, P)])  # illegal: previous not done
    assert stl.states == (P, P) and stl.rejected_count() == 1
    stl.step([StateChange(1, D, P)])
    assert stl.current_index == 0
    stl.step([StateChange(1, X, D)])
    assert stl.states == (X, P) and stl.current_index == 1
    stl.step([StateChange(2, X, P)])  # illegal: skips doing
    stl.step([StateChange(2, D, P)])
    stl.step([StateChange(2, X, D)])
    assert stl.all_done and stl.done_count == 2 and stl.current_index is None
    assert stl.rejected_count() == 2
    history = [(P, P), (D, P), (X, P), (X, D), (X, X)]
    assert check_state_sequence(history) is None


def test_subtask_list_renumbers_and_renders() -> None:
    stl = SubtaskList((Subtask(5, "Go", "always", "there"),))
    assert stl.subtasks[0].step == 1
    assert '"state": "pending"' in stl.render()
    assert stl.to_records() == [
        {"step": 1, "subtask": "Go", "start_condition": "always", "end_condition": "there"}
    ]
    with pytest.raises(ValueError, match="at least one subtask"):
        SubtaskList(())


@pytest.mark.parametrize(
    ("history", "problem"),
    [
        ([(D, P)], "not all pending"),
        ([(P, P), (D, D)], "2 subtasks changed"),
        ([(P, P), (X, P)], "doing is never skipped"),
        ([(P, P), (P, D)], "previous subtask must be done"),
        ([(P, P), (D, P), (P, P)], "cannot go back"),
        ([(P, P), (P,)], "has 1 states"),
        ([(P, P), (P, "idle")], "unknown state"),
    ],
)
def test_check_state_sequence_finds_each_break(history, problem) -> None:
    got = check_state_sequence(history)
    assert got is not None and problem in got


def test_the_rendered_list_follows_every_change_of_states_and_subtasks() -> None:
    """The decision prompt shows the list as it is now: after a state change, a revised
    subtask, states set by hand, and with or without the states."""
    stl = SubtaskList((Subtask(1, "Go", "always", "gate"), Subtask(2, "Stop", "gate", "stopped")))
    first = stl.render()
    assert first.count('"state": "pending"') == 2 and stl.render() == first
    stl.step([StateChange(1, D, P)])
    assert '"state": "doing"' in stl.render() and stl.render().count('"state": "pending"') == 1
    stl.revise(2, "Halt")
    assert '"subtask": "Halt"' in stl.render() and '"subtask": "Stop"' not in stl.render()
    stl.states = (X, X)
    assert stl.render().count('"state": "done"') == 2
    bare = stl.render(with_states=False)
    assert '"state"' not in bare and '"state"' in stl.render()
