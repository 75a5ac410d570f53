"""A procedural MuJoCo world that writes A2A-format episodes, and closed-loop evaluation in it.

Six scene kinds (farm, greenhouse, forest, mountain, garden, village) are pure functions of
(scene, seed, params); [`plan_episode`][] plans an expert route, its labels and a spoken
instruction without rendering; [`generate_dataset`][] renders and writes datasets;
[`WorldEnv`][] and [`ClosedLoopSession`][] let an agent really move the robot;
[`WorldGymEnv`][] is the same world as a Gymnasium environment, registered as
``agrivln/World-v0`` when this package is imported (``gymnasium.make("agrivln/World-v0")``).
"""

from typing import TYPE_CHECKING

from agrivln.world._config import (
    BLIND_FIT_SEED,
    DEFAULT_CONSTANTS,
    GENERATOR_NAME,
    GENERATOR_VERSION,
    HELD_OUT_SEEDS,
    LARGEST_FRAME,
    SMALLEST_FRAME,
    SceneParams,
    WorldConstants,
    frame_size_problem,
)
from agrivln.world._env import EnvStep, WorldEnv, closed_loop_problem
from agrivln.world._expert import expert_action
from agrivln.world._generate import (
    DatasetFolderError,
    GenerationError,
    GenerationResult,
    generate_dataset,
)
from agrivln.world._gym import ENV_ID, WorldGymEnv, register_env
from agrivln.world._layout import SceneLayout, blocked
from agrivln.world._metrics import ClosedLoopScore, closed_loop_metrics, ndtw, path_length_m
from agrivln.world._plan import (
    EpisodePlan,
    episode_names,
    frame_times_ms,
    layout_of,
    plan_dataset,
    plan_episode,
    plan_layout,
)
from agrivln.world._preview import save_contact_sheet
from agrivln.world._route import forward_blocked, free_steps
from agrivln.world._scenes import build_layout
from agrivln.world._session import ClosedLoopSession

if TYPE_CHECKING:  # at run time loaded on first use, by __getattr__ below
    from agrivln.world._render import SceneRenderer

register_env()

__all__ = [
    "BLIND_FIT_SEED",
    "DEFAULT_CONSTANTS",
    "ENV_ID",
    "GENERATOR_NAME",
    "GENERATOR_VERSION",
    "HELD_OUT_SEEDS",
    "LARGEST_FRAME",
    "SMALLEST_FRAME",
    "ClosedLoopScore",
    "ClosedLoopSession",
    "DatasetFolderError",
    "EnvStep",
    "EpisodePlan",
    "GenerationError",
    "GenerationResult",
    "SceneLayout",
    "SceneParams",
    "SceneRenderer",
    "WorldConstants",
    "WorldEnv",
    "WorldGymEnv",
    "blocked",
    "build_layout",
    "closed_loop_metrics",
    "closed_loop_problem",
    "episode_names",
    "expert_action",
    "forward_blocked",
    "frame_size_problem",
    "frame_times_ms",
    "free_steps",
    "generate_dataset",
    "layout_of",
    "ndtw",
    "path_length_m",
    "plan_dataset",
    "plan_episode",
    "plan_layout",
    "save_contact_sheet",
]


def __getattr__(name: str) -> object:
    # SceneRenderer loads MuJoCo, which reads MUJOCO_GL when imported: load it on first use.
    if name == "SceneRenderer":
        from agrivln.world._render import SceneRenderer

        return SceneRenderer
    raise AttributeError(f"module 'agrivln.world' has no attribute {name!r}")
