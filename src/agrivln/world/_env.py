"""``WorldEnv``: the robot really moves in the synthetic world (closed loop)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

from agrivln._time import frame_name
from agrivln.actions import Action
from agrivln.data import SCENES, Episode, Observation
from agrivln.world._config import (
    DEFAULT_CONSTANTS,
    GENERATOR_NAME,
    GENERATOR_VERSION,
    SceneParams,
    WorldConstants,
)
from agrivln.world._layout import SceneLayout
from agrivln.world._plan import EpisodePlan, plan_episode
from agrivln.world._route import Pose, forward_blocked, step_pose
from agrivln.world._scenes import build_layout

if TYPE_CHECKING:
    from agrivln.world._render import SceneRenderer


class EnvStep(NamedTuple):
    """What one [`WorldEnv.step`][] returns."""

    observation: Observation
    done: bool
    info: dict[str, Any]


@dataclass(frozen=True)
class WorldTask:
    """What closed loop needs of an episode (the ``world`` object of its ``info.json``)."""

    episode_id: str
    scene: str
    scene_seed: int
    params: SceneParams
    start: Pose
    goal: tuple[float, float]
    goal_landmark: str
    goal_landmark_id: str
    expert_path: tuple[tuple[float, float], ...]
    expert_steps: int

    @classmethod
    def from_world(cls, world: Mapping[str, Any], episode_id: str = "world") -> WorldTask:
        """Read the ``world`` object written by the generator.

        Raises:
            ValueError: naming the missing key when the object is incomplete.
        """
        try:
            return cls(
                episode_id=episode_id,
                scene=str(world["scene"]),
                scene_seed=int(world["scene_seed"]),
                params=SceneParams.from_dict(world.get("params")),
                start=tuple(float(v) for v in world["start_pose"]),  # type: ignore[arg-type]
                goal=(float(world["goal"][0]), float(world["goal"][1])),
                goal_landmark=str(world.get("goal_landmark", "")),
                goal_landmark_id=str(world.get("goal_landmark_id", "")),
                expert_path=tuple((float(p[0]), float(p[1])) for p in world["expert_path"]),
                expert_steps=int(world["expert_steps"]),
            )
        except KeyError as exc:
            raise ValueError(
                f"episode {episode_id}: info.json 'world' object lacks {exc.args[0]!r}; "
                "closed loop needs an episode written by 'agrivln world generate'"
            ) from None

    @classmethod
    def from_plan(cls, plan: EpisodePlan) -> WorldTask:
        """The task of a freshly planned episode."""
        return cls.from_world(plan.world(), plan.episode_id)


def _check_generator(generator: Any, episode_id: str) -> None:
    """Refuse an episode written by another generator version: its scene would be rebuilt
    differently (other landmark colours and kinds than its instruction names)."""
    if not isinstance(generator, Mapping) or generator.get("name") != GENERATOR_NAME:
        return  # no record (hand-made world dicts): nothing to compare
    version = generator.get("version")
    if version != GENERATOR_VERSION:
        raise ValueError(
            f"episode {episode_id}: written by {GENERATOR_NAME} {version}, but this is "
            f"{GENERATOR_VERSION}; its scene would not be the one its instruction describes. "
            "Generate the dataset again with 'agrivln world generate' (same --seed)"
        )


def as_task(
    episode: Any, constants: WorldConstants = DEFAULT_CONSTANTS
) -> tuple[WorldTask, SceneLayout | None]:
    """A [`WorldTask`][] from an Episode, an EpisodePlan, a ``world``/info dict or a seed."""
    if isinstance(episode, WorldTask):
        return episode, None
    if isinstance(episode, EpisodePlan):
        return WorldTask.from_plan(episode), episode.layout
    if isinstance(episode, Episode):
        world = episode.extra.get("world")
        if not isinstance(world, Mapping):
            raise ValueError(
                f"episode {episode.id} has no 'world' object in info.json: closed loop runs only on "
                "synthetic episodes from 'agrivln world generate'"
            )
        _check_generator(episode.extra.get("generator"), episode.id)
        return WorldTask.from_world(world, episode.id), None
    if isinstance(episode, Mapping):
        _check_generator(episode.get("generator"), str(episode.get("episode_id", "world")))
        world = episode.get("world", episode)
        return WorldTask.from_world(world, str(episode.get("episode_id", "world"))), None
    if isinstance(episode, int) and not isinstance(episode, bool):
        plan = plan_episode(SCENES[episode % len(SCENES)], 1, episode, constants=constants)
        return WorldTask.from_plan(plan), plan.layout
    raise TypeError(
        f"WorldEnv.reset takes an Episode, EpisodePlan, world dict or int seed, not {type(episode).__name__}"
    )


def closed_loop_problem(episode: Episode) -> str | None:
    """Why ``episode`` cannot run closed loop (no ``world`` object, another generator version),
    or ``None`` when it can. Cheap: nothing is built or rendered."""
    try:
        as_task(episode)
    except (ValueError, TypeError, KeyError) as exc:
        return str(exc)
    return None


class WorldEnv:
    """A gymnasium-style environment: the robot walks, turns and stops in a synthetic scene.

    Each step lasts ``constants.step_ms`` (0.2 s): FORWARD walks 0.26 m (1.3 m/s), LEFT/RIGHT
    ROTATE turn 6 degrees (30 deg/s), STOP ends the episode; ``[WAIT]`` and ``None`` (an
    unreadable answer) stand still. A FORWARD step that would overlap a solid object or leave the
    area is not taken: the robot stays put and the step counts as a collision. The camera
    follows the terrain height. The episode also ends after ``ceil(step_limit_factor x expert
    steps) + step_limit_extra`` steps (3x + 10 by default).

    Args:
        size: frame ``(width, height)``.
        constants: motion and camera constants.
        render: render frames (``False`` gives observations with empty images, for fast tests).
        truth: also render each frame's depth and object ids and register them for ``world:``
            perception ([`agrivln.perception.add_truth_frame`][]).
    """

    def __init__(
        self,
        size: tuple[int, int] = (640, 360),
        constants: WorldConstants = DEFAULT_CONSTANTS,
        render: bool = True,
        truth: bool = False,
    ) -> None:
        self.truth = truth
        self.size = (int(size[0]), int(size[1]))
        self.constants = constants
        self.render_frames = render
        self._renderer: SceneRenderer | None = None
        self._key: tuple[str, int, str] | None = None
        self.task: WorldTask | None = None
        self.layout: SceneLayout | None = None
        self.pose: Pose = (0.0, 0.0, 0.0)
        self.trajectory: list[Pose] = []
        self.collisions = 0
        self.steps = 0
        self.stopped = False
        self.done = True
        self.max_steps = 0

    @property
    def time_ms(self) -> int:
        """Time of the current observation."""
        return self.steps * self.constants.step_ms

    def close(self) -> None:
        """Free the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
            self._key = None

    def __enter__(self) -> WorldEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset(self, episode: Any) -> Observation:
        """Start an episode (an Episode, an EpisodePlan, a ``world`` dict, or an int seed)."""
        task, layout = as_task(episode, self.constants)
        key = (task.scene, task.scene_seed, task.params.to_dict().__repr__())
        if layout is None:
            layout = (
                self.layout
                if self._key == key and self.layout is not None
                else build_layout(task.scene, task.scene_seed, task.params)
            )
        if self._key != key:
            self.close()
            self._key = key
        self.task, self.layout = task, layout
        self.pose = task.start
        self.trajectory = [self.pose]
        self.collisions = 0
        self.steps = 0
        self.stopped = False
        self.done = False
        f = self.constants.step_limit_factor
        self.max_steps = math.ceil(f * task.expert_steps) + self.constants.step_limit_extra
        return self._observe(False)

    def step(self, action: Action | str | None) -> EnvStep:
        """Take one 0.2 s step.

        Raises:
            RuntimeError: after the episode is done (call [`reset`][]).
        """
        if self.done or self.layout is None:
            raise RuntimeError("WorldEnv.step called on a finished episode; call reset() first")
        if isinstance(action, str):
            action = Action.from_label(action)
        collided = False
        new = step_pose(self.pose, action, self.constants)
        if action is Action.FORWARD and forward_blocked(self.layout, self.pose, self.constants):
            new, collided = self.pose, True
            self.collisions += 1
        self.pose = (round(new[0], 6), round(new[1], 6), new[2])
        self.steps += 1
        self.trajectory.append(self.pose)
        if action is Action.STOP:
            self.stopped = True
        self.done = self.stopped or self.steps >= self.max_steps
        obs = self._observe(collided)
        info = {
            "collision": collided,
            "pose": list(self.pose),
            "distance_to_goal_m": math.dist(self.pose[:2], self.task.goal) if self.task else None,
            "stopped": self.stopped,
            "truncated": self.done and not self.stopped,
            "time_ms": self.time_ms,
        }
        return EnvStep(obs, self.done, info)

    def _observe(self, collided: bool) -> Observation:
        assert self.task is not None and self.layout is not None
        image = b""
        if self.render_frames:
            if self._renderer is None:
                from agrivln.world._render import SceneRenderer

                self._renderer = SceneRenderer(self.layout, self.size, self.constants)
            image = self._renderer.jpeg(*self.pose)
            if self.truth:
                self._register_truth(image)
        return Observation(
            episode_id=self.task.episode_id,
            time_ms=self.time_ms,
            step=self.steps,
            image_jpeg=image,
            extra={
                "pose": list(self.pose),
                "frame": frame_name(self.time_ms),
                "collision": collided,
                "closed_loop": True,
            },
        )

    def _register_truth(self, image: bytes) -> None:
        """Render the current frame's depth and object ids for ``world:`` perception."""
        from agrivln.perception import FrameTruth, add_truth_frame

        assert self._renderer is not None
        depth = self._renderer.depth_m(*self.pose)
        ids = self._renderer.object_ids(*self.pose)
        table = self._renderer.objects()
        where = f"closed-loop frame {frame_name(self.time_ms)}"
        add_truth_frame(image, FrameTruth(lambda: depth, lambda: ids, lambda: table, where))

    def ground_height(self, x: float, y: float) -> float:
        """Terrain height under ``(x, y)`` in the current scene."""
        return self.layout.ground(x, y) if self.layout is not None else 0.0
