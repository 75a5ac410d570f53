"""The baselines that rule things out: a blind timer and the expert.

- ``blind`` never looks and never reads: FORWARD for k steps, then STOP. A world (or a
  benchmark) in which it scores well can be solved without eyes or words. Its k is given
  (``steps=K``) or fitted (``fit=DIR``): the k with the best replay SR on another dataset,
  found by `fit_blind_steps` with the protocol's own sessions.
- ``expert`` answers what the episode's labels say: in replay the label at the frame's time
  (the action after a ``[WAIT]``, which the judge accepts; `agrivln.protocol.expected_action`),
  so it scores exactly as the protocol scores the recording itself; in closed loop the
  labelled actions one step after the other without the waits, which walk the planned route
  exactly. It is the ceiling of each table.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from agrivln._time import STEP_MS
from agrivln.actions import Action
from agrivln.agents._base import Decision, EpisodeStart
from agrivln.agents._methods import BaseAgentRecord, _BaseAgent
from agrivln.agents._options import AgentOptions
from agrivln.agents._record import DeclaredRecord
from agrivln.data import LabelInterval, Observation
from agrivln.models import NO_USAGE

__all__ = ["BlindAgent", "BlindFit", "ExpertAgent", "fit_blind_steps"]

MAX_BLIND_STEPS = 1000
"""The longest timer the fit tries and ``steps=K`` accepts (200 s of walking)."""


class BlindRecord(BaseAgentRecord):
    """The blind timer: also its k."""

    blind_steps: int
    """FORWARD steps before STOP."""


class BlindAgent(_BaseAgent):
    """FORWARD for ``steps`` steps, then STOP: it neither looks at a frame nor reads a word."""

    method = "blind"

    def __init__(self, *, steps: int, options: AgentOptions | None = None) -> None:
        super().__init__(options=options)
        if not 0 <= steps <= MAX_BLIND_STEPS:
            raise ValueError(f"agent option steps={steps}: choose 0 to {MAX_BLIND_STEPS}")
        self.steps = steps

    async def start(self, episode_start: EpisodeStart) -> None:
        """Nothing to prepare (the instruction is not read)."""
        self._begin(episode_start)

    async def act(self, observation: Observation) -> Decision:
        """FORWARD while fewer than ``steps`` steps were taken, then STOP."""
        self._require_started()
        action = Action.FORWARD if self.steps_taken < self.steps else Action.STOP
        self.steps_taken += 1
        return Decision(action=action, raw_text="", usage=NO_USAGE)

    _record_model: ClassVar[type[DeclaredRecord]] = BlindRecord

    def _record_fields(self) -> dict[str, Any]:
        """As for every agent, plus the timer's ``blind_steps``."""
        record = super()._record_fields()
        record["blind_steps"] = self.steps
        return record


class ExpertAgent(_BaseAgent):
    """The episode's expert, from its labels (module docstring)."""

    method = "expert"

    def __init__(
        self, *, labels: Sequence[LabelInterval], options: AgentOptions | None = None
    ) -> None:
        super().__init__(options=options)
        if not labels:
            raise ValueError("method 'expert' needs the episode's labels (label.json)")
        self.labels = tuple(labels)
        walked: list[Action] = []
        for interval in self.labels:
            if interval.action in (Action.WAIT, Action.STOP):
                continue
            walked += [interval.action] * ((interval.end_ms - interval.start_ms) // STEP_MS)
        self._route = tuple(walked)

    async def start(self, episode_start: EpisodeStart) -> None:
        """Nothing to prepare."""
        self._begin(episode_start)

    async def act(self, observation: Observation) -> Decision:
        """The labelled action now (replay), or the next action of the route (closed loop)."""
        from agrivln.protocol import expected_action

        self._require_started()
        action: Action
        if observation.extra.get("closed_loop") is True:
            i = self.steps_taken
            action = self._route[i] if i < len(self._route) else Action.STOP
        else:
            action = expected_action(self.labels, observation.time_ms)
        self.steps_taken += 1
        return Decision(action=action, raw_text="", usage=NO_USAGE)


@dataclass(frozen=True)
class BlindFit:
    """The timer fitted on a dataset: the k with the best replay SR there.

    Attributes:
        steps: k (FORWARD steps before STOP).
        sr: the mean replay SR k reached on the dataset.
        dataset: the dataset's folder (resolved).
        fingerprint: its `agrivln.data.dataset_fingerprint`.
        episodes: the episodes it was fitted on.
        protocol: the protocol preset of the replay.
    """

    steps: int
    sr: float
    dataset: str
    fingerprint: str
    episodes: int
    protocol: str

    def to_record(self) -> dict[str, Any]:
        """JSON-ready (the run's manifest keeps it under ``config.blind_fit``)."""
        return {
            "steps": self.steps,
            "replay_sr": round(self.sr, 4),
            "dataset": self.dataset,
            "fingerprint": self.fingerprint,
            "episodes": self.episodes,
            "protocol": self.protocol,
        }


def fit_blind_steps(dataset: str | Path, protocol: str = "a2a") -> BlindFit:
    """The k with the best mean replay SR on ``dataset`` (ties: the smallest k), each k
    scored with `agrivln.protocol.ReplaySession` as an eval run would (frames are not
    needed: a dataset of labels alone will do).

    Raises:
        ValueError: the folder holds no usable episode.
        agrivln.data.DatasetError: the folder is not a dataset.
    """
    from agrivln.data import dataset_fingerprint, load_dataset
    from agrivln.protocol import ProtocolConfig, ReplaySession

    config = ProtocolConfig.preset(protocol)
    data = load_dataset(dataset, config=config, require_frames=False)
    if not data.episodes:
        raise ValueError(f"agent option fit={dataset}: no usable episode there to fit on")
    longest = max(len(config.decision_times_ms(e.t_stop_ms)) for e in data.episodes)
    best_k, best_sr = 0, -1.0
    for k in range(min(longest + 1, MAX_BLIND_STEPS + 1)):
        total = 0
        for episode in data.episodes:
            session = ReplaySession(episode, config)
            taken = 0
            while not session.finished:
                session.submit(Action.FORWARD if taken < k else Action.STOP)
                taken += 1
            total += session.score().sr
        sr = total / len(data.episodes)
        if sr > best_sr:
            best_k, best_sr = k, sr
    return BlindFit(
        steps=best_k,
        sr=best_sr,
        dataset=str(Path(dataset).resolve()),
        fingerprint=dataset_fingerprint(data),
        episodes=len(data.episodes),
        protocol=config.name,
    )
