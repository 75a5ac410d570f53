"""The ``Session`` interface: what the runner drives, replay and closed loop alike."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal, Protocol, runtime_checkable

from agrivln.actions import Action
from agrivln.data import Observation
from agrivln.protocol._rules import Answer, StateRecord
from agrivln.protocol._score import EpisodeScore

SessionKind = Literal["replay", "closed_loop"]
"""How a session makes its frames: ``replay`` (the expert's recording, open loop, scored by the
A2A protocol) or ``closed_loop`` (rendered where the agent's actions took the robot)."""


@runtime_checkable
class Session(Protocol):
    """One episode as the runner drives it: ``begin``, then ``while not finished``:
    ``observation()``, ask the agent, ``submit``; then ``score()``.

    [`ReplaySession`][agrivln.protocol.ReplaySession] and the world's ``ClosedLoopSession``
    implement it.
    """

    @property
    def kind(self) -> SessionKind:
        """``replay`` or ``closed_loop``, said by the session itself."""
        ...

    @property
    def finished(self) -> bool:
        """Whether no more answers are wanted."""
        ...

    @property
    def answers(self) -> Sequence[Answer]:
        """Every answer submitted, in order."""
        ...

    @property
    def state_records(self) -> Sequence[StateRecord]:
        """Every subtask-state record, in order (spec §2: the record after the step at t
        carries t + step; with a known subtask count the first is every subtask pending at 0)."""
        ...

    def begin(self, subtask_count: int | None) -> None:
        """The agent has started: ``subtask_count`` is N, the length of its subtask list
        (``None`` without one). Called once, before the first [`submit`][]."""
        ...

    def observation(self) -> Observation:
        """The frame of the current step (the same until [`submit`][])."""
        ...

    def observation_now(self) -> Observation | None:
        """The same observation when it can be made at once, without waiting for a disk
        (the runner asks on its event loop's thread); ``None`` when it cannot, and whenever
        [`observation`][] would raise: the runner then calls [`observation`][] in a worker
        thread."""
        ...

    def submit(self, action: Action | None, subtask_states: Sequence[str] | None = None) -> None:
        """Record the answer of the current step (``None``: unreadable) and advance."""
        ...

    def score(self) -> EpisodeScore:
        """The episode's score from the answers given (final once [`finished`][])."""
        ...

    def closed_loop_record(self) -> dict[str, Any] | None:
        """The closed-loop metrics of the episode, JSON-ready (``None`` for replay)."""
        ...
