"""The expert's route: a start pose and a goal by a landmark, joined by obstacle-free legs.

A route is planned backwards from the goal so the last leg walks straight at the landmark (it
grows in the frame), then replayed forwards on the exact 0.2 s grid of the robot's motion:
headings are whole turn steps (6 degrees) and legs whole FORWARD steps (0.26 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrivln.actions import Action
from agrivln.data import LabelInterval
from agrivln.world._config import DEFAULT_CONSTANTS, WorldConstants
from agrivln.world._layout import SceneLayout, blocked, segment_free

Pose = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Leg:
    """Turn ``turn_steps`` (positive: left) then walk ``forward_steps``; ``wait_steps`` pause first."""

    turn_steps: int
    forward_steps: int
    wait_steps: int = 0


@dataclass(frozen=True)
class Route:
    """A planned expert route and its step-by-step replay.

    Attributes:
        landmark_id: the goal landmark.
        start: the start pose ``(x, y, yaw_rad)``.
        legs: the legs, first to last.
        actions: the expert's action at every step before STOP.
        poses: the pose at every step time, ``len(actions) + 1`` of them (the last one is the goal).
    """

    landmark_id: str
    start: Pose
    legs: tuple[Leg, ...]
    actions: tuple[Action, ...]
    poses: tuple[Pose, ...]

    @property
    def goal(self) -> tuple[float, float]:
        """Where the expert stops."""
        return self.poses[-1][0], self.poses[-1][1]

    @property
    def length_m(self) -> float:
        """Metres walked."""
        return sum(
            math.dist(a[:2], b[:2]) for a, b in zip(self.poses, self.poses[1:], strict=False)
        )

    def waypoints(self) -> list[tuple[float, float]]:
        """The corners of the walked path (start, every turn, goal)."""
        points = [self.poses[0][:2]]
        for i, action in enumerate(self.actions):
            if action is not Action.FORWARD and i > 0 and self.actions[i - 1] is Action.FORWARD:
                points.append(self.poses[i][:2])
        points.append(self.poses[-1][:2])
        out: list[tuple[float, float]] = []
        for p in points:
            if not out or math.dist(out[-1], p) > 1e-6:
                out.append((p[0], p[1]))
        return out


def step_pose(
    pose: Pose, action: Action | None, constants: WorldConstants = DEFAULT_CONSTANTS
) -> Pose:
    """The pose after one step of ``action`` with nothing in the way."""
    x, y, yaw = pose
    if action is Action.FORWARD:
        d = constants.forward_step_m
        return x + d * math.cos(yaw), y + d * math.sin(yaw), yaw
    if action is Action.LEFT_ROTATE:
        return x, y, _wrap(yaw + constants.turn_step_rad)
    if action is Action.RIGHT_ROTATE:
        return x, y, _wrap(yaw - constants.turn_step_rad)
    return pose


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def replay(
    start: Pose, legs: tuple[Leg, ...], constants: WorldConstants = DEFAULT_CONSTANTS
) -> tuple[tuple[Action, ...], tuple[Pose, ...]]:
    """The actions and poses of walking ``legs`` from ``start``."""
    actions: list[Action] = []
    for leg in legs:
        actions += [Action.WAIT] * leg.wait_steps
        turn = Action.LEFT_ROTATE if leg.turn_steps > 0 else Action.RIGHT_ROTATE
        actions += [turn] * abs(leg.turn_steps)
        actions += [Action.FORWARD] * leg.forward_steps
    poses = [start]
    for action in actions:
        poses.append(step_pose(poses[-1], action, constants))
    return tuple(actions), tuple(poses)


def sample_shape(rng: np.random.Generator) -> tuple[int, float, bool]:
    """Number of legs, target length (m) and whether the robot must first turn on the spot.

    Chosen so that subtask counts (legs + 1, + 1 for a first turn) average about 2.6 with 2 the
    most common, and lengths average about 7 m, as in A2A.
    """
    legs = int(rng.choice([1, 2, 3, 4, 5], p=[0.66, 0.24, 0.07, 0.02, 0.01]))
    length = float(np.clip(rng.lognormal(math.log(5.6), 0.45), 3.2, 26.0)) * (1 + 0.3 * (legs - 1))
    return legs, min(length, 30.0), bool(rng.random() < 0.15)


def plan_route(
    layout: SceneLayout,
    rng: np.random.Generator,
    constants: WorldConstants = DEFAULT_CONSTANTS,
) -> Route:
    """Plan an expert route in ``layout`` (deterministic for the generator's state).

    Raises:
        RuntimeError: when no obstacle-free route can be found (a scene builder bug).
    """
    n_legs, length_m, first_turn = sample_shape(rng)
    step_rad = constants.turn_step_rad
    safe = constants.robot_radius_m + constants.expert_clearance_m
    fstep = constants.forward_step_m
    for attempt in range(400):
        if attempt and attempt % 50 == 0:
            length_m = max(3.2, length_m * 0.85)
            n_legs = max(1, n_legs - (attempt % 100 == 0))
        lm = layout.landmarks[int(rng.integers(len(layout.landmarks)))]
        d_goal = lm.radius_m + constants.robot_radius_m + float(rng.uniform(0.5, 1.0))
        gx, gy = (
            lm.x + d_goal * math.cos(lm.approach_rad),
            lm.y + d_goal * math.sin(lm.approach_rad),
        )
        if blocked(layout, gx, gy, safe):
            continue
        k = round(_wrap(lm.approach_rad + math.pi) / step_rad) + int(rng.integers(-2, 3))
        shares = rng.dirichlet([3.0] * n_legs) if n_legs > 1 else np.array([1.0])
        steps = [max(5, round(length_m * s / fstep)) for s in shares]
        headings = [k]
        for _ in range(n_legs - 1):
            if layout.axes_rad and rng.random() < 0.7:
                delta = 15 + int(rng.integers(-1, 2))
            else:
                delta = int(rng.integers(8, 23))
            headings.insert(0, headings[0] - delta * (1 if rng.random() < 0.5 else -1))
        ok, pos = True, (gx, gy)
        for heading, n in zip(reversed(headings), reversed(steps), strict=True):
            a = heading * step_rad
            prev = (pos[0] - n * fstep * math.cos(a), pos[1] - n * fstep * math.sin(a))
            if not segment_free(layout, prev, pos, safe):
                ok = False
                break
            pos = prev
        if not ok or math.dist(pos, (gx, gy)) < 2.8:
            continue
        if math.dist(pos, (lm.x, lm.y)) < d_goal + 2.0:  # the goal must look bigger at the end
            continue
        start_k = headings[0]
        if first_turn:
            start_k += int(rng.integers(4, 26)) * (1 if rng.random() < 0.5 else -1)
        legs = []
        previous = start_k
        for i, (heading, n) in enumerate(zip(headings, steps, strict=True)):
            wait = int(rng.integers(2, 5)) if i > 0 and rng.random() < 0.2 else 0
            legs.append(Leg(heading - previous, n, wait))
            previous = heading
        start = (round(pos[0], 3), round(pos[1], 3), round(_wrap(start_k * step_rad), 6))
        actions, poses = replay(start, tuple(legs), constants)
        if math.dist(poses[-1][:2], (gx, gy)) > 0.05:
            continue
        return Route(lm.id, start, tuple(legs), actions, poses)
    raise RuntimeError(
        f"no obstacle-free route found in {layout.scene} seed {layout.seed} after 400 tries"
    )


def route_labels(
    route: Route, constants: WorldConstants = DEFAULT_CONSTANTS
) -> tuple[LabelInterval, ...]:
    """The A2A label intervals of a route: runs of equal actions, then ``[STOP]`` held."""
    intervals: list[LabelInterval] = []
    step = constants.step_ms
    for i, action in enumerate(route.actions):
        if intervals and intervals[-1].action is action:
            last = intervals[-1]
            intervals[-1] = LabelInterval(action, last.start_ms, (i + 1) * step)
        else:
            intervals.append(LabelInterval(action, i * step, (i + 1) * step))
    t_stop = len(route.actions) * step
    intervals.append(LabelInterval(Action.STOP, t_stop, t_stop + constants.stop_hold_ms))
    return tuple(intervals)
