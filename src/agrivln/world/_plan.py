"""One synthetic episode as data: scene, route, labels, instruction and the JSON files.

Planning is separate from rendering: [`plan_episode`][] uses no MuJoCo, so statistics over
many episodes are cheap and the JSON depends only on the seed.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agrivln._time import STEP_MS
from agrivln.data import SCENES, LabelInterval, t_stop_ms
from agrivln.protocol import PRESETS
from agrivln.world._config import (
    DEFAULT_CONSTANTS,
    GENERATOR_NAME,
    GENERATOR_VERSION,
    SceneParams,
    WorldConstants,
)
from agrivln.world._layout import SceneLayout
from agrivln.world._route import Pose, Route, plan_route, route_labels
from agrivln.world._scenes import build_layout
from agrivln.world._speech import Instruction, write_instruction


@dataclass(frozen=True)
class EpisodePlan:
    """Everything about one episode except its pixels."""

    episode_id: str
    scene: str
    seed: int
    scene_seed: int
    params: SceneParams
    layout: SceneLayout = field(repr=False)
    route: Route = field(repr=False)
    labels: tuple[LabelInterval, ...]
    instruction: Instruction

    @property
    def t_stop_ms(self) -> int:
        """T_stop, the start of the ``[STOP]`` interval ([`agrivln.data.t_stop_ms`][])."""
        return t_stop_ms(self.labels)

    @property
    def length_m(self) -> float:
        """Metres walked by the expert (rounded to 3 decimals)."""
        return round(self.route.length_m, 3)

    def world(self) -> dict[str, Any]:
        """The ``world`` object of ``info.json``: what closed loop needs to rebuild the episode."""
        goal = self.layout.landmark(self.route.landmark_id)
        return {
            "scene": self.scene,
            "scene_seed": self.scene_seed,
            "params": self.params.to_dict(),
            "start_pose": [round(v, 4) for v in self.route.start],
            "goal": [round(v, 3) for v in self.route.goal],
            "goal_landmark": goal.name,
            "goal_landmark_id": goal.id,
            "landmarks": [
                {"id": lm.id, "name": lm.name, "position": [round(lm.x, 3), round(lm.y, 3)]}
                for lm in self.layout.landmarks
            ],
            "expert_path": [[round(x, 3), round(y, 3)] for x, y in self.route.waypoints()],
            "expert_steps": len(self.route.actions),
            "subtasks": list(self.instruction.subtasks),
        }

    def info(self) -> dict[str, Any]:
        """The content of ``info.json``."""
        return {
            "episode_id": self.episode_id,
            "instruction": self.instruction.text,
            "length": self.length_m,
            "subtask_quantity": len(self.instruction.subtasks),
            "scene": self.scene,
            "seed": self.seed,
            "generator": {"name": GENERATOR_NAME, "version": GENERATOR_VERSION},
            "world": self.world(),
        }

    def label_list(self) -> list[dict[str, Any]]:
        """The content of ``label.json``."""
        return [
            {"action": iv.action.value, "time_range": [iv.start_ms / 1000, iv.end_ms / 1000]}
            for iv in self.labels
        ]

    def info_json(self) -> str:
        """``info.json`` text (deterministic)."""
        return json.dumps(self.info(), indent=2, ensure_ascii=False) + "\n"

    def label_json(self) -> str:
        """``label.json`` text (deterministic)."""
        return json.dumps(self.label_list(), indent=2) + "\n"

    def frame_times_ms(self) -> list[int]:
        """Frame times covering both presets' decision loops and the whole STOP interval."""
        return frame_times_ms(self.t_stop_ms, self.labels[-1].end_ms)

    def pose_at(self, time_ms: int) -> Pose:
        """The expert's pose at ``time_ms`` (the final pose after the route ends)."""
        index = min(time_ms // STEP_MS, len(self.route.poses) - 1)
        return self.route.poses[index]


def frame_times_ms(t_stop: int, stop_end_ms: int) -> list[int]:
    """Every time the decision loop of any protocol preset asks at, and every 0.2 s time up
    to ``stop_end_ms`` (the end of the ``[STOP]`` interval), so one export serves them all.
    """
    times = set(range(0, stop_end_ms + 1, STEP_MS))
    for preset in PRESETS.values():
        times.update(preset.decision_times_ms(t_stop))
    return sorted(times)


def scene_seed(seed: int, scene: str, number: int) -> int:
    """The scene seed of episode ``<scene>_<number>`` in a dataset generated with ``seed``."""
    return int(
        np.random.default_rng([int(seed), zlib.crc32(scene.encode()), int(number)]).integers(2**31)
    )


def plan_episode(
    scene: str,
    number: int,
    seed: int = 0,
    params: SceneParams | None = None,
    constants: WorldConstants = DEFAULT_CONSTANTS,
) -> EpisodePlan:
    """Plan episode ``<scene>_<number>`` of a dataset generated with ``seed`` (no rendering)."""
    params = params or SceneParams()
    seed_of_scene = scene_seed(seed, scene, number)
    layout = build_layout(scene, seed_of_scene, params)
    rng = np.random.default_rng([seed_of_scene, 7])
    route = plan_route(layout, rng, constants)
    labels = route_labels(route, constants)
    instruction = write_instruction(layout, route, rng, constants)
    return EpisodePlan(
        f"{scene}_{number}",
        scene,
        int(seed),
        seed_of_scene,
        params,
        layout,
        route,
        labels,
        instruction,
    )


def episode_names(episodes: int, scenes: Sequence[str] | None = None) -> list[tuple[str, int]]:
    """``(scene, number)`` of each episode: round robin over ``scenes``, numbers from 1.

    Raises:
        ValueError: for an unknown scene name.
    """
    chosen = tuple(scenes) if scenes else SCENES
    for scene in chosen:
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r}; choose among {', '.join(SCENES)}")
    return [(chosen[i % len(chosen)], i // len(chosen) + 1) for i in range(int(episodes))]


def plan_dataset(
    episodes: int,
    scenes: Sequence[str] | None = None,
    seed: int = 0,
    params: SceneParams | None = None,
) -> list[EpisodePlan]:
    """Plans of every episode of a dataset (JSON only; cheap)."""
    return [plan_episode(scene, n, seed, params) for scene, n in episode_names(episodes, scenes)]
