"""The agent interface: ``start`` once per episode, ``act`` once per step, and what the runner
records about the episode (usage outside the steps, the episode record, the subtask list)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from agrivln.actions import Action
from agrivln.data import Episode, Observation
from agrivln.models import NO_USAGE, Usage
from agrivln.protocol import SubtaskState

if TYPE_CHECKING:
    from agrivln.agents._subtasks import SubtaskList

__all__ = ["AGENT_MEMBERS", "Agent", "Decision", "EpisodeStart", "SubtaskState", "require_agent"]


@dataclass(frozen=True)
class EpisodeStart:
    """What an agent is told when an episode begins (the argument of [`Agent.start`][]).

    Attributes:
        instruction: the spoken-style instruction of the episode.
        episode_id: the episode's id (``farm_12``).
        scene: the episode's scene (``farm``).
        first_observation: the frame at 0.0 s, the one the first [`Agent.act`][] gets too,
            so that an agent may look at it before it builds its Subtask List.
    """

    instruction: str
    episode_id: str
    scene: str
    first_observation: Observation

    @classmethod
    def of(cls, episode: Episode, first_observation: Observation) -> EpisodeStart:
        """The start of ``episode``, whose frame at 0.0 s is ``first_observation``."""
        return cls(episode.instruction, episode.id, episode.scene, first_observation)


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
        extra: other facts of the step, JSON-ready (the run folder keeps them as the step's
            ``extra``: the state change, the reading source, a module's check ...).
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
    """A navigation agent. One instance serves one episode at a time.

    Everything the runner and [`check_agent`][agrivln.agents.check_agent] use is declared here; an
    agent that lacks a member is refused with the member's name, never guessed around.
    """

    async def start(self, episode_start: EpisodeStart) -> None:
        """Begin an episode (decomposition, if any, happens here)."""
        ...

    async def act(self, observation: Observation) -> Decision:
        """Answer one step; never raises on a bad model answer."""
        ...

    @property
    def start_usage(self) -> Usage:
        """The usage of the model calls made by [`start`][] (``NO_USAGE`` when none)."""
        ...

    @property
    def subtask_list(self) -> SubtaskList | None:
        """The episode's Subtask List once started; ``None`` for agents without one."""
        ...

    @property
    def prompt_hashes(self) -> Mapping[str, str]:
        """SHA-256 of every prompt template the agent uses, by name (empty when none)."""
        ...

    def episode_record(self) -> Mapping[str, Any]:
        """Everything about the episode outside its steps, JSON-ready (``{}`` when nothing);
        the run folder keeps it as the record's ``agent`` section. An agent of agrivln
        declares its keys ([`DeclaredRecord`][agrivln.agents.DeclaredRecord], [`declared`][])."""
        ...


AGENT_MEMBERS: tuple[str, ...] = (
    "start",
    "act",
    "start_usage",
    "subtask_list",
    "prompt_hashes",
    "episode_record",
)
"""The members [`Agent`][] declares, named in the error for an agent that lacks one."""


def require_agent(agent: object, where: str = "the agent factory") -> Agent:
    """``agent`` as an [`Agent`][], or a ``TypeError`` naming every member it lacks.

    Raises:
        TypeError: ``where`` gave an object that does not implement [`Agent`][].
    """
    if isinstance(agent, Agent):
        return agent
    missing = [name for name in AGENT_MEMBERS if not hasattr(agent, name)]
    raise TypeError(
        f"{where} gave a {type(agent).__name__}, which does not implement agrivln.agents.Agent "
        f"(missing: {', '.join(missing)})"
    )
