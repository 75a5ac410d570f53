"""The synthetic world as a Gymnasium environment: ``gymnasium.make("agrivln/World-v0")``.

[`WorldGymEnv`][] is a real [`gymnasium.Env`][] around [`WorldEnv`][] (same motion,
collisions and step limit), for whoever trains a policy with their own RL or imitation code.
"""

from __future__ import annotations

import math
import string
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np
from gymnasium import spaces

from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.data import SCENES
from agrivln.world._config import DEFAULT_CONSTANTS, SceneParams, WorldConstants
from agrivln.world._env import WorldEnv
from agrivln.world._plan import plan_episode

if TYPE_CHECKING:
    from agrivln.world._layout import SceneLayout
    from agrivln.world._render import SceneRenderer

ENV_ID = "agrivln/World-v0"
"""The id under which [`WorldGymEnv`][] is registered with Gymnasium."""
INSTRUCTION_CHARSET = frozenset(string.ascii_letters + string.digits + string.punctuation + " ")
"""Characters of the observation's ``instruction`` text (others are replaced by ``?``)."""
MAX_INSTRUCTION_CHARS = 2000
"""Longest instruction the observation holds (longer ones are cut)."""
STOP_BONUS = 10.0
"""Reward for STOP within the success distance of the goal."""
COLLISION_PENALTY = 0.1
"""Reward taken away for a FORWARD step blocked by a solid object."""


def _clean(text: str) -> str:
    text = " ".join(text.split())[:MAX_INSTRUCTION_CHARS]
    return "".join(c if c in INSTRUCTION_CHARSET else "?" for c in text)


class WorldGymEnv(gymnasium.Env):
    """A Gymnasium environment: walk to the landmark the instruction names, then STOP.

    Observation: a ``Dict`` with ``image`` (``uint8 [height, width, 3]`` RGB, the robot's
    camera) and ``instruction`` (``Text``, the spoken-style instruction). Action:
    ``Discrete(4)``, an index into [`AGENT_ACTIONS`][agrivln.actions.AGENT_ACTIONS] (0 FORWARD, 1
    LEFT ROTATE, 2 RIGHT ROTATE, 3 STOP). One step is 0.2 s of [`WorldEnv`][].

    Reward: the metres gained towards the goal in the step, minus
    `COLLISION_PENALTY` for a blocked FORWARD, plus `STOP_BONUS` for a STOP within
    the success distance (2 m). ``terminated`` at STOP; ``truncated`` at the world's step limit.
    ``info`` holds ``episode_id``, ``scene``, ``pose``, ``distance_to_goal_m``, ``collision``,
    ``success`` and ``expert_steps``.

    Args:
        size: frame ``(width, height)``.
        scenes: scene kinds to draw episodes from at [`reset`][] (all six by default).
        params: scene parameters.
        constants: motion and camera constants.
        render_mode: ``None`` or ``"rgb_array"`` ([`render`][] returns the camera image).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}  # noqa: RUF012 (gymnasium's API)

    def __init__(
        self,
        size: tuple[int, int] = (160, 90),
        scenes: tuple[str, ...] | list[str] | None = None,
        params: SceneParams | None = None,
        constants: WorldConstants = DEFAULT_CONSTANTS,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: use None or 'rgb_array'")
        self.size = (int(size[0]), int(size[1]))
        self.scenes = tuple(scenes) if scenes else SCENES
        unknown = [s for s in self.scenes if s not in SCENES]
        if unknown:
            raise ValueError(
                f"unknown scene(s) {', '.join(unknown)}; choose among {', '.join(SCENES)}"
            )
        self.params = params
        self.render_mode = render_mode
        self.world = WorldEnv(size=self.size, constants=constants, render=False)
        width, height = self.size
        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, (height, width, 3), dtype=np.uint8),
                "instruction": spaces.Text(
                    MAX_INSTRUCTION_CHARS, min_length=0, charset=INSTRUCTION_CHARSET
                ),
            }
        )
        self.action_space = spaces.Discrete(len(AGENT_ACTIONS))
        self._renderer: SceneRenderer | None = None
        self._renderer_layout: SceneLayout | None = None
        self._instruction = ""
        self._image = np.zeros((height, width, 3), dtype=np.uint8)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode: ``options["episode"]`` (an Episode, EpisodePlan or ``world``
        dict, as [`WorldEnv.reset`][] takes) or, by default, a new scene drawn from the
        environment's random generator."""
        super().reset(seed=seed)
        episode = (options or {}).get("episode")
        instruction = (options or {}).get("instruction")
        if episode is None:
            scene = self.scenes[int(self.np_random.integers(len(self.scenes)))]
            episode = plan_episode(scene, 1, int(self.np_random.integers(2**31)), self.params)
        self.world.reset(episode)
        if instruction is None:
            instruction = getattr(episode, "instruction", None)
            instruction = getattr(instruction, "text", instruction)
            if instruction is None and isinstance(episode, dict):
                instruction = episode.get("instruction", "")
        self._instruction = _clean(str(instruction or ""))
        self._distance = self._goal_distance()
        return self._observation(), self._info(False)

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Take one 0.2 s step with action index ``action``."""
        index = int(action)
        if not 0 <= index < len(AGENT_ACTIONS):
            raise ValueError(f"action {action!r} is outside Discrete({len(AGENT_ACTIONS)})")
        chosen = AGENT_ACTIONS[index]
        result = self.world.step(chosen)
        collided = bool(result.info["collision"])
        distance = self._goal_distance()
        reward = self._distance - distance - (COLLISION_PENALTY if collided else 0.0)
        self._distance = distance
        success = chosen is Action.STOP and distance < self.world.constants.success_distance_m
        if success:
            reward += STOP_BONUS
        terminated = bool(self.world.stopped)
        truncated = bool(self.world.done and not terminated)
        return self._observation(), float(reward), terminated, truncated, self._info(collided)

    def render(self) -> np.ndarray | None:
        """The camera image (``rgb_array`` mode), else ``None``."""
        return self._image.copy() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        """Free the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
            self._renderer_layout = None
        self.world.close()

    def _goal_distance(self) -> float:
        assert self.world.task is not None
        return math.dist(self.world.pose[:2], self.world.task.goal)

    def _observation(self) -> dict[str, Any]:
        from agrivln.world._render import SceneRenderer

        layout = self.world.layout
        assert layout is not None  # reset() has set the episode
        if self._renderer is None or self._renderer_layout is not layout:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = SceneRenderer(layout, self.size, self.world.constants)
            self._renderer_layout = layout
        self._image = np.ascontiguousarray(self._renderer.rgb(*self.world.pose), dtype=np.uint8)
        return {"image": self._image.copy(), "instruction": self._instruction}

    def _info(self, collided: bool) -> dict[str, Any]:
        task = self.world.task
        assert task is not None
        return {
            "episode_id": task.episode_id,
            "scene": task.scene,
            "pose": list(self.world.pose),
            "distance_to_goal_m": self._distance,
            "collision": collided,
            "success": bool(
                self.world.stopped and self._distance < self.world.constants.success_distance_m
            ),
            "expert_steps": task.expert_steps,
        }


def register_env() -> None:
    """Register [`WorldGymEnv`][] as [`ENV_ID`][] (once; done by ``import agrivln.world``)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="agrivln.world._gym:WorldGymEnv")
