"""``ClosedLoopSession``: the session protocol of the runner, on top of [`WorldEnv`][]."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from agrivln.actions import Action
from agrivln.data import Observation
from agrivln.protocol import Answer, EpisodeScore, StateRecord
from agrivln.world._env import WorldEnv
from agrivln.world._metrics import ClosedLoopScore, closed_loop_metrics


@dataclass(frozen=True, kw_only=True)
class ClosedLoopEpisodeScore(EpisodeScore):
    """A closed-loop episode's score: the replay [`EpisodeScore`][] record, plus the metrics.

    ``sr`` is closed-loop success and ``ne_m`` the final distance to the goal; ``outcome`` is
    ``stop`` when the agent answered STOP, else ``no_stop`` (step limit). ISR counts the agent's
    subtasks: all of them on success, else the ``done`` ones of its last state record.
    ``to_record()`` gives the same keys as a replay score.
    """

    metrics: ClosedLoopScore
    closed_loop: dict[str, Any]


class ClosedLoopSession:
    """Drive one synthetic episode in closed loop: the agent's actions move the robot.

    Args:
        episode: an [`Episode`][agrivln.data.Episode] written by the generator (or anything
            [`WorldEnv.reset`][] takes).
        env: the environment to use (it is reset here); a new one at 640x360 when ``None``.
    """

    kind: Literal["closed_loop"] = "closed_loop"
    """Closed loop: frames are rendered where the agent's actions took the robot."""

    def __init__(self, episode: Any, env: WorldEnv | None = None) -> None:
        self.env = env or WorldEnv()
        self._observation = self.env.reset(episode)
        self._frames: list[tuple[str, bytes]] = [
            (self._observation.extra["frame"], self._observation.image_jpeg)
        ]
        self.answers: list[Answer] = []
        self.state_records: list[StateRecord] = []
        self._stop_ms: int | None = None
        self._subtask_count: int | None = None
        self._score: tuple[int, ClosedLoopEpisodeScore] | None = None

    @property
    def finished(self) -> bool:
        """Whether the episode is over (STOP answered or step limit reached)."""
        return self.env.done

    @property
    def steps_taken(self) -> int:
        """Answers submitted so far."""
        return len(self.answers)

    @property
    def peek_time_ms(self) -> int:
        """Time of the current observation."""
        return self._observation.time_ms

    def begin(self, subtask_count: int | None) -> None:
        """N, the length of the agent's subtask list (``None``: no list); ISR's total when
        the agent never reports its states."""
        self._subtask_count = subtask_count

    def observation(self) -> Observation:
        """The current frame, rendered from where the robot really is."""
        return self._observation

    def observation_now(self) -> Observation:
        """The current frame: rendered already (by the last [`submit`][], on the thread that
        holds the renderer), so always at once."""
        return self._observation

    def submit(self, action: Action | None, subtask_states: Sequence[str] | None = None) -> None:
        """Record the answer for the current step and move the robot.

        Raises:
            RuntimeError: when the episode is already finished.
        """
        if self.finished:
            raise RuntimeError(f"episode {self._observation.episode_id}: session already finished")
        if action is Action.WAIT:
            action = None
        t = self._observation.time_ms
        self.answers.append(Answer(t, action))
        if subtask_states is not None:
            self.state_records.append(
                StateRecord(t + self.env.constants.step_ms, tuple(str(s) for s in subtask_states))
            )
        if action is Action.STOP:
            self._stop_ms = t
        result = self.env.step(action)
        self._observation = result.observation
        self._frames.append((result.observation.extra["frame"], result.observation.image_jpeg))

    def frames(self) -> list[tuple[str, bytes]]:
        """``(file name, JPEG bytes)`` of every frame shown, in order (``frame_S'D.jpg``)."""
        return list(self._frames)

    def closed_loop_record(self) -> dict[str, Any]:
        """The closed-loop metrics, trajectory, expert path and goal (``score().closed_loop``)."""
        return self.score().closed_loop

    def score(self) -> ClosedLoopEpisodeScore:
        """The closed-loop score so far (final once [`finished`][])."""
        if self._score is None or self._score[0] != self.env.steps:
            self._score = (self.env.steps, self._compute_score())
        return self._score[1]

    def _compute_score(self) -> ClosedLoopEpisodeScore:
        env, task = self.env, self.env.task
        assert task is not None
        metrics = closed_loop_metrics(
            env.trajectory,
            task.expert_path,
            task.goal,
            env.stopped,
            collisions=env.collisions,
            steps=env.steps,
            success_distance_m=env.constants.success_distance_m,
        )
        last = self.state_records[-1] if self.state_records else None
        total = len(last.states) if last is not None else self._subtask_count
        done = None
        if total is not None:
            done = total if metrics.success else (last.done if last is not None else 0)
        closed = {
            **metrics.to_dict(),
            "trajectory": [
                [round(x, 3), round(y, 3), round(yaw, 4)] for x, y, yaw in env.trajectory
            ],
            "expert_path": [list(p) for p in task.expert_path],
            "goal": list(task.goal),
        }
        return ClosedLoopEpisodeScore(
            outcome="stop" if env.stopped else "no_stop",
            sr=metrics.success,
            ne_m=metrics.ne_m,
            stop_time_ms=self._stop_ms if self._stop_ms is not None else env.time_ms,
            isr_done=done,
            isr_total=total,
            metrics=metrics,
            closed_loop=closed,
        )
