"""The online replay session: feeds frames step by step and ends as early as spec §8 allows."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.data import Episode, Observation, t_stop_ms
from agrivln.protocol._config import ProtocolConfig
from agrivln.protocol._rules import (
    Answer,
    StateRecord,
    judge_answer,
    scan_at,
)
from agrivln.protocol._score import EpisodeScore, score_episode


class SessionFinishedError(RuntimeError):
    """Raised when a finished session is asked for another observation or answer."""


class ReplaySession:
    """One episode replayed open loop under the A2A protocol (spec §2, §8).

    The runner loops ``while not session.finished``: ``observation()``, ask the agent,
    ``submit(action, states)``. With ``early_stop`` (the default) the session finishes as soon
    as the outcome is settled (§8): a stop or deviation found at a scan time c <= the last
    answer's time, or every scan time passed. [`score`][] always applies the full rules of
    §4 and §5 to the answers given, so the scores equal those of the full loop.

    Args:
        episode: the episode; its frames are needed only for [`observation`][].
        config: the protocol constants (``a2a`` preset by default).
        early_stop: stop asking once the outcome is settled (§8).
        subtask_count: N, the length of the agent's subtask list when known before the first
            step (then the record at 0.0 with every subtask pending is made at once, and
            ISR is defined even when no step is needed).
    """

    kind: Literal["replay"] = "replay"
    """Replay: the expert's frames, whatever the agent answers (the ``Session`` kind)."""

    def __init__(
        self,
        episode: Episode,
        config: ProtocolConfig | None = None,
        *,
        early_stop: bool = True,
        subtask_count: int | None = None,
    ) -> None:
        self.episode = episode
        self.config = config or ProtocolConfig()
        self.early_stop = early_stop
        self._t_stop = t_stop_ms(episode.labels)
        self._times = self.config.decision_times_ms(self._t_stop)
        self._index = 0
        self._stops = 0
        self.answers: list[Answer] = []
        self.state_records: list[StateRecord] = []
        self._subtask_count: int | None = None
        # Incremental view of the scan of §4, for early termination only.
        self._answer_times: list[int] = []
        self._answer_actions: list[Action | None] = []
        self._correct: list[bool] = []
        self._next_scan_ms = self.config.first_scan_ms
        # With T_stop before the first scan time there is no scan: the outcome is no stop.
        self._settled = self._next_scan_ms > self._t_stop
        if subtask_count is not None:
            self._start_records(subtask_count)

    @property
    def steps_taken(self) -> int:
        """Answers submitted so far."""
        return self._index

    @property
    def peek_time_ms(self) -> int:
        """The time of the next step."""
        if self._index >= len(self._times):
            raise SessionFinishedError(f"episode {self.episode.id}: the decision loop is over")
        return self._times[self._index]

    @property
    def settled(self) -> bool:
        """Whether the outcome can no longer change (§8)."""
        return self._settled

    @property
    def finished(self) -> bool:
        """Whether the loop is over (§2) or, with ``early_stop``, the outcome settled (§8)."""
        if self._index >= len(self._times) or self.config.stops_end_loop(self._stops):
            return True
        return self.early_stop and self._settled

    def observation(self) -> Observation:
        """The frame and time of the current step.

        Before the first answer it is the frame at 0.0 s even when no answer is needed (the
        outcome settled from the start), so that an agent's start always sees frame 0.
        """
        if self.finished and self._index > 0:
            raise SessionFinishedError(f"episode {self.episode.id}: the session is finished")
        time_ms = self._times[self._index]
        if self.episode.frames is None:
            raise ValueError(f"episode {self.episode.id} has no frames to replay")
        return Observation(
            episode_id=self.episode.id,
            time_ms=time_ms,
            step=self._index,
            image_jpeg=self.episode.frames.jpeg(time_ms),
        )

    def observation_now(self) -> Observation | None:
        """[`observation`][] when its frame can be read at once (the page cache holds it:
        ``EpisodeFrames.jpeg_cached``); ``None`` otherwise, and whenever
        [`observation`][] would raise (it says why)."""
        if (
            (self.finished and self._index > 0)
            or self.episode.frames is None
            or self._index >= len(self._times)
        ):
            return None
        time_ms = self._times[self._index]
        image = self.episode.frames.jpeg_cached(time_ms)
        if image is None:
            return None
        return Observation(
            episode_id=self.episode.id, time_ms=time_ms, step=self._index, image_jpeg=image
        )

    def submit(self, action: Action | None, subtask_states: Sequence[str] | None = None) -> None:
        """Record the answer of the current step and advance.

        Args:
            action: one of the four agent actions, or ``None`` when no action could be read.
            subtask_states: the subtask states after the step, for agents with a list; the
                record carries the time t + step (§2).
        """
        if self.finished:
            raise SessionFinishedError(f"episode {self.episode.id}: the session is finished")
        if action is not None and action not in AGENT_ACTIONS:
            raise ValueError(f"{action} is not an agent action (use one of the four)")
        time_ms = self._times[self._index]
        self.answers.append(Answer(time_ms, action))
        if subtask_states is not None:
            states = tuple(subtask_states)
            if self._subtask_count is None:
                self._start_records(len(states))
            self.state_records.append(StateRecord(time_ms + self.config.step_ms, states))
        if action is Action.STOP:
            self._stops += 1
        self._index += 1
        self._answer_times.append(time_ms)
        self._answer_actions.append(action)
        self._correct.append(judge_answer(self.episode.labels, time_ms, action))
        self._advance_scan(time_ms)

    def begin(self, subtask_count: int | None) -> None:
        """N, the length of the agent's subtask list, once the agent has started (``None``:
        no list). Makes the record at 0.0 with every subtask pending, unless already made."""
        if subtask_count is not None and self._subtask_count is None:
            self._start_records(subtask_count)

    def closed_loop_record(self) -> dict[str, Any] | None:
        """``None``: a replay episode has no closed-loop metrics."""
        return None

    def _start_records(self, count: int) -> None:
        self._subtask_count = count
        self.state_records.append(StateRecord(0, ("pending",) * count))

    def _advance_scan(self, last_time_ms: int) -> None:
        """Run the scan of §4 over every scan time the answers so far fully determine."""
        while not self._settled and self._next_scan_ms <= min(last_time_ms, self._t_stop):
            found = scan_at(
                self._next_scan_ms,
                self._answer_times,
                self._answer_actions,
                self._correct,
                self.config,
            )
            if found is not None:
                self._settled = True
            self._next_scan_ms += self.config.step_ms
        if self._next_scan_ms > self._t_stop:
            self._settled = True

    @property
    def subtask_count(self) -> int | None:
        """N, the length of the agent's subtask list, once known."""
        return self._subtask_count

    def score(self, subtask_count: int | None = None) -> EpisodeScore:
        """Score the answers given so far with the full rules (§4, §5).

        Args:
            subtask_count: N; by default the length of the submitted state lists.
        """
        count = subtask_count if subtask_count is not None else self._subtask_count
        return score_episode(
            self.episode.labels,
            self.episode.length_m,
            self.answers,
            self.state_records,
            count,
            self.config,
        )
