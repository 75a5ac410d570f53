"""What the world knows at every training step and the policy must learn to see: the auxiliary
targets of `agrivln.train.CompactNet`, labelled from a synthetic episode's ``world``
object (never available at run time, never exported).

- the goal landmark's colour and kind (what the words name), and which words name it;
- whether it is in view at every decision time (the world's rule, `agrivln.world._sight`:
  inside the field of view, within range, no wall or trunk across the sight line), its
  bearing from the camera and its distance (where it is);
- the free ground straight ahead (how far the robot could walk before a solid object).

Poses come from the episode's own labels replayed from its start pose (one label interval per
0.2 s step, as the generator writes them), or from the world in a closed-loop round.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agrivln.agents._compact import word_offsets
from agrivln.data import Episode, LabelInterval
from agrivln.world import (
    DEFAULT_CONSTANTS,
    SceneLayout,
    SceneParams,
    build_layout,
    closed_loop_problem,
    free_steps,
)
from agrivln.world._layout import Landmark
from agrivln.world._route import Pose, step_pose
from agrivln.world._sight import Sight

FREE_STEPS = 12
"""Free ground ahead is measured in FORWARD steps up to this many (about 3.1 m)."""


@dataclass(frozen=True)
class StepTruth:
    """Per-step targets of one episode (``T`` decision times).

    Attributes:
        bearing_rad: float32 ``[T]``, the goal landmark's bearing from the camera's axis
            (positive: to the left).
        distance_m: float32 ``[T]``, metres from the robot to the goal landmark's centre.
        free_m: float32 ``[T]``, free ground straight ahead (metres, up to
            ``FREE_STEPS`` steps).
        visible: bool ``[T]``, whether the goal landmark is in view (the world's rule).
    """

    bearing_rad: np.ndarray
    distance_m: np.ndarray
    free_m: np.ndarray
    visible: np.ndarray

    def mirrored(self) -> StepTruth:
        """The same steps seen in a mirrored frame (the bearing changes side)."""
        return StepTruth(-self.bearing_rad, self.distance_m, self.free_m, self.visible)

    def to_array(self) -> np.ndarray:
        """float32 ``[4, T]``: bearing, distance, free ground, visible (0 or 1)."""
        return np.stack(
            [self.bearing_rad, self.distance_m, self.free_m, self.visible.astype(np.float32)]
        )

    @classmethod
    def from_array(cls, array: np.ndarray) -> StepTruth:
        """The inverse of `to_array`."""
        bearing, distance, free, visible = np.asarray(array, dtype=np.float32)
        return cls(bearing, distance, free, visible > 0.5)


@dataclass(frozen=True)
class EpisodeTruth:
    """The auxiliary targets of one episode: the named goal and every step's truth.

    Attributes:
        colour: the goal landmark's colour.
        kind: its kind.
        steps: the per-step truth.
        goal_spans: ``(start, end)`` characters of the instruction's words that name the goal
            (its colour and noun, from the world's ``words`` record; empty without one).
    """

    colour: str
    kind: str
    steps: StepTruth
    goal_spans: tuple[tuple[int, int], ...] = ()


def goal_columns(steps: StepTruth, columns: int) -> np.ndarray:
    """The column of the goal map (``0 .. columns - 1``) where the goal's centre projects, or
    ``columns`` ("not in view") where the goal is not in view.

    The camera is a pinhole with the world's horizontal field of view
    (`agrivln.world.WorldConstants.camera_hfov_deg`); left of the axis is column 0.
    """
    half = math.radians(DEFAULT_CONSTANTS.camera_hfov_deg) / 2
    b = np.asarray(steps.bearing_rad, dtype=np.float64)
    visible = np.asarray(steps.visible, dtype=bool) & (np.abs(b) < half)
    u = 0.5 - np.tan(np.where(visible, b, 0.0)) / (2 * math.tan(half))
    column = np.clip(np.floor(u * columns), 0, columns - 1).astype(np.int64)
    return np.where(visible, column, columns)


def free_ahead_m(layout: SceneLayout, pose: Pose) -> float:
    """Metres the robot could walk straight on from ``pose`` before a FORWARD step is blocked
    (the world's rule, `agrivln.world.free_steps`), up to `FREE_STEPS` steps."""
    return free_steps(layout, pose, FREE_STEPS) * DEFAULT_CONSTANTS.forward_step_m


def pose_truth(
    layout: SceneLayout, goal: Landmark, poses: Sequence[Pose], sight: Sight | None = None
) -> StepTruth:
    """The per-step truth at each of ``poses`` for the goal landmark ``goal``."""
    sight = sight or Sight(layout)
    bearing, distance, free, visible = [], [], [], []
    for x, y, yaw in poses:
        dx, dy = goal.x - x, goal.y - y
        angle = math.atan2(dy, dx) - yaw
        bearing.append(math.atan2(math.sin(angle), math.cos(angle)))
        distance.append(math.hypot(dx, dy))
        free.append(free_ahead_m(layout, (x, y, yaw)))
        visible.append(sight.in_view(goal, (x, y, yaw)))
    return StepTruth(
        np.array(bearing, np.float32),
        np.array(distance, np.float32),
        np.array(free, np.float32),
        np.array(visible, bool),
    )


def label_poses(
    start: Pose, labels: Sequence[LabelInterval], times_ms: Sequence[int]
) -> list[Pose]:
    """The expert's pose at each of ``times_ms``: its label actions replayed from ``start``
    one 0.2 s step at a time (``[WAIT]`` and ``[STOP]`` stand still)."""
    step_ms = DEFAULT_CONSTANTS.step_ms
    last = max(times_ms, default=0) // step_ms
    poses = [start]
    for k in range(last):
        t = k * step_ms
        action = next((iv.action for iv in labels if iv.covers(t)), None)
        poses.append(step_pose(poses[-1], action, DEFAULT_CONSTANTS))
    return [poses[t // step_ms] for t in times_ms]


def world_layout(world: Mapping[str, Any]) -> SceneLayout:
    """The scene of an episode's ``world`` object, rebuilt (no rendering)."""
    return build_layout(
        str(world["scene"]), int(world["scene_seed"]), SceneParams.from_dict(world.get("params"))
    )


def goal_of(layout: SceneLayout, world: Mapping[str, Any]) -> Landmark:
    """The goal landmark an episode's ``world`` object names."""
    return layout.landmark(str(world["goal_landmark_id"]))


def episode_truth(episode: Episode, times_ms: Sequence[int]) -> EpisodeTruth | None:
    """The auxiliary targets of a synthetic episode at ``times_ms``; ``None`` for an episode
    without a usable ``world`` object (a real A2A episode, or one of another generator
    version, whose scene this world would not rebuild: it trains the actions only)."""
    world = episode.extra.get("world")
    if not isinstance(world, Mapping) or closed_loop_problem(episode) is not None:
        return None
    try:
        layout = world_layout(world)
        goal = goal_of(layout, world)
        start = tuple(float(v) for v in world["start_pose"])
    except (KeyError, TypeError, ValueError):
        return None
    poses = label_poses((start[0], start[1], start[2]), episode.labels, times_ms)
    steps = pose_truth(layout, goal, poses)
    return EpisodeTruth(goal.colour, goal.kind, steps, goal_spans(world))


def goal_spans(world: Mapping[str, Any]) -> tuple[tuple[int, int], ...]:
    """The character spans of the instruction's words that name the goal landmark (its colour
    and noun), as the world records them under ``words.instruction``; empty without them."""
    words = world.get("words")
    spans = words.get("instruction") if isinstance(words, Mapping) else None
    if not isinstance(spans, list):
        return ()
    out = []
    for span in spans:
        if (
            isinstance(span, Mapping)
            and span.get("goal") is True
            and span.get("kind") in ("adjective", "noun")
            and isinstance(span.get("start"), int)
            and isinstance(span.get("end"), int)
        ):
            out.append((int(span["start"]), int(span["end"])))
    return tuple(out)


def goal_word_mask(text: str, spans: Sequence[tuple[int, int]], max_tokens: int) -> np.ndarray:
    """Which positions of the encoded instruction (`agrivln.agents.encode_instruction`:
    the first ``max_tokens`` words, left-padded) hold a word inside one of ``spans``."""
    mask = np.zeros(max_tokens, dtype=bool)
    offsets = word_offsets(text)[:max_tokens]
    pad = max_tokens - len(offsets)
    for i, (a, b) in enumerate(offsets):
        if any(a < end and start < b for start, end in spans):
            mask[pad + i] = True
    return mask


def renamed_goal(text: str, old: str, new: str) -> tuple[str, tuple[tuple[int, int], ...]]:
    """``text`` with every ``old`` goal name replaced by ``new``, and the spans of the words of
    ``new`` there (its leading article left out)."""
    out, spans, last = [], [], 0
    article = "the "
    inner = len(article) if new.lower().startswith(article) else 0
    length = 0
    start = text.find(old) if old else -1
    while start >= 0:
        out.append(text[last:start])
        length += start - last
        spans.append((length + inner, length + len(new)))
        out.append(new)
        length += len(new)
        last = start + len(old)
        start = text.find(old, last)
    out.append(text[last:])
    return "".join(out), tuple(spans)


def renamed_examples(examples: Sequence[Any]) -> list[Any | None]:
    """For each example, the same episode (frames, actions, truth: its own goal) with the
    instruction of the other episode of its layout, whose goal name is replaced by this
    episode's: the route words are the other goal's, only the name says where to go. ``None``
    where the layout has no other goal, or its instruction does not say its goal's name."""
    from dataclasses import replace as _replace

    by_layout: dict[str, list[int]] = {}
    for i, ex in enumerate(examples):
        world = ex.episode.extra.get("world") if ex.episode is not None else None
        if ex.truth is not None and isinstance(world, Mapping) and world.get("layout_id"):
            by_layout.setdefault(str(world["layout_id"]), []).append(i)
    out: list[Any | None] = [None] * len(examples)
    for members in by_layout.values():
        for i in members:
            own = examples[i]
            own_world = own.episode.extra["world"]
            for j in members:
                other = examples[j]
                other_world = other.episode.extra["world"]
                if other_world.get("goal_landmark_id") == own_world.get("goal_landmark_id"):
                    continue
                old, new = (
                    str(other_world.get("goal_landmark", "")),
                    str(own_world["goal_landmark"]),
                )
                if not old or old not in other.instruction:
                    continue
                text, spans = renamed_goal(other.instruction, old, new)
                truth = _replace(own.truth, goal_spans=spans)
                out[i] = _replace(own, instruction=text, truth=truth)
                break
    return out
