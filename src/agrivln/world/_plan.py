"""One synthetic episode as data: scene, route, labels, instruction and the JSON files.

Planning is separate from rendering: [`plan_episode`][] uses no MuJoCo, so statistics over
many episodes are cheap and the JSON depends only on the seed.
"""

from __future__ import annotations

import functools
import json
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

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
from agrivln.world._layout import Landmark, SceneLayout
from agrivln.world._route import Pose, Route, plan_routes, route_labels
from agrivln.world._scenes import build_layout
from agrivln.world._speech import Instruction, write_instruction

if TYPE_CHECKING:
    from agrivln.world._sight import Sight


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
    layout_id: str = ""
    """The layout's id, shared by every episode of one layout (``farm_L1``)."""
    goals_per_layout: int = 1
    """How many episodes share this layout and start pose, each with its own goal."""

    @property
    def t_stop_ms(self) -> int:
        """T_stop, the start of the ``[STOP]`` interval ([`agrivln.data.t_stop_ms`][])."""
        return t_stop_ms(self.labels)

    @property
    def length_m(self) -> float:
        """Metres walked by the expert (rounded to 3 decimals)."""
        return round(self.route.length_m, 3)

    def world(self) -> dict[str, Any]:
        """The ``world`` object of ``info.json``: what closed loop needs to rebuild the episode,
        and what the world knows of its instruction's words."""
        goal = self.layout.landmark(self.route.landmark_id)
        return {
            "scene": self.scene,
            "scene_seed": self.scene_seed,
            "params": self.params.to_dict(),
            "layout_id": self.layout_id,
            "goals_per_layout": self.goals_per_layout,
            "start_pose": [round(v, 4) for v in self.route.start],
            "goal": [round(v, 3) for v in self.route.goal],
            "goal_landmark": goal.name,
            "goal_landmark_id": goal.id,
            "landmarks": [dict(record) for record in self._landmark_records],
            "expert_path": [[round(x, 3), round(y, 3)] for x, y in self.route.waypoints()],
            "expert_steps": len(self.route.actions),
            "subtasks": list(self.instruction.subtasks),
            "words": {"instruction": [span.to_record() for span in self.instruction.spans]},
        }

    @functools.cached_property
    def _landmark_records(self) -> tuple[dict[str, Any], ...]:
        from agrivln.world._sight import Sight

        sight = Sight(self.layout)
        return tuple(_landmark_record(lm, sight) for lm in self.layout.landmarks)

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
    """The scene seed of layout ``number`` of ``scene`` in a dataset generated with ``seed``
    (with one goal per layout, layout ``n`` is episode ``<scene>_<n>``)."""
    return int(
        np.random.default_rng([int(seed), zlib.crc32(scene.encode()), int(number)]).integers(2**31)
    )


_LAYOUT_TRIES = 8
"""Layouts tried for one layout number before giving up (each a pure function of the seed)."""


def layout_of(number: int, goals_per_layout: int = 1) -> tuple[int, int]:
    """``(layout number, goal index)`` of episode ``<scene>_<number>``: episodes ``1..N`` share
    layout 1, ``N+1..2N`` layout 2, and so on (N goals per layout)."""
    if goals_per_layout < 1:
        raise ValueError(f"goals per layout must be at least 1, not {goals_per_layout}")
    return (int(number) - 1) // goals_per_layout + 1, (int(number) - 1) % goals_per_layout


def plan_layout(
    scene: str,
    layout_number: int,
    seed: int = 0,
    params: SceneParams | None = None,
    constants: WorldConstants = DEFAULT_CONSTANTS,
    goals_per_layout: int = 1,
) -> list[EpisodePlan]:
    """Plan the episodes of one layout: one start pose, ``goals_per_layout`` goals (no
    rendering). Episode ``i`` of the list is ``<scene>_<(layout_number - 1) * N + i + 1>``.

    Raises:
        ValueError: for an unknown scene, or more goals than the layout has landmarks with a
            look-alike.
    """
    params = params or SceneParams()
    seed_of_scene = scene_seed(seed, scene, layout_number)
    for retry in range(_LAYOUT_TRIES):
        if retry:  # a layout whose look-alikes are never in view on a route: the next one
            seed_of_scene = int(np.random.default_rng([seed_of_scene, 13]).integers(2**31))
        layout = build_layout(scene, seed_of_scene, params)
        rng = np.random.default_rng([seed_of_scene, 7, goals_per_layout])
        try:
            routes = plan_routes(layout, rng, goals_per_layout, constants)
            break
        except RuntimeError:
            if retry == _LAYOUT_TRIES - 1:
                raise
    plans = []
    for j, route in enumerate(routes):
        talk = np.random.default_rng([seed_of_scene, 11, goals_per_layout, j])
        plans.append(
            EpisodePlan(
                f"{scene}_{(layout_number - 1) * goals_per_layout + j + 1}",
                scene,
                int(seed),
                seed_of_scene,
                params,
                layout,
                route,
                route_labels(route, constants),
                write_instruction(layout, route, talk, constants),
                f"{scene}_L{layout_number}",
                goals_per_layout,
            )
        )
    return plans


def plan_episode(
    scene: str,
    number: int,
    seed: int = 0,
    params: SceneParams | None = None,
    constants: WorldConstants = DEFAULT_CONSTANTS,
    goals_per_layout: int = 1,
) -> EpisodePlan:
    """Plan episode ``<scene>_<number>`` of a dataset generated with ``seed`` and
    ``goals_per_layout`` (no rendering)."""
    layout_number, goal = layout_of(number, goals_per_layout)
    return plan_layout(scene, layout_number, seed, params, constants, goals_per_layout)[goal]


def episode_names(
    episodes: int, scenes: Sequence[str] | None = None, goals_per_layout: int = 1
) -> list[tuple[str, int]]:
    """``(scene, number)`` of each episode: round robin over ``scenes`` by layout, numbers
    from 1; the ``goals_per_layout`` episodes of a layout come one after another
    (``farm_1, farm_2, greenhouse_1, ...`` with two goals per layout).

    Raises:
        ValueError: for an unknown scene name.
    """
    chosen = tuple(scenes) if scenes else SCENES
    for scene in chosen:
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r}; choose among {', '.join(SCENES)}")
    n = max(1, int(goals_per_layout))
    names = []
    for i in range(int(episodes)):
        slot, goal = divmod(i, n)
        names.append((chosen[slot % len(chosen)], (slot // len(chosen)) * n + goal + 1))
    return names


def plan_dataset(
    episodes: int,
    scenes: Sequence[str] | None = None,
    seed: int = 0,
    params: SceneParams | None = None,
    goals_per_layout: int = 1,
) -> list[EpisodePlan]:
    """Plans of every episode of a dataset (JSON only; cheap): each layout planned once."""
    layouts: dict[tuple[str, int], list[EpisodePlan]] = {}
    out = []
    for scene, n in episode_names(episodes, scenes, goals_per_layout):
        layout_number, goal = layout_of(n, goals_per_layout)
        key = (scene, layout_number)
        if key not in layouts:
            layouts[key] = plan_layout(
                scene, layout_number, seed, params, goals_per_layout=goals_per_layout
            )
        out.append(layouts[key][goal])
    return out


def _landmark_record(lm: Landmark, sight: Sight) -> dict[str, Any]:
    """A landmark in ``world.landmarks``: id, name, kind, colour, position, and where the expert
    would stop for it (facing it straight from its open side; ``null`` when blocked)."""
    stop = sight.front_stop(lm)
    return {
        "id": lm.id,
        "name": lm.name,
        "kind": lm.kind,
        "colour": lm.colour,
        "position": [round(lm.x, 3), round(lm.y, 3)],
        "stop": None if stop is None else [round(stop[0], 3), round(stop[1], 3)],
    }
