"""The Subtask List (STL) of AgriVLN and the rules by which its states may change.

The paper (AgriVLN, Zhao et al. 2025) keeps, for every subtask, one of three states:
``pending`` (not begun), ``doing`` (being carried out) and ``done``. The decision maker proposes
at most one change per step; a proposal is applied only when it is legal:

1. at most one subtask changes state per step;
2. ``pending`` may become ``doing`` only when the previous subtask is ``done`` (or it is the
   first subtask);
3. ``doing`` may become ``done``;
4. nothing else: ``pending`` never jumps to ``done`` (doing is never skipped), nothing goes back.

An illegal proposal is recorded and ignored. The rules are pure functions
([`check_transition`][], [`apply_changes`][], [`check_state_sequence`][]) and
[`SubtaskList`][] wraps them with the states of one episode and a record of every proposal.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from agrivln.agents._base import SubtaskState
from agrivln.protocol import SUBTASK_STATES

__all__ = [
    "ChangeResult",
    "StateChange",
    "StepResult",
    "Subtask",
    "SubtaskList",
    "apply_changes",
    "check_state_sequence",
    "check_transition",
]


@dataclass(frozen=True, slots=True)
class Subtask:
    """One subtask of the list.

    Attributes:
        step: its number, 1 for the first.
        description: what the robot has to do (the paper's ``subtask`` field).
        start_condition: when it may begin; ``always`` for the first.
        end_condition: when it is finished.
    """

    step: int
    description: str
    start_condition: str = ""
    end_condition: str = ""

    def to_record(self) -> dict[str, Any]:
        """The subtask as the run folder writes it (the paper's JSON keys)."""
        return {
            "step": self.step,
            "subtask": self.description,
            "start_condition": self.start_condition,
            "end_condition": self.end_condition,
        }


@dataclass(frozen=True, slots=True)
class StateChange:
    """A proposal read from a model: subtask ``subtask_no`` goes from ``old`` to ``new``.

    ``old`` is ``None`` when the model did not say which state it believed the subtask was in.
    A proposal with ``keep=True`` claims that the subtask stays in ``new``; it never changes
    anything, but a wrong claim is noted.
    """

    subtask_no: int
    new: SubtaskState
    old: SubtaskState | None = None
    keep: bool = False

    def __str__(self) -> str:
        if self.keep:
            return f"Subtask NO.{self.subtask_no} keeps state of {self.new}"
        if self.old is None:
            return f"Subtask NO.{self.subtask_no} changes to {self.new}"
        return f"Subtask NO.{self.subtask_no} changes from {self.old} to {self.new}"


def check_transition(states: Sequence[SubtaskState], change: StateChange) -> str | None:
    """Why ``change`` is illegal for ``states``, or ``None`` when it may be applied.

    Implements rules 2 to 4 of this module (rule 1, one change per step, is
    [`apply_changes`][]'s). A ``keep`` proposal is never a change: it is legal when its
    claim is true.

    Args:
        states: the current state of every subtask, in order.
        change: the proposal.

    Returns:
        ``None`` when legal, else a sentence saying why not.
    """
    n = len(states)
    k = change.subtask_no
    if not 1 <= k <= n:
        return f"there is no subtask NO.{k} (the list has {n})"
    current = states[k - 1]
    if change.keep:
        if current != change.new:
            return f"subtask NO.{k} is {current}, not {change.new}"
        return None
    if change.old is not None and change.old != current:
        return f"subtask NO.{k} is {current}, not {change.old}"
    if current == change.new:
        return f"subtask NO.{k} is already {current}"
    if current == "pending" and change.new == "doing":
        if k > 1 and states[k - 2] != "done":
            return (
                f"subtask NO.{k} cannot start while subtask NO.{k - 1} is {states[k - 2]} "
                "(the previous subtask must be done)"
            )
        return None
    if current == "doing" and change.new == "done":
        return None
    if current == "pending" and change.new == "done":
        return f"subtask NO.{k} cannot go from pending to done (doing is never skipped)"
    return f"subtask NO.{k} cannot go back from {current} to {change.new}"


@dataclass(frozen=True, slots=True)
class ChangeResult:
    """What became of one proposal: applied, or rejected with a reason."""

    change: StateChange
    applied: bool
    reason: str | None = None

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready description."""
        return {"change": str(self.change), "applied": self.applied, "reason": self.reason}


@dataclass(frozen=True, slots=True)
class StepResult:
    """The states after one step's proposals, and the fate of each proposal."""

    states: tuple[SubtaskState, ...]
    results: tuple[ChangeResult, ...] = ()

    @property
    def applied(self) -> StateChange | None:
        """The one change applied this step, if any."""
        for r in self.results:
            if r.applied and not r.change.keep:
                return r.change
        return None

    @property
    def rejected(self) -> tuple[ChangeResult, ...]:
        """The proposals that were not applied (keep claims that were true are not listed)."""
        return tuple(r for r in self.results if not r.applied)


def apply_changes(states: Sequence[SubtaskState], changes: Sequence[StateChange]) -> StepResult:
    """Apply one step's proposals to ``states`` (pure).

    Proposals are taken in the order the model gave them; the first legal change is applied,
    and every later change is rejected because at most one subtask moves per step (rule 1).
    Illegal proposals are rejected with their reason. ``keep`` claims never change anything;
    a false one is listed as rejected so that the mistake is recorded.

    Args:
        states: the states before the step.
        changes: the proposals read from the model's answer.

    Returns:
        The new states and one [`ChangeResult`][] per proposal.
    """
    current = tuple(states)
    moved = False
    results: list[ChangeResult] = []
    for change in changes:
        reason = check_transition(current, change)
        if change.keep:
            results.append(ChangeResult(change, reason is None, reason))
            continue
        if reason is None and moved:
            reason = "another subtask already changed state this step (at most one per step)"
        if reason is not None:
            results.append(ChangeResult(change, False, reason))
            continue
        updated = list(current)
        updated[change.subtask_no - 1] = change.new
        current = tuple(updated)
        moved = True
        results.append(ChangeResult(change, True))
    return StepResult(current, tuple(results))


def check_state_sequence(
    history: Sequence[Sequence[SubtaskState]],
) -> str | None:
    """Why a sequence of state records breaks the rules, or ``None`` when it does not.

    ``history[0]`` must have every subtask pending; each later record must differ from the
    one before in at most one subtask, by a legal change. Used by [`check_agent`][].
    """
    if not history:
        return None
    n = len(history[0])
    if any(s != "pending" for s in history[0]):
        return f"the first record {tuple(history[0])} is not all pending"
    for i in range(1, len(history)):
        before, after = tuple(history[i - 1]), tuple(history[i])
        if len(after) != n:
            return f"record {i} has {len(after)} states, the list has {n}"
        if any(s not in SUBTASK_STATES for s in after):
            return f"record {i} has an unknown state: {after}"
        diff = [k for k in range(n) if before[k] != after[k]]
        if len(diff) > 1:
            return f"record {i}: {len(diff)} subtasks changed in one step ({before} -> {after})"
        if diff:
            k = diff[0]
            reason = check_transition(before, StateChange(k + 1, after[k], before[k]))
            if reason is not None:
                return f"record {i}: {reason} ({before} -> {after})"
    return None


@dataclass
class SubtaskList:
    """The subtasks of one episode with their current states and every proposal seen.

    Attributes:
        subtasks: the subtasks, in order (numbered 1..N).
        states: the current state of each; all ``pending`` at the start.
        history: one [`StepResult`][] per step in which proposals were made.
    """

    subtasks: tuple[Subtask, ...]
    states: tuple[SubtaskState, ...] = ()
    history: list[StepResult] = field(default_factory=list)
    _rendered: tuple[tuple[Subtask, ...], tuple[SubtaskState, ...], bool, str] | None = field(
        default=None, init=False, repr=False, compare=False
    )
    """The last [`render`][]: for the subtasks and states it was made of (the same tuples:
    both are immutable), and ``with_states``; every step renders the list, which changes
    only when a state does."""

    def __post_init__(self) -> None:
        if not self.subtasks:
            raise ValueError("a subtask list needs at least one subtask")
        self.subtasks = tuple(
            s
            if s.step == i + 1
            else Subtask(i + 1, s.description, s.start_condition, s.end_condition)
            for i, s in enumerate(self.subtasks)
        )
        if not self.states:
            pending: SubtaskState = "pending"
            self.states = (pending,) * len(self.subtasks)
        if len(self.states) != len(self.subtasks):
            raise ValueError(f"{len(self.states)} states given for {len(self.subtasks)} subtasks")

    def __len__(self) -> int:
        return len(self.subtasks)

    @property
    def current_index(self) -> int | None:
        """The 0-based index of the subtask to attend to: the one doing, else the first pending."""
        if "doing" in self.states:
            return self.states.index("doing")
        if "pending" in self.states:
            return self.states.index("pending")
        return None

    @property
    def all_done(self) -> bool:
        """Whether every subtask is done."""
        return all(s == "done" for s in self.states)

    @property
    def done_count(self) -> int:
        """How many subtasks are done."""
        return sum(1 for s in self.states if s == "done")

    def step(self, changes: Sequence[StateChange]) -> StepResult:
        """Apply one step's proposals (see [`apply_changes`][]) and remember the result."""
        result = apply_changes(self.states, changes)
        self.states = result.states
        if changes:
            self.history.append(result)
        return result

    def revise(self, step: int, description: str) -> None:
        """Replace the description of subtask ``step`` (1-based); states and conditions stay.

        Raises:
            IndexError: when there is no subtask ``step``.
        """
        if not 1 <= step <= len(self.subtasks):
            raise IndexError(f"no subtask NO.{step} in a list of {len(self.subtasks)}")
        old = self.subtasks[step - 1]
        new = Subtask(old.step, description, old.start_condition, old.end_condition)
        self.subtasks = (*self.subtasks[: step - 1], new, *self.subtasks[step:])

    def rejected_count(self) -> int:
        """How many proposals were rejected so far."""
        return sum(len(r.rejected) for r in self.history)

    def to_records(self) -> list[dict[str, Any]]:
        """The subtasks in the run folder's format."""
        return [s.to_record() for s in self.subtasks]

    def render(self, *, with_states: bool = True) -> str:
        """The list as JSON lines, one subtask per line, as the decision prompt shows it."""
        import json

        last = self._rendered
        if (
            last is not None
            and last[0] is self.subtasks
            and last[1] is self.states
            and last[2] == with_states
        ):
            return last[3]
        lines = []
        for s, state in zip(self.subtasks, self.states, strict=True):
            rec = s.to_record()
            if with_states:
                rec["state"] = state
            lines.append(json.dumps(rec, ensure_ascii=False))
        text = "[\n" + ",\n".join(f"  {line}" for line in lines) + "\n]"
        self._rendered = (self.subtasks, self.states, with_states, text)
        return text
