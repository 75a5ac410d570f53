"""The agent interface: ``start`` once per episode, ``act`` once per step."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

from agrivln.actions import Action
from agrivln.data import Observation
from agrivln.models import NO_USAGE, Usage

SubtaskState = Literal["pending", "doing", "done"]


@dataclass(frozen=True)
class Decision:
    """What an agent did at one step.

    Attributes:
        action: the action, or ``None`` when the model's answer could not be read.
        thought: the model's reasoning, as given.
        subtask_states: the state of every subtask after the step; ``None`` for agents
            without a subtask list.
        raw_text: the model's whole reply.
        usage: the usage of every model call made in the step, summed.
        prompt_hash: the hash of the prompt template used for the step.
        notes: anything worth recording (rejected state changes, parse problems).
    """

    action: Action | None
    thought: str = ""
    subtask_states: tuple[SubtaskState, ...] | None = None
    raw_text: str = ""
    usage: Usage = NO_USAGE
    prompt_hash: str | None = None
    notes: tuple[str, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)


@runtime_checkable
class Agent(Protocol):
    """A navigation agent. One instance serves one episode at a time."""

    async def start(self, instruction: str) -> None:
        """Begin an episode (decomposition, if any, happens here)."""
        ...

    async def act(self, observation: Observation) -> Decision:
        """Answer one step; never raises on a bad model answer."""
        ...
